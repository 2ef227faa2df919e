"""robotd.yamlfile: hostile and odd YAML is refused quickly in one line; plain data comes back."""

from __future__ import annotations

import os
import tracemalloc

import msgpack
import pytest

from robotd.yamlfile import MAX_DEPTH, MAX_FILE_BYTES, MAX_NODES, YamlFileError, check_plain, load_yaml, parse_yaml


def billion_laughs(levels: int) -> str:
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]")
    return "\n".join(lines) + "\n"


def refused(text: str) -> str:
    with pytest.raises(YamlFileError) as error:
        parse_yaml(text, "x.yaml")
    message = str(error.value)
    assert message.startswith("x.yaml: ") and "\n" not in message and len(message) < 300, message
    return message


@pytest.mark.parametrize("levels", [6, 9, 12])
def test_billion_laughs_is_refused_before_it_expands(levels):
    tracemalloc.start()
    try:
        message = refused(billion_laughs(levels))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert f"the document expands to more than {MAX_NODES} nodes" in message and "by key 'a3[" in message
    assert peak < 5 * 2**20        # the 10**levels expansion is never built


def test_a_document_just_inside_the_bound_loads():
    data = parse_yaml(billion_laughs(3), "x.yaml")          # 10**3 strings: within 10000 nodes
    assert len(data["a2"]) == 10 and data["a2"][0][0][0] == "lol"


def test_many_aliases_of_one_long_string_are_counted_by_their_text():
    text = 's: &s "' + "x" * 100_000 + '"\nl: [' + ", ".join(["*s"] * 100) + "]\n"
    assert "MiB of text" in refused(text)


@pytest.mark.parametrize("text,where", [("a: &x [1, *x]\n", "key 'a[1]'"), ("a: &x {b: *x}\n", "key 'a.b'"),
                                        ("&x [*x]\n", "key '[0]'")])
def test_recursive_aliases_are_refused_not_recursion_errors(text, where):
    message = refused(text)
    assert where in message and "recursive" in message


def test_deep_nesting_is_refused():
    message = refused("[" * 200_000)
    assert f"nested deeper than {MAX_DEPTH} levels" in message
    assert parse_yaml("[" * 10 + "]" * 10, "x.yaml") == [[[[[[[[[[]]]]]]]]]]


@pytest.mark.parametrize("text,message", [
    ("x: !!binary aGVsbG8=\n", "key 'x' (line 1) has the tag !!binary"),
    ("a:\n  x: !!set {a, b}\n", "key 'a.x' (line 2) has the tag !!set"),
    ("t: !!timestamp 2024-03-01\n", "key 't' (line 1) has the tag !!timestamp"),
    ("m: !!opencv-matrix {rows: 3}\n", "key 'm' (line 1) has the tag !!opencv-matrix"),
    ("o: !!omap [a: 1]\n", "has the tag !!omap"),
    ("p: !!python/object:os.system ls\n", "has the tag !!python/object:os.system"),
    ("a: 1\nb: 2\na: 3\n", "has the key 'a' twice (line 1 and line 3)"),
    ("yes: 1\n", "has a key that is not text: yes"),
    ("1: a\n", "has a key that is not text: 1"),
    ("i: 1180591620717411303424\n", "key 'i' (line 1) is an integer outside 64 bits"),
    ("i: " + "9" * 100_000 + "\n", "is an integer outside 64 bits"),
    ("a: [1\n", "not valid YAML (line 2, column 1"),
    ("a: 1\n---\nb: 2\n", "not valid YAML (line 2, column 1: expected a single document"),
    ('a: "\x07"\n', "not valid YAML (line 1: control character #x0007 is not allowed)"),
    ("a: *nope\n", "found undefined alias 'nope'"),
    ("%YAML:1.0\ncamera_matrix: !!opencv-matrix\n  rows: 3\n", "is an OpenCV FileStorage file (it starts with %YAML:1.0)"),
])
def test_only_plain_data_is_kept(text, message):
    assert message in refused(text)


def test_numbers_as_a_user_means_them_and_dates_as_text():
    data = parse_yaml("a: 1e-5\nb: 1.0e5\nc: -.5\nd: 2E3\ne: 1_000.5\nf: 12\ng: 0x10\nh: .inf\n"
                      "date: 2024-03-01\nstamp: 2001-12-14t21:59:43.10-05:00\nclock: 1:30\n"
                      "big: 18446744073709551615\n", "x.yaml")
    assert data == {"a": 1e-5, "b": 1e5, "c": -0.5, "d": 2000.0, "e": 1000.5, "f": 12, "g": 16,
                    "h": float("inf"), "date": "2024-03-01", "stamp": "2001-12-14t21:59:43.10-05:00",
                    "clock": "1:30", "big": 2**64 - 1}
    assert isinstance(data["f"], int) and isinstance(data["d"], float)
    msgpack.packb(data)                 # a log header can hold it


def test_merge_keys_still_work():
    assert parse_yaml("base: &b {x: 1, y: 2}\nd: {<<: *b, y: 3}\n", "x.yaml")["d"] == {"x": 1, "y": 3}


@pytest.mark.parametrize("content,message", [
    (b"\x89PNG\r\n\x1a\n" + bytes(64), "is a PNG image, not a config"),
    (b"\xff\xd8\xff\xe0" + bytes(64), "is a JPEG image"),
    ("a: 1\n".encode("utf-16"), "is UTF-16 text"),
    ("a: 1\nname: caf\u00e9\n".encode("latin-1"), "is not UTF-8 text (byte 0xe9 on line 2); save the config as UTF-8"),
    (b"a: 1\x00\n", "is binary data (it holds NUL bytes)"),
    (b"a: 1\n" * (MAX_FILE_BYTES // 5 + 1), "is larger than 1024 KiB, too large for a config"),
])
def test_files_that_are_not_small_utf8_text(tmp_path, content, message):
    path = tmp_path / "c.yaml"
    path.write_bytes(content)
    with pytest.raises(YamlFileError) as error:
        load_yaml(path, "config")
    assert str(error.value).startswith(f"{path}: ") and message in str(error.value), str(error.value)


def test_a_utf8_byte_order_mark_is_fine_and_missing_files_name_the_file(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_bytes("\ufeffname: caf\u00e9\n".encode())
    assert load_yaml(path, "config") == {"name": "caf\u00e9"}
    with pytest.raises(YamlFileError, match=r"nope.yaml: cannot read config: No such file"):
        load_yaml(tmp_path / "nope.yaml", "config")
    with pytest.raises(YamlFileError, match=r"cannot read config: Is a directory"):
        load_yaml(tmp_path, "config")


def test_an_endless_device_is_cut_at_the_size_bound():
    with pytest.raises(YamlFileError, match="/dev/zero: is larger than"):
        load_yaml("/dev/zero", "config")


def test_a_fifo_nobody_writes_to_reads_as_empty_instead_of_hanging(tmp_path):
    fifo = tmp_path / "config.fifo"
    os.mkfifo(fifo)
    assert load_yaml(fifo, "config") is None


def test_a_pipe_with_a_writer_is_read(tmp_path):
    read_end, write_end = os.pipe()
    os.write(write_end, b"a: 1e-5\n")
    os.close(write_end)
    try:
        assert load_yaml(f"/dev/fd/{read_end}", "config") == {"a": 1e-5}
    finally:
        os.close(read_end)


@pytest.mark.parametrize("data,message", [
    ({"a": {"b": [{"c": 1}]}}, None),
    ({"a": b"bytes"}, "x: key 'a' holds a bytes"),
    ({"a": {1: 2}}, "x: key 'a' has a key that is not text: 1"),
    ({"a": [0, 2**70]}, "x: key 'a[1]' is an integer outside 64 bits"),
    ({"a": (1, 2)}, "x: key 'a' holds a tuple"),
])
def test_check_plain_applies_the_same_rules_to_a_mapping(data, message):
    if message is None:
        check_plain(data, "x")
    else:
        with pytest.raises(YamlFileError) as error:
            check_plain(data, "x")
        assert str(error.value) == message or str(error.value).startswith(message), str(error.value)


def test_check_plain_bounds_depth_without_recursion():
    deep: list = []
    for _ in range(100_000):
        deep = [deep]
    with pytest.raises(YamlFileError, match="nested deeper than 32 levels"):
        check_plain({"a": deep}, "x")
