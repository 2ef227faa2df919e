"""Grey images as bytes, and the one door every encoded image comes in through.

One codec for every place a frame is sent or stored: the simulator's frame stream
(:mod:`drivers.camera.stream`) and the log's frame records (:mod:`robotd.records`). Each caller keeps
its own encoding names and words its own errors; this module only turns images into bytes and back.

Untrusted images: size before pixels
------------------------------------
An image file is a promise of its size: a 3.5 MB PNG may declare 60000 x 60000 pixels (OpenCV then
raises ``cv2.error``), and a 30000 x 30000 one (0.9 Gpx, under OpenCV's own limit of 2**30 pixels)
is decoded in full, 1.9 GB of memory, before anyone looks at its size. So every encoded image from
outside the process (a ``files:`` camera source, ``robotd-vision``'s images, the JSON Lines frames
of ``robotd-replay``, the log's frame records, the simulator's frame stream, MJPG buffers of a V4L2
camera) goes through :func:`decode_image`, which reads the size from the header first and decodes
only an image within:

- :data:`MAX_IMAGE_SIDE_PX` = 8192 pixels a side and :data:`MAX_IMAGE_PIXELS` = 8192 x 4096
  (33.6 Mpx) in all. Robot cameras are far below (640 x 480 to 4056 x 3040, a 12 Mpx sensor); 8K
  UHD (7680 x 4320) still fits. A grey image at the bound is 34 MB, a 16-bit colour one 268 MB.
- Formats whose header is read here: PNG (IHDR), JPEG (the first SOFn frame header; at most
  :data:`MAX_JPEG_SCANS` scans, since each scan of a progressive JPEG makes the decoder walk the
  whole image again), BMP (the DIB header) and binary or text PNM (PBM / PGM / PPM). The other
  formats OpenCV reads (TIFF, WebP, GIF, JPEG 2000, AVIF, Radiance HDR, Sun raster, PFM, PAM, EXR)
  are refused by name: their sizes sit behind directories, chunks or boxes that cost a parser
  each, and no camera path of this project writes them.
- A file is read only if it is a regular file (not a FIFO or a device that never ends) of at
  most :data:`MAX_IMAGE_FILE_BYTES` (an uncompressed BMP at the pixel bound and then some).

Every refusal is an :class:`ImageError` whose message says what is wrong (``PNG header says
60000x60000 px, more than ...``); the caller adds which file or record it was.
"""

from __future__ import annotations

import os
import re
import stat
import struct
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from robotd.errors import RobotdError

COMPRESSIONS = ("png", "jpeg")

MAX_IMAGE_SIDE_PX = 8192
"""Longest accepted side of an image, pixels."""
MAX_IMAGE_PIXELS = 8192 * 4096
"""Most pixels an accepted image may have (33.6 Mpx)."""
MAX_JPEG_SCANS = 100
"""Most scans (SOS markers) an accepted JPEG may have; libjpeg's progressive mode writes 10."""
MAX_IMAGE_FILE_BYTES = 4 * MAX_IMAGE_PIXELS + (1 << 20)
"""Largest image file read (a 32-bit BMP at the pixel bound plus 1 MiB of metadata), bytes."""

# PNM headers are text with comments: their width and height must come within this many bytes.
_PNM_HEAD_BYTES = 4096

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# JPEG markers SOF0..SOF15 except DHT (C4), JPG (C8) and DAC (CC): each starts a frame header.
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
# Markers without a length field: TEM, RST0..7, SOI.
_JPEG_STANDALONE = frozenset([0x01, *range(0xD0, 0xD8), 0xD8])
# Possessive: a comment runs to its line's end and is never given back, so a hostile header of
# many '#' cannot make the match backtrack exponentially.
_PNM_TOKENS = re.compile(rb"(?:\s|#[^\n]*+)*+(\d++)(?:\s|#[^\n]*+)++(\d++)\s")
# Formats OpenCV decodes whose size is not read here, by signature, for the refusal message.
_REFUSED = ((b"II*\x00", "TIFF"), (b"MM\x00*", "TIFF"), (b"GIF8", "GIF"), (b"\xff\x4f\xff\x51", "JPEG 2000"),
            (b"\x00\x00\x00\x0cjP  ", "JPEG 2000"), (b"#?RADIANCE", "Radiance HDR"), (b"#?RGBE", "Radiance HDR"),
            (b"\x59\xa6\x6a\x95", "Sun raster"), (b"PF", "PFM"), (b"Pf", "PFM"), (b"P7", "PAM"),
            (b"\x76\x2f\x31\x01", "OpenEXR"))


class ImageError(RobotdError, ValueError):
    """An encoded image that is refused or does not decode; the message says why (not where)."""


@dataclass(frozen=True, slots=True)
class ImageHeader:
    """What an image file says about itself before any pixel is decoded."""

    format: str
    width_px: int
    height_px: int


def _jpeg_size(data: bytes) -> tuple[int, int]:
    """(width, height) from the first SOFn segment of a JPEG."""
    pos, size = 2, len(data)
    while pos < size:
        if data[pos] != 0xFF:
            raise ImageError(f"JPEG has no marker at byte {pos} (corrupt header)")
        while pos < size and data[pos] == 0xFF:     # fill bytes may pad any marker
            pos += 1
        if pos >= size:
            break
        marker = data[pos]
        if marker in _JPEG_STANDALONE:
            pos += 1
            continue
        if marker in (0xD9, 0xDA):
            raise ImageError("JPEG has no frame header (SOF) before its first scan")
        if pos + 3 > size:
            break
        (length,) = struct.unpack_from(">H", data, pos + 1)
        if marker in _JPEG_SOF:
            if length < 8 or pos + 8 > size:
                break
            height, width = struct.unpack_from(">HH", data, pos + 4)
            if height == 0:
                raise ImageError("JPEG height is 0 (set later by a DNL marker, which is not accepted)")
            return width, height
        if length < 2:
            raise ImageError(f"JPEG segment at byte {pos - 1} has length {length}")
        pos += 1 + length
    raise ImageError("JPEG header is truncated (no frame header)")


def _bmp_size(data: bytes) -> tuple[int, int]:
    if len(data) < 26:
        raise ImageError("BMP header is truncated")
    (dib_bytes,) = struct.unpack_from("<I", data, 14)
    if dib_bytes == 12:     # OS/2 BITMAPCOREHEADER: 16-bit sizes
        width, height = struct.unpack_from("<HH", data, 18)
    else:
        width, height = struct.unpack_from("<ii", data, 18)
    return width, abs(height)      # a negative height means rows stored top-down


def _pnm_size(data: bytes) -> tuple[int, int]:
    match = _PNM_TOKENS.match(data[:_PNM_HEAD_BYTES], 2)
    if match is None:
        raise ImageError(f"PNM header has no width and height in its first {_PNM_HEAD_BYTES} bytes")
    return int(match[1]), int(match[2])


def read_header(data: bytes) -> ImageHeader:
    """The format and size an encoded image declares, read without decoding it.

    Parameters
    ----------
    data : bytes
        The encoded image (for a JPEG the whole of it: its scans are counted).

    Raises
    ------
    ImageError
        Empty data, a format whose header is not read here (named), a truncated or corrupt
        header, or a declared size of 0 or beyond :data:`MAX_IMAGE_SIDE_PX` /
        :data:`MAX_IMAGE_PIXELS`.
    """
    if not isinstance(data, bytes):
        data = bytes(data)
    if not data:
        raise ImageError("the image is empty (0 bytes)")
    if data.startswith(_PNG_SIGNATURE):
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise ImageError("PNG has no IHDR chunk after its signature (truncated or corrupt)")
        fmt, (width, height) = "PNG", struct.unpack_from(">II", data, 16)
    elif data.startswith(b"\xff\xd8\xff"):
        fmt, (width, height) = "JPEG", _jpeg_size(data)
        scans = data.count(b"\xff\xda")    # 0xFF inside entropy-coded data is always stuffed
        if scans > MAX_JPEG_SCANS:
            raise ImageError(f"JPEG has {scans} scans, more than the {MAX_JPEG_SCANS} accepted")
    elif data.startswith(b"BM"):
        fmt, (width, height) = "BMP", _bmp_size(data)
    elif re.match(rb"P[1-6]\s", data):
        fmt, (width, height) = "PNM", _pnm_size(data)
    else:
        refused = next((name for magic, name in _REFUSED if data.startswith(magic)), None)
        if refused is None and data[:4] == b"RIFF" and data[8:12] == b"WEBP":
            refused = "WebP"
        if refused is None and data[4:8] == b"ftyp":
            refused = "AVIF/HEIF"
        what = f"{refused} images are not accepted" if refused else "not an image of an accepted format"
        raise ImageError(f"{what} (accepted: PNG, JPEG, BMP, PGM/PPM/PBM)")
    check_size(width, height, f"{fmt} header says")
    return ImageHeader(fmt, width, height)


def check_size(width_px: int, height_px: int, what: str = "image is") -> None:
    """Raise :class:`ImageError` unless a ``width_px`` x ``height_px`` image is within the bounds."""
    if width_px <= 0 or height_px <= 0:
        raise ImageError(f"{what} {width_px}x{height_px} px: an empty image")
    if max(width_px, height_px) > MAX_IMAGE_SIDE_PX or width_px * height_px > MAX_IMAGE_PIXELS:
        raise ImageError(f"{what} {width_px}x{height_px} px, more than the {MAX_IMAGE_SIDE_PX} px a side "
                         f"and {MAX_IMAGE_PIXELS / 1e6:.1f} Mpx accepted (a decompression bomb?)")


def decode_image(data: bytes, grey: bool = True) -> np.ndarray:
    """Decode an untrusted encoded image, after checking the size its header declares.

    Parameters
    ----------
    data : bytes
        A whole PNG, JPEG, BMP or PNM file.
    grey : bool
        True: decode straight to grey, shape (H, W) uint8 (OpenCV's ``IMREAD_GRAYSCALE``). False:
        as stored (``IMREAD_UNCHANGED``: grey, BGR or BGRA, 8 or 16 bits).

    Raises
    ------
    ImageError
        The header is refused (see :func:`read_header`) or the data does not decode.
    """
    header = read_header(data)
    flags = cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_UNCHANGED
    try:
        image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
    except cv2.error as exc:
        raise ImageError(f"{header.format} does not decode: {str(exc).strip().splitlines()[-1]}") from None
    if image is None:
        raise ImageError(f"{header.format} of {header.width_px}x{header.height_px} px does not decode "
                         f"(corrupt or truncated)")
    return image


def read_image_file(path: str | Path, grey: bool = True) -> np.ndarray:
    """Read and decode an untrusted image file (see :func:`decode_image`).

    Raises
    ------
    ImageError
        Not a regular file, unreadable, larger than :data:`MAX_IMAGE_FILE_BYTES`, or refused or
        undecodable; the message gives the reason, without the path.
    """
    try:
        # stat before open: opening a FIFO would wait for a writer
        if not stat.S_ISREG(os.stat(path).st_mode):
            raise ImageError("not a regular file")
        with open(path, "rb") as handle:
            size_bytes = os.fstat(handle.fileno()).st_size
            if size_bytes > MAX_IMAGE_FILE_BYTES:
                raise ImageError(f"the file has {size_bytes} bytes, more than the "
                                 f"{MAX_IMAGE_FILE_BYTES} read for an image")
            data = handle.read(MAX_IMAGE_FILE_BYTES + 1)
    except OSError as exc:
        raise ImageError(f"cannot read: {exc.strerror or exc}") from None
    return decode_image(data, grey)


def encode_grey(image: np.ndarray, compression: str | None, jpeg_quality: int = 90) -> bytes:
    """Bytes of a grey image.

    Parameters
    ----------
    image : ndarray, shape (height_px, width_px), uint8
    compression : {None, "png", "jpeg"}
        None stores the rows as they are (row-major, no padding); ``png`` is lossless, ``jpeg`` lossy.
    jpeg_quality : int
        JPEG quality, 1-100.
    """
    if compression is None:
        return np.ascontiguousarray(image).tobytes()
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if compression == "jpeg" else []
    ok, buffer = cv2.imencode(".jpg" if compression == "jpeg" else ".png", image, params)
    if not ok:
        raise ValueError(f"OpenCV could not encode a {image.shape} image as {compression}")
    return buffer.tobytes()


def decode_raw_grey(data: bytes, width_px: int, height_px: int) -> np.ndarray | None:
    """The image whose rows ``data`` holds, shape (height_px, width_px); None when the size is wrong."""
    if len(data) != width_px * height_px:
        return None
    return np.frombuffer(data, dtype=np.uint8).reshape(height_px, width_px)


def decode_compressed_grey(data: bytes, compression: str, width_px: int, height_px: int) -> np.ndarray:
    """A PNG or JPEG that must be ``width_px`` x ``height_px``, decoded straight to grey, (H, W) uint8.

    Raises
    ------
    ImageError
        The data is not of the named ``compression``, declares another size (checked before
        decoding), or does not decode.
    """
    header = read_header(data)
    if header.format.lower() != compression:
        raise ImageError(f"data is a {header.format} image, not {compression}")
    if (header.width_px, header.height_px) != (width_px, height_px):
        raise ImageError(f"{compression} header says {header.width_px}x{header.height_px} px, "
                         f"expected {width_px}x{height_px}")
    image = decode_image(data)
    if image.shape != (height_px, width_px):
        raise ImageError(f"{compression} decodes to {image.shape[1]}x{image.shape[0]} px, "
                         f"expected {width_px}x{height_px}")
    return image
