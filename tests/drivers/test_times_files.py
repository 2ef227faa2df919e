"""Exposure-time files of a files: source that are not what they should be: one-line
FileSourceError naming the file, never a UnicodeDecodeError, RecursionError, OverflowError or hang."""

from __future__ import annotations

import os

import pytest

from robotd.drivers.camera.files import FileSourceError, read_times


@pytest.mark.parametrize("name,content,message", [
    ("times.json", '{"a.png": 1.0, "caf\u00e9.png": 2.0}'.encode("latin-1"), "is not UTF-8 text (byte 0xe9 on line 1)"),
    ("times.csv", "file,t_capture_s\ncaf\u00e9.png,1.0\n".encode("utf-16"), "is UTF-16 text"),
    ("times.csv", b"\x89PNG\r\n\x1a\n" + bytes(20), "is a PNG image, not a times file"),
    ("times.json", b"[" * 100_000 + b"]" * 100_000, "nested too deeply to be a times file"),
    ("times.json", b'[{"file": "a.png", "t_capture_s": 1' + b"0" * 400 + b"}]",
     "every entry needs 'file' and a numeric 't_capture_s'"),
])
def test_bad_times_files_are_one_line_errors(tmp_path, name, content, message):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(FileSourceError) as error:
        read_times(path)
    assert str(error.value).startswith(str(path)) and message in str(error.value), str(error.value)
    assert "\n" not in str(error.value)


def test_a_times_fifo_nobody_writes_to_does_not_hang(tmp_path):
    path = tmp_path / "times.csv"
    os.mkfifo(path)
    with pytest.raises(FileSourceError, match="empty"):
        read_times(path)


def test_good_times_files_still_read(tmp_path):
    (tmp_path / "times.csv").write_text("file,t_capture_s\r\nb.png,1.5\r\na.png,1.25\r\n")
    files, times = read_times(tmp_path / "times.csv")
    assert files == ["b.png", "a.png"] and list(times) == [1.5, 1.25]
    (tmp_path / "times.json").write_text("[0.1, 0.2]")
    assert list(read_times(tmp_path / "times.json")[1]) == [0.1, 0.2]
