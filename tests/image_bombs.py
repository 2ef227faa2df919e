"""Decompression bombs for the tests: PNGs that declare (and may hold) any size, made quickly."""

from __future__ import annotations

import struct
import zlib


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def grey_png(width_px: int, height_px: int, rows: int | None = None) -> bytes:
    """An all-black 8-bit grey PNG of the declared size holding ``rows`` rows (all by default).

    Each block of rows is compressed after a full flush, so the identical compressed block is
    repeated instead of compressing 900 MB (the zlib stream stays valid, with its Adler-32).
    """
    rows = height_px if rows is None else rows
    row = b"\0" * (width_px + 1)                  # filter byte 0, then the pixels
    per_block = max(1, min(rows, (1 << 22) // len(row)))
    blocks, rest = divmod(rows, per_block)
    block = row * per_block
    z = zlib.compressobj(9)
    first = z.compress(block) + z.flush(zlib.Z_FULL_FLUSH)
    again = z.compress(block) + z.flush(zlib.Z_FULL_FLUSH)
    tail = z.compress(row * rest) + z.flush(zlib.Z_FULL_FLUSH) if rest else b""
    adler = 1
    for _ in range(blocks):
        adler = zlib.adler32(block, adler)
    adler = zlib.adler32(row * rest, adler)
    stream = first + again * (blocks - 1) + tail + b"\x03\x00" + struct.pack(">I", adler)
    header = struct.pack(">IIBBBBB", width_px, height_px, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + _chunk(b"IDAT", stream) + _chunk(b"IEND", b"")
