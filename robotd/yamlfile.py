"""Bounded, plain-data reading of the YAML text files robotd is given (robot config, camera_info).

One loader for every YAML file a user hands robotd, so that each refuses the same hostile or odd
input the same way, with a one-line :class:`YamlFileError` that names the file (and the key or line
where there is one) instead of a traceback, a hang or an out-of-memory kill:

- **size**: a file larger than :data:`MAX_FILE_BYTES` is refused before it is parsed (real configs
  and calibrations are a few KiB);
- **text**: the bytes must be UTF-8 (a UTF-8 byte-order mark is allowed); an image, another binary
  file, UTF-16 or latin-1 text gets a message saying what it is and where the first bad byte is;
- **expansion**: aliases are counted every time they are used while the file is composed, so a
  "billion laughs" file is refused as soon as what it expands to passes :data:`MAX_NODES` nodes or
  :data:`MAX_SCALAR_CHARS` characters of scalars (long before anything is built from it); an alias
  to a collection it is inside (a recursive structure) is refused; nesting deeper than
  :data:`MAX_DEPTH` levels is refused;
- **plain data only**: the result holds only ``dict`` (with ``str`` keys), ``list``, ``str``,
  ``int`` (within 64 bits, as a msgpack log header can hold), ``float``, ``bool`` and ``None``. A
  value with an explicit tag other than those (``!!binary``, ``!!set``, ``!!timestamp``,
  ``!!omap``, ``!foo``, ``!!opencv-matrix``) is refused with the key that holds it, and so are
  duplicate keys (YAML would silently keep the last one) and keys that are not text;
- **numbers as meant**: ``1e-5``, ``1E5`` and ``2.5e3`` are numbers (PyYAML's YAML 1.1 rules read
  a float without a dot, or with an unsigned exponent, as a string); dates and times such as
  ``calibration_date: 2024-03-01`` stay the text written (YAML 1.1 would make them ``date``
  objects, which a log header cannot hold); base-60 forms such as ``1:30`` stay text (YAML 1.1
  reads them as 90).

A leaf module beside :mod:`robotd.errors` (it imports nothing else of robotd), so that the lowest
layer that reads such a file, :mod:`robotd.vision.camera_model`, can use it as well as
:mod:`robotd.config`; :func:`read_text` alone (size bound, UTF-8, FIFOs) also reads other small
text inputs, such as a ``files:`` camera source's times file (:mod:`robotd.drivers.camera.files`).
"""

from __future__ import annotations

import fcntl
import os
import re
from pathlib import Path
from typing import Any

import yaml

from robotd.errors import RobotdError

# A robot config or camera_info is 1-10 KiB; 1 MiB leaves room for comments and still parses in
# about a second with PyYAML's pure-Python loader.
MAX_FILE_BYTES = 1 << 20
# Nodes (scalars, lists, mappings) the document may expand to, each alias counted every time it
# is used: a config has ~150, a camera_info ~50. Counted as the nodes are composed, so at most this
# many nodes (a few MB) are ever built: a flat 1 MiB list is refused after 0.2-0.5 s of PyYAML's
# pure-Python parser (1-2 s on a loaded 2-core machine).
MAX_NODES = 10_000
# Characters of scalar text the document may expand to (aliases counted each time).
MAX_SCALAR_CHARS = 4 << 20
# Nesting levels; configs use 2-3.
MAX_DEPTH = 32
# Integers a msgpack log header can hold (int64 and uint64).
_INT_MIN, _INT_MAX = -(1 << 63), (1 << 64) - 1

_TAG = "tag:yaml.org,2002:"
_PLAIN_TAGS = {_TAG + name for name in ("str", "int", "float", "bool", "null", "seq", "map", "merge")}
# YAML 1.1 floats (PyYAML's rule) with the exponent's sign optional and no dot needed before an
# exponent, as YAML 1.2 and every programming language read them; no base-60 forms.
_FLOAT = re.compile(r"""^(?:[-+]?[0-9][0-9_]*(?:\.[0-9_]*(?:[eE][-+]?[0-9]+)?|[eE][-+]?[0-9]+)
                    |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
                    |[-+]?\.(?:inf|Inf|INF)
                    |\.(?:nan|NaN|NAN))$""", re.X)
# YAML 1.1 integers (PyYAML's rule) without the base-60 form.
_INT = re.compile(r"""^(?:[-+]?0b[0-1_]+
                    |[-+]?0[0-7_]+
                    |[-+]?(?:0|[1-9][0-9_]*)
                    |[-+]?0x[0-9a-fA-F_]+)$""", re.X)
_DROPPED_RESOLVERS = {_TAG + name for name in ("int", "float", "timestamp", "value", "yaml")}


class YamlFileError(RobotdError, ValueError):
    """A YAML or text file that cannot be used; the message is one line naming the file."""


def _resolvers() -> dict[str, list[tuple[str, re.Pattern[str]]]]:
    """SafeLoader's implicit resolvers with the number rules above and no timestamps."""
    table: dict[str, list[tuple[str, re.Pattern[str]]]] = {}
    for first, entries in yaml.SafeLoader.yaml_implicit_resolvers.items():
        kept = [(tag, regexp) for tag, regexp in entries if tag not in _DROPPED_RESOLVERS]
        if kept:
            table[first] = kept
    for first in "-+0123456789.":
        table.setdefault(first, []).append((_TAG + "float", _FLOAT))
        if first != ".":
            table[first].append((_TAG + "int", _INT))
    return table


class _Refused(Exception):
    """Raised inside the loader; turned into a YamlFileError naming the file."""


def _line(node_or_mark: Any) -> str:
    mark = getattr(node_or_mark, "start_mark", node_or_mark)
    return f"line {mark.line + 1}" if mark is not None else "?"


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader that counts what the document expands to while composing it (see module doc)."""

    yaml_implicit_resolvers = _resolvers()

    def __init__(self, stream: str):
        super().__init__(stream)
        self._path: list[str] = []
        # expanded (nodes, scalar characters) of every finished collection node, by id
        self._sizes: dict[int, tuple[int, int]] = {}
        # expanded (nodes, scalar characters) of the document so far
        self._total = (0, 0)

    def _where(self) -> str:
        path = "".join(self._path).lstrip(".")
        if len(path) > 80:
            path = "..." + path[-77:]
        return f"key '{path}'" if path else "the document"

    def compose_node(self, parent: Any, index: Any) -> Any:
        # an alias's own place in the file (its node is the anchored one, written earlier)
        alias_mark = self.peek_event().start_mark if self.check_event(yaml.AliasEvent) else None
        label = "" if index is None else (f"[{index}]" if isinstance(index, int) else f".{index.value}")
        self._path.append(label)
        if len(self._path) > MAX_DEPTH:
            raise _Refused(f"{self._where()} ({_line(self.peek_event())}) is nested deeper than "
                           f"{MAX_DEPTH} levels")
        try:
            node = super().compose_node(parent, index)
            self._check(node, alias_mark)
        finally:
            self._path.pop()
        return node

    def _check(self, node: Any, alias_mark: Any) -> None:
        if node.tag not in _PLAIN_TAGS:
            tag = node.tag.replace(_TAG, "!!")
            raise _Refused(f"{self._where()} ({_line(node)}) has the tag {tag}: only text, numbers, "
                           f"true/false, null, lists and mappings are kept")
        if isinstance(node, yaml.ScalarNode):
            if node.tag == _TAG + "int":
                self._check_int(node)
            self._count(alias_mark or node, (1, len(node.value)))
        elif alias_mark is not None:
            if id(node) not in self._sizes:
                raise _Refused(f"{self._where()} ({_line(alias_mark)}) is an alias of a collection it is "
                               f"inside (a recursive structure)")
            self._count(alias_mark, self._sizes[id(node)])
        else:
            if isinstance(node, yaml.MappingNode):
                self._check_keys(node)
                children = [child for pair in node.value for child in pair]
            else:
                children = node.value
            nodes, chars = 1, 0
            for child in children:
                child_nodes, child_chars = (self._sizes[id(child)] if id(child) in self._sizes
                                            else (1, len(child.value)))
                nodes += child_nodes
                chars += child_chars
            self._sizes[id(node)] = (nodes, chars)
            self._count(node, (1, 0))       # its children were counted as they were composed

    def _count(self, node: Any, size: tuple[int, int]) -> None:
        """Add what a node (an alias: its whole expansion) adds to the document; refuse past the bounds.

        ``node`` is the node, or the mark of the alias, named in the message."""
        self._total = (self._total[0] + size[0], self._total[1] + size[1])
        if self._total[0] > MAX_NODES or self._total[1] > MAX_SCALAR_CHARS:
            where = f"{self._where()} ({_line(node)})" if "".join(self._path) else _line(node)
            raise _Refused(f"the document expands to more than {MAX_NODES} nodes or {MAX_SCALAR_CHARS >> 20} MiB "
                           f"of text by {where} (aliases counted each time used): a YAML bomb?")

    def _check_int(self, node: Any) -> None:
        # Python refuses to convert more than 4300 digits; anything over 64 bits is refused anyway
        value = self.construct_yaml_int(node) if len(node.value) <= 80 else None
        if value is None or not _INT_MIN <= value <= _INT_MAX:
            raise _Refused(f"{self._where()} ({_line(node)}) is an integer outside 64 bits: "
                           f"{node.value:.40}")

    def _check_keys(self, node: Any) -> None:
        seen: dict[str, Any] = {}
        for key, _ in node.value:
            if key.tag == _TAG + "merge":
                continue
            if not isinstance(key, yaml.ScalarNode) or key.tag != _TAG + "str":
                text = key.value if isinstance(key, yaml.ScalarNode) else "a list or mapping"
                raise _Refused(f"{self._where()} ({_line(key)}) has a key that is not text: {text!s:.40} "
                               f"(quote it)")
            if key.value in seen:
                raise _Refused(f"{self._where()} has the key '{key.value:.60}' twice "
                               f"({_line(seen[key.value])} and {_line(key)})")
            seen[key.value] = key


def _one_line(text: str, limit: int = 160) -> str:
    flat = " ".join(str(text).split())
    return flat if len(flat) <= limit else flat[:limit - 3] + "..."


def parse_yaml(text: str, source: str) -> Any:
    """Parse one YAML document into plain data, within the bounds of the module doc.

    Parameters
    ----------
    text : str
        The document.
    source : str
        Name of the file (or a label) for messages.

    Returns
    -------
    dict, list, str, int, float, bool or None

    Raises
    ------
    YamlFileError
        ``"SOURCE: not valid YAML (line L, column C: problem)"``, or a refused bound, tag or key.
    """
    if text.lstrip().startswith("%YAML:1."):
        # cv::FileStorage's dialect (as its calibration samples write): a bad directive to YAML
        raise YamlFileError(f"{source}: is an OpenCV FileStorage file (it starts with %YAML:1.0), not plain "
                            f"YAML; write it as a ROS camera_info file")
    try:
        loader = _BoundedLoader(text)
    except yaml.reader.ReaderError as exc:        # a control character, checked on construction
        line = text.count("\n", 0, exc.position) + 1
        raise YamlFileError(f"{source}: not valid YAML (line {line}: control character "
                            f"#x{exc.character:04x} is not allowed)") from None
    try:
        return loader.get_single_data()
    except _Refused as exc:
        raise YamlFileError(f"{source}: {exc}") from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = ", ".join(part for part in (exc.context, exc.problem) if part)
        raise YamlFileError(f"{source}: not valid YAML ({where}{_one_line(problem)})") from None
    except yaml.YAMLError as exc:
        raise YamlFileError(f"{source}: not valid YAML ({_one_line(str(exc))})") from None
    finally:
        loader.dispose()


def decode_text(data: bytes, source: str, what: str) -> str:
    """UTF-8 text of a file's bytes, or a YamlFileError saying what the file is instead.

    Parameters
    ----------
    data : bytes
    source : str
        Name of the file for messages.
    what : str
        What the file should be, e.g. ``"config"`` or ``"camera calibration"``.
    """
    kinds = ((b"\x89PNG\r\n\x1a\n", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"),
             (b"\xff\xfe\x00\x00", "UTF-32 text"), (b"\x00\x00\xfe\xff", "UTF-32 text"),
             (b"\xff\xfe", "UTF-16 text"), (b"\xfe\xff", "UTF-16 text"), (b"\x1f\x8b", "gzip data"),
             (b"PK\x03\x04", "a zip archive"))
    for signature, kind in kinds:
        if data.startswith(signature):
            raise YamlFileError(f"{source}: is {kind}, not a {what} (a UTF-8 YAML text file)")
    if b"\x00" in data[:65536]:
        raise YamlFileError(f"{source}: is binary data (it holds NUL bytes), not a {what} "
                            f"(a UTF-8 YAML text file)")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise YamlFileError(f"{source}: is not UTF-8 text (byte 0x{data[exc.start]:02x} on line {line}); "
                            f"save the {what} as UTF-8") from None


def read_text(path: str | Path, what: str, max_bytes: int = MAX_FILE_BYTES) -> str:
    """The UTF-8 text of a small file, read without ever holding more than ``max_bytes + 1`` bytes.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file should be, for messages (``"config"``, ``"camera calibration"``).
    max_bytes : int
        Larger files are refused.

    Raises
    ------
    YamlFileError
        ``"PATH: cannot read WHAT: reason"``, too large, or not UTF-8 text.
    """
    try:
        # O_NONBLOCK: opening a FIFO nobody writes to returns at once (and then reads as empty)
        # instead of waiting forever; reads block again as usual, so a pipe still delivers.
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
        fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
        with os.fdopen(fd, "rb") as stream:
            data = stream.read(max_bytes + 1)
    except OSError as exc:
        raise YamlFileError(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    if len(data) > max_bytes:
        raise YamlFileError(f"{path}: is larger than {max_bytes >> 10} KiB, too large for a {what}")
    return decode_text(data, str(path), what)


def check_plain(data: Any, source: str) -> None:
    """Refuse a structure that did not come through :func:`parse_yaml` (e.g. a log header's config)
    unless it keeps the same bounds: plain types, str keys, 64-bit integers, depth, node count.

    Raises
    ------
    YamlFileError
        ``"SOURCE: key 'a.b' ..."`` naming the first offending key.
    """
    stack: list[tuple[Any, str, int]] = [(data, "", 1)]
    nodes = 0
    while stack:
        value, path, depth = stack.pop()
        nodes += 1
        where = f"key '{path.lstrip('.')[:80]}'" if path else "the document"
        if depth > MAX_DEPTH or nodes > MAX_NODES:
            raise YamlFileError(f"{source}: {where} is nested deeper than {MAX_DEPTH} levels or holds more "
                                f"than {MAX_NODES} values")
        if isinstance(value, dict):
            for key, item in value.items():
                if not isinstance(key, str):
                    raise YamlFileError(f"{source}: {where} has a key that is not text: {key!r:.40}")
                stack.append((item, f"{path}.{key}", depth + 1))
        elif isinstance(value, list):
            stack.extend((item, f"{path}[{index}]", depth + 1) for index, item in enumerate(value))
        elif isinstance(value, bool) or value is None or isinstance(value, (str, float)):
            continue
        elif isinstance(value, int):
            if not _INT_MIN <= value <= _INT_MAX:
                raise YamlFileError(f"{source}: {where} is an integer outside 64 bits")
        else:
            raise YamlFileError(f"{source}: {where} holds a {type(value).__name__}: only text, numbers, "
                                f"true/false, null, lists and mappings are kept")


def load_yaml(path: str | Path, what: str) -> Any:
    """Read and parse a YAML file into plain data (:func:`read_text`, then :func:`parse_yaml`).

    Raises
    ------
    YamlFileError
        Naming the file, and the key or line at fault.
    """
    return parse_yaml(read_text(path, what), str(path))
