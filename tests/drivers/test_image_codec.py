"""The one door for encoded images: header sizes read before decoding, bounds, refused formats; the
files: source and the sim stream going on past a bomb; the camera's non-blocking way to take frames."""

from __future__ import annotations

import os
import struct
import threading
import time

import cv2
import msgpack
import numpy as np
import pytest
from image_bombs import grey_png
from polling import wait_until

from robotd.drivers.camera.capture import BadFrame, CaptureSettings
from robotd.drivers.camera.files import FileSource, FileSourceError, PacedFileReader
from robotd.drivers.camera.image_codec import (
    MAX_IMAGE_PIXELS,
    MAX_IMAGE_SIDE_PX,
    MAX_JPEG_SCANS,
    ImageError,
    check_size,
    decode_compressed_grey,
    decode_image,
    read_header,
    read_image_file,
)
from robotd.drivers.camera.source import open_camera
from robotd.drivers.camera.stream import FramePublisher, decode_frame, encode_frame

IMAGE = (np.arange(48 * 64) % 251).astype(np.uint8).reshape(48, 64)
WAIT_S = 10.0


def encoded(suffix: str, image: np.ndarray = IMAGE, params: tuple = ()) -> bytes:
    ok, buffer = cv2.imencode(suffix, image, list(params))
    assert ok
    return buffer.tobytes()


@pytest.mark.parametrize("suffix, fmt", [(".png", "PNG"), (".jpg", "JPEG"), (".bmp", "BMP"), (".pgm", "PNM")])
def test_header_sizes_of_the_accepted_formats(suffix, fmt):
    data = encoded(suffix)
    header = read_header(data)
    assert (header.format, header.width_px, header.height_px) == (fmt, 64, 48)
    assert decode_image(data).shape == (48, 64)


def test_progressive_jpeg_colour_image_and_text_pnm():
    progressive = encoded(".jpg", cv2.merge([IMAGE] * 3), (cv2.IMWRITE_JPEG_PROGRESSIVE, 1))
    assert read_header(progressive).width_px == 64
    assert decode_image(progressive, grey=False).shape == (48, 64, 3)
    assert decode_image(progressive).shape == (48, 64)
    text = b"P2\n# a comment\n3 2\n255\n0 1 2\n3 4 5\n"
    assert read_header(text).format == "PNM" and decode_image(text).tolist() == [[0, 1, 2], [3, 4, 5]]


def test_a_pnm_header_of_many_comment_marks_is_refused_without_backtracking():
    # with a backtracking pattern, 14 marks took 3 s and each one more doubled it; 2000 would not end
    with pytest.raises(ImageError, match="PNM header has no width and height"):
        read_header(b"P5\n" + b"# " * 2000 + b"x")


@pytest.mark.parametrize("width, height", [(60000, 60000), (30000, 30000), (MAX_IMAGE_SIDE_PX + 1, 10),
                                           (8192, 8192), (0, 10)])
def test_a_declared_size_out_of_bounds_is_refused_before_decoding(width, height):
    with pytest.raises(ImageError, match=rf"PNG header says {width}x{height} px"):
        decode_image(grey_png(width, height, rows=2))


def test_the_bounds_hold_robot_cameras():
    for width, height in ((640, 480), (4056, 3040), (7680, 4320), (MAX_IMAGE_SIDE_PX, MAX_IMAGE_PIXELS // 8192)):
        check_size(width, height)


def test_a_jpeg_header_says_its_size_and_its_scans_are_counted():
    data = encoded(".jpg")
    sof = data.index(b"\xff\xc0")
    claimed = data[:sof + 5] + struct.pack(">HH", 40000, 40000) + data[sof + 9:]
    with pytest.raises(ImageError, match="JPEG header says 40000x40000 px"):
        decode_image(claimed)
    many_scans = data[:-2] + b"\xff\xda\x00\x02" * (MAX_JPEG_SCANS + 1) + b"\xff\xd9"
    with pytest.raises(ImageError, match=f"JPEG has {MAX_JPEG_SCANS + 2} scans"):
        read_header(many_scans)
    with pytest.raises(ImageError, match="no frame header"):
        read_header(b"\xff\xd8\xff\xda\x00\x02")


@pytest.mark.parametrize("data, message", [
    (b"", "empty"),
    (b"II*\x00" + bytes(20), "TIFF images are not accepted"),
    (b"GIF89a" + bytes(20), "GIF images are not accepted"),
    (b"RIFF\x00\x00\x00\x00WEBPVP8 ", "WebP images are not accepted"),
    (b"this is not an image", "not an image of an accepted format"),
    (b"\x89PNG\r\n\x1a\n\x00\x00", "no IHDR chunk"),
])
def test_other_formats_and_broken_headers_are_named(data, message):
    with pytest.raises(ImageError, match=message):
        decode_image(data)


def test_webp_that_opencv_would_decode_is_refused():
    ok, webp = cv2.imencode(".webp", IMAGE)
    assert ok and cv2.imdecode(webp, cv2.IMREAD_GRAYSCALE) is not None
    with pytest.raises(ImageError, match="WebP"):
        decode_image(webp.tobytes())


def test_a_frame_must_be_of_its_encoding_and_size():
    png = encoded(".png")
    assert np.array_equal(decode_compressed_grey(png, "png", 64, 48), IMAGE)
    with pytest.raises(ImageError, match="is a PNG image, not jpeg"):
        decode_compressed_grey(png, "jpeg", 64, 48)
    with pytest.raises(ImageError, match="header says 64x48 px, expected 32x24"):
        decode_compressed_grey(png, "png", 32, 24)
    with pytest.raises(ImageError, match="does not decode"):
        decode_compressed_grey(png[:60], "png", 64, 48)


def test_files_that_are_not_regular_or_too_big_are_not_read(tmp_path):
    fifo = tmp_path / "fifo.png"
    os.mkfifo(fifo)
    with pytest.raises(ImageError, match="not a regular file"):   # would wait for a writer if opened
        read_image_file(fifo)
    with pytest.raises(ImageError, match="not a regular file"):
        read_image_file("/dev/zero")
    big = tmp_path / "big.png"
    with open(big, "wb") as handle:
        handle.truncate(MAX_IMAGE_PIXELS * 5)
    with pytest.raises(ImageError, match="more than the .* read for an image"):
        read_image_file(big)
    with pytest.raises(ImageError, match="cannot read: No such file"):
        read_image_file(tmp_path / "absent.png")


def test_a_files_source_goes_on_past_a_bomb(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    for name, value in (("a.png", 10), ("c.png", 30)):
        cv2.imwrite(str(run / name), np.full((12, 16), value, np.uint8))
    (run / "b.png").write_bytes(grey_png(30000, 30000, rows=3))
    (run / "times.csv").write_text("file,t_capture_s\na.png,0.00\nb.png,0.02\nc.png,0.04\n")
    source = FileSource(run)
    items = list(source.items())
    assert isinstance(items[1], FileSourceError) and "b.png: PNG header says 30000x30000" in str(items[1])
    assert [int(item.image[0, 0]) for item in (items[0], items[2])] == [10, 30]
    with pytest.raises(FileSourceError, match="b.png"):
        list(source)      # plain iteration stops at the first unusable image, as before
    reader = PacedFileReader(source)
    first = reader.read(1.0)
    with pytest.raises(BadFrame, match="30000x30000"):
        while True:
            reader.read(1.0)
    third = reader.read(1.0)
    reader.close()
    assert (int(first.image[0, 0]), third.seq) == (10, 2)


def test_the_sim_stream_refuses_a_bomb_frame():
    body = msgpack.unpackb(encode_frame(3, 1.0, IMAGE, "png"))
    body.update(width=30000, height=30000, data=grey_png(30000, 30000, rows=2))
    with pytest.raises(BadFrame, match="size 30000x30000 px, more than"):
        decode_frame(msgpack.packb(body))
    body.update(width=64, height=48)
    with pytest.raises(BadFrame, match="PNG header says 30000x30000 px, more than"):
        decode_frame(msgpack.packb(body))      # a small message size does not let a bomb through
    body.update(data=encoded(".png", IMAGE[:24, :32]))
    with pytest.raises(BadFrame, match="header says 32x24 px, expected 64x48"):
        decode_frame(msgpack.packb(body))


def test_latest_never_waits_and_on_frame_says_when_to_call_it():
    """An event loop's way: on_frame (capture thread) sets a flag; latest() takes the frame once."""
    publisher = FramePublisher("tcp://127.0.0.1:*")
    ready = threading.Event()
    seen = []

    def on_frame(frame):
        seen.append(frame.seq)
        ready.set()

    stop = threading.Event()

    def publish():
        seq = 0
        while not stop.wait(0.02):
            seq += 1
            publisher.publish_frame(seq, time.monotonic(), IMAGE)

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    camera = open_camera(f"sim:{publisher.endpoint}", width_px=64, height_px=48, fps=50,
                         settings=CaptureSettings(backoff_initial_s=0.01, backoff_max_s=0.05), on_frame=on_frame)
    try:
        assert camera.latest() is None, "nothing yet, and no waiting"
        with camera:
            assert ready.wait(WAIT_S)
            frame = camera.latest()
            assert frame is not None and frame.seq in seen
            again = camera.latest()
            assert again is None or again.seq > frame.seq, "a frame is handed out once"
            assert wait_until(lambda: (f := camera.latest()) is not None and f.seq > frame.seq)
            got = camera.get(WAIT_S)   # the blocking way takes from the same cursor
            assert got is not None and got.seq > frame.seq
    finally:
        stop.set()
        thread.join()
        publisher.close()
