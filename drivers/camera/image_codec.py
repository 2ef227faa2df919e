"""Grey images as bytes: the rows as they are, or PNG / JPEG.

One codec for every place a frame is sent or stored: the simulator's frame stream
(:mod:`drivers.camera.stream`) and the log's frame records (:mod:`robotd.records`). Each caller keeps
its own encoding names and words its own errors; this module only turns images into bytes and back.
"""

from __future__ import annotations

import cv2
import numpy as np

COMPRESSIONS = ("png", "jpeg")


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


def decode_compressed_grey(data: bytes) -> np.ndarray | None:
    """A PNG or JPEG decoded straight to grey, (H, W) uint8; None when it does not decode."""
    return cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
