"""Camera sources: missing device, stalls and reopen, wrong-sized and frozen frames, file sources.

Everything runs on real parts: a V4L2 path that does not exist, a real ``cv2.VideoCapture`` on a
video written with ``cv2.VideoWriter``, real ZeroMQ sockets, real image files.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path

import cv2
import msgpack
import numpy as np
import pytest
from polling import wait_until

from robotd.drivers.camera.capture import BadFrame, Camera, CameraError, CameraState, CaptureSettings
from robotd.drivers.camera.files import FileSource, FileSourceError, PacedFileReader
from robotd.drivers.camera.source import SourceError, open_camera, parse_source
from robotd.drivers.camera.stream import FramePublisher, decode_frame, encode_frame
from robotd.drivers.camera.v4l2 import V4L2Reader, decode_mjpeg_grey, decode_yuyv_luma
from robotd.vision.pipeline import to_grey

WAIT_S = 10.0  # generous: the machine is shared and loaded


def write_video(path: Path, frames: int, size_px: tuple[int, int], fps: float = 25.0) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size_px, isColor=False)
    assert writer.isOpened()
    for i in range(frames):
        writer.write(np.full((size_px[1], size_px[0]), (i * 23) % 256, np.uint8))
    writer.release()


# --- source strings ------------------------------------------------------------------------------
def test_parse_source_kinds_and_errors():
    assert parse_source("v4l2:/dev/video2") == ("v4l2", "/dev/video2")
    assert parse_source("v4l2:1") == ("v4l2", "/dev/video1")
    assert parse_source("sim") == ("sim", "tcp://127.0.0.1:5560")
    assert parse_source("files:/data/run") == ("files", "/data/run")
    with pytest.raises(SourceError, match="camera.source"):
        parse_source("usb:/dev/video0")
    with pytest.raises(SourceError, match="names no device"):
        parse_source("v4l2:")


def test_files_source_that_does_not_exist_is_a_config_error(tmp_path):
    with pytest.raises(SourceError, match=r"camera.source: .*missing.*no such file"):
        open_camera(f"files:{tmp_path / 'missing'}")


# --- V4L2: missing device at start-up ---------------------------------------------------------------
def test_missing_v4l2_device_names_device_and_key_and_retries(tmp_path, caplog):
    device = tmp_path / "video-not-here"
    statuses = []
    camera = open_camera(f"v4l2:{device}", settings=CaptureSettings(backoff_initial_s=0.01,
                                                                    backoff_max_s=0.02),
                         on_status=statuses.append)
    with caplog.at_level(logging.DEBUG, logger="robotd.drivers.camera.capture"), camera:
        assert wait_until(lambda: camera.counters.get("open_failures", 0) >= 3)
        status = camera.status
        assert camera.get(0.05) is None
    assert status.state is CameraState.DOWN
    assert str(device) in status.reason and "camera.source" in status.reason
    assert "no such device" in status.reason
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1, "only the first failure is a warning; retries are quiet"
    assert str(device) in warnings[0].getMessage()
    # a state change is reported once, not once per retry
    assert [s.state for s in statuses].count(CameraState.DOWN) == 1


def test_v4l2_device_that_appears_later_is_opened(tmp_path):
    """The retry loop picks a device up when it appears (here: a video file under the device path)."""
    device = tmp_path / "video0"
    frames_made = threading.Event()

    def open_reader():
        if not frames_made.is_set():
            raise CameraError(f"camera {device}: no such device")
        return V4L2Reader(cv2.VideoCapture(str(device)), f"v4l2:{device}")

    camera = Camera(open_reader, "v4l2:test", CaptureSettings(frame_period_s=0.01, backoff_initial_s=0.01,
                                                              backoff_max_s=0.05, expected_size_px=(32, 24)))
    with camera:
        assert wait_until(lambda: camera.counters.get("open_failures", 0) >= 2)
        write_video(device.with_suffix(".avi"), 5, (32, 24))
        device.with_suffix(".avi").rename(device)
        frames_made.set()
        frame = camera.get(WAIT_S)
    assert frame is not None and frame.image.shape == (24, 32)
    assert camera.counters["opens"] >= 1


# --- the capture thread fed by a real cv2.VideoCapture ----------------------------------------------
def test_video_capture_frames_newest_only_then_reopen_after_the_stream_ends(tmp_path):
    video = tmp_path / "clip.avi"
    write_video(video, 40, (64, 48))
    camera = Camera(lambda: V4L2Reader(cv2.VideoCapture(str(video)), "file-as-camera"), "file-as-camera",
                    CaptureSettings(frame_period_s=0.01, backoff_initial_s=0.01, backoff_max_s=0.02,
                                    expected_size_px=(64, 48)))
    with camera:
        first = camera.get(WAIT_S)
        # the end of the file fails grab() exactly like an unplugged camera: read error, reopen
        assert wait_until(lambda: camera.counters.get("opens", 0) >= 3)
        later = camera.get(WAIT_S)
    counters = camera.counters
    assert first is not None and later is not None
    assert first.image.dtype == np.uint8 and first.image.shape == (48, 64)
    assert counters["read_errors"] >= 2
    # the file's presentation times are not host monotonic times: receive time used, counted
    assert counters["stamp_fallback"] >= 1
    assert later.t_capture_s > first.t_capture_s
    assert first.t_received_s >= first.t_capture_s
    # frames that nobody took in time are replaced, not queued
    assert counters["superseded"] > 0
    assert counters["frames"] >= counters["superseded"]


def test_wrong_sized_frames_rejected_with_reason_then_stall_and_reopen(tmp_path):
    video = tmp_path / "small.avi"
    write_video(video, 400, (32, 24))
    camera = Camera(lambda: V4L2Reader(cv2.VideoCapture(str(video)), "small"), "v4l2:small",
                    CaptureSettings(frame_period_s=0.005, stall_periods=4, backoff_initial_s=0.01,
                                    backoff_max_s=0.02, expected_size_px=(64, 48)))
    with camera:
        assert wait_until(lambda: camera.counters.get("stalls", 0) >= 2)
        assert camera.get(0.05) is None
        status = camera.status
    counters = camera.counters
    assert counters.get("frames", 0) == 0
    assert counters["rejected_size"] >= 2
    assert camera.last_rejection.endswith("is 32x24 px but the calibration is 64x48 px")
    assert counters["opens"] >= 2, "a stall closes and reopens the device"
    assert status.state in (CameraState.STALLED, CameraState.DOWN)


# --- the sim: stream ----------------------------------------------------------------------------------
class Publisher:
    """Publishes frames on a thread at a fixed rate; what it sends can be switched while it runs."""

    def __init__(self, size_px=(64, 48), period_s=0.01):
        self.pub = FramePublisher("tcp://127.0.0.1:*")
        self.size_px = size_px
        self.period_s = period_s
        self.mode = "normal"      # normal | silent | frozen
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.seq = 0

    def _run(self):
        frozen_stamp = None
        while not self._stop.wait(self.period_s):
            self.seq += 1
            if self.mode == "silent":
                continue
            stamp = time.monotonic()
            if self.mode == "frozen":
                frozen_stamp = frozen_stamp or stamp
                stamp = frozen_stamp
            image = np.full((self.size_px[1], self.size_px[0]), self.seq % 256, np.uint8)
            self.pub.publish_frame(self.seq, stamp, image)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.pub.close()


def sim_camera(endpoint, size_px=(64, 48)):
    return open_camera(f"sim:{endpoint}", width_px=size_px[0], height_px=size_px[1], fps=100,
                       settings=CaptureSettings(stall_periods=10, backoff_initial_s=0.01,
                                                backoff_max_s=0.05))


def test_sim_source_with_no_frames_stalls_reopens_and_recovers():
    with Publisher() as publisher:
        camera = sim_camera(publisher.pub.endpoint)
        with camera:
            assert camera.get(WAIT_S) is not None
            publisher.mode = "silent"
            assert wait_until(lambda: camera.status.state is CameraState.STALLED)
            stalled = camera.status
            stalls = camera.counters["stalls"]
            opens = camera.counters["opens"]
            assert wait_until(lambda: camera.counters["opens"] > opens), "reopen attempted"
            publisher.mode = "normal"
            assert wait_until(lambda: camera.status.state is CameraState.UP)
            frame = camera.get(WAIT_S)
        assert frame is not None and frame.image.shape == (48, 64)
        assert stalls >= 1
        assert stalled.reason.startswith(f"sim:{publisher.pub.endpoint}: no good frame within 0.10 s "
                                         f"(10 frame periods)")


def test_sim_source_rejects_frozen_frames_by_stamp():
    with Publisher() as publisher:
        camera = sim_camera(publisher.pub.endpoint)
        with camera:
            assert camera.get(WAIT_S) is not None
            publisher.mode = "frozen"
            assert wait_until(lambda: camera.counters.get("rejected_stamp", 0) >= 3)
            assert wait_until(lambda: camera.counters.get("stalls", 0) >= 1)
            assert "is not after the previous" in camera.last_rejection
            publisher.mode = "normal"
            assert wait_until(lambda: camera.status.state is CameraState.UP)


def test_sim_source_wrong_size_counted():
    with Publisher(size_px=(32, 24)) as publisher:
        camera = sim_camera(publisher.pub.endpoint, size_px=(64, 48))
        with camera:
            assert wait_until(lambda: camera.counters.get("rejected_size", 0) >= 3)
            assert camera.latest() is None
        assert "32x24 px but the calibration is 64x48 px" in camera.last_rejection


def test_frame_message_round_trip_and_corrupt_messages():
    image = (np.arange(48 * 64) % 251).astype(np.uint8).reshape(48, 64)
    for encoding in ("mono8", "png"):
        raw = decode_frame(encode_frame(7, 12.5, image, encoding))
        assert raw.seq == 7 and raw.t_capture_s == 12.5
        np.testing.assert_array_equal(raw.image, image)
    jpeg = decode_frame(encode_frame(1, 1.0, image, "jpeg")).image
    assert jpeg.shape == image.shape
    with pytest.raises(BadFrame, match="not msgpack|expected a map"):
        decode_frame(b"\xc1garbage")
    body = msgpack.unpackb(encode_frame(1, 1.0, image))
    body["data"] = body["data"][:-10]
    with pytest.raises(BadFrame, match="'data' has 3062 bytes for 64x48 mono8"):
        decode_frame(msgpack.packb(body))
    body["v"] = 2
    with pytest.raises(BadFrame, match="wire version 2"):
        decode_frame(msgpack.packb(body))


# --- V4L2 raw-buffer decoders -------------------------------------------------------------------------
def test_yuyv_luma_and_mjpeg_decoders():
    grey = (np.arange(24 * 32) % 256).astype(np.uint8).reshape(24, 32)
    yuyv = np.empty((24, 64), np.uint8)
    yuyv[:, 0::2] = grey
    yuyv[:, 1::2] = 128
    np.testing.assert_array_equal(decode_yuyv_luma(yuyv.reshape(1, -1), 32, 24), grey)
    with pytest.raises(BadFrame, match="does not fit 32x24"):
        decode_yuyv_luma(yuyv.reshape(-1)[:-2], 32, 24)
    ok, jpeg = cv2.imencode(".jpg", grey, [cv2.IMWRITE_JPEG_QUALITY, 100])
    assert np.abs(decode_mjpeg_grey(jpeg, 32, 24).astype(int) - grey).max() <= 3
    with pytest.raises(BadFrame, match="not an image of an accepted format"):
        decode_mjpeg_grey(jpeg[: len(jpeg) // 3][::-1], 32, 24)
    with pytest.raises(BadFrame, match="does not decode"):
        decode_mjpeg_grey(jpeg[: len(jpeg) // 3], 32, 24)
    with pytest.raises(BadFrame, match="header says 32x24 px, expected 64x48"):
        decode_mjpeg_grey(jpeg, 64, 48)


# --- file sources -------------------------------------------------------------------------------------
def make_image_dir(path: Path, times_s: list[float], names: list[str] | None = None) -> list[str]:
    path.mkdir()
    names = names or [f"frame{i:03d}.png" for i in range(len(times_s))]
    for i, name in enumerate(names):
        cv2.imwrite(str(path / name), np.full((12, 16), 10 * i, np.uint8))
    return names


def test_image_directory_with_times_csv_sorted_by_time(tmp_path):
    names = make_image_dir(tmp_path / "run", [0, 0, 0], ["b.png", "a.png", "c.jpg"])
    (tmp_path / "run" / "times.csv").write_text("file,t_capture_s\nb.png,1.50\na.png,1.25\nc.jpg,2.0\n")
    frames = list(FileSource(tmp_path / "run"))
    assert [f.t_capture_s for f in frames] == [1.25, 1.5, 2.0]
    assert [int(f.image[0, 0]) for f in frames] == [10, 0, 20]  # a.png was written second
    assert [f.seq for f in frames] == [0, 1, 2]
    assert names == ["b.png", "a.png", "c.jpg"]


def test_image_directory_with_times_json_list_in_name_order(tmp_path):
    make_image_dir(tmp_path / "run", [0, 0, 0])
    (tmp_path / "run" / "times.json").write_text(json.dumps([0.1, 0.2, 0.35]))
    source = FileSource(tmp_path / "run")
    assert len(source) == 3
    assert [f.t_capture_s for f in source] == [0.1, 0.2, 0.35]
    assert [int(f.image[0, 0]) for f in source] == [0, 10, 20]


@pytest.mark.parametrize("times_text, message", [
    ("t_capture_s\n0.1\n0.1\n0.2\n", r"frame 2 .* is not after frame 1"),
    ("t_capture_s\n0.1\n0.2\n", r"2 times for 3 images"),
    ("t_capture_s\n0.1\nabc\n0.3\n", r"line 3: expected a number"),
    ("time\n0.1\n0.2\n0.3\n", r"no 't_capture_s' column"),
    ("t_capture_s\n0.1\nnan\n0.3\n", r"entry 2: time nan is not finite"),
])
def test_bad_times_named_with_file_and_row(tmp_path, times_text, message):
    make_image_dir(tmp_path / "run", [0, 0, 0])
    (tmp_path / "run" / "times.csv").write_text(times_text)
    with pytest.raises(FileSourceError, match=message) as info:
        FileSource(tmp_path / "run")
    assert "times.csv" in str(info.value)


def test_missing_times_and_listed_missing_file(tmp_path):
    make_image_dir(tmp_path / "run", [0, 0])
    with pytest.raises(FileSourceError, match="no times.csv or times.json"):
        FileSource(tmp_path / "run")
    (tmp_path / "run" / "times.csv").write_text("file,t_capture_s\nframe000.png,1\nghost.png,2\n")
    with pytest.raises(FileSourceError, match="ghost.png, which does not exist"):
        FileSource(tmp_path / "run")


def test_video_times_from_sidecar_and_from_container(tmp_path):
    video = tmp_path / "clip.avi"
    write_video(video, 6, (32, 24), fps=25.0)
    container = [f.t_capture_s for f in FileSource(video)]
    assert container == pytest.approx([0.0, 0.04, 0.08, 0.12, 0.16, 0.2])
    (tmp_path / "clip.avi.times.csv").write_text("t_capture_s\n" + "\n".join(
        str(10 + 0.033 * i) for i in range(6)))
    frames = list(FileSource(video))
    assert [f.t_capture_s for f in frames] == pytest.approx([10 + 0.033 * i for i in range(6)])
    assert frames[0].image.shape == (24, 32) and frames[0].image.ndim == 2
    (tmp_path / "clip.avi.times.csv").write_text("t_capture_s\n1\n2\n3\n")
    with pytest.raises(FileSourceError, match="more frames than the 3 times"):
        list(FileSource(video))


def test_paced_file_reader_keeps_recorded_spacing_on_host_clock(tmp_path):
    make_image_dir(tmp_path / "run", [0, 0, 0, 0])
    (tmp_path / "run" / "times.csv").write_text("t_capture_s\n100.0\n100.05\n100.10\n100.20\n")
    reader = PacedFileReader(FileSource(tmp_path / "run"))
    stamps = []
    deadline = time.monotonic() + WAIT_S
    while len(stamps) < 4 and time.monotonic() < deadline:
        raw = reader.read(0.02)
        if raw is not None:
            stamps.append(raw.t_capture_s)
            assert raw.t_capture_s <= time.monotonic()
    reader.close()
    assert np.diff(stamps) == pytest.approx([0.05, 0.05, 0.10], abs=1e-9)
    assert reader.read(0.01) is None  # after the end: nothing (the camera will see a stall)


def test_path_that_is_not_a_capture_device_is_reported_and_retried(tmp_path):
    not_a_camera = tmp_path / "video0"
    not_a_camera.write_bytes(b"\x00" * 16)
    camera = open_camera(f"v4l2:{not_a_camera}", settings=CaptureSettings(backoff_initial_s=0.01,
                                                                          backoff_max_s=0.02))
    with camera:
        assert wait_until(lambda: camera.counters.get("open_failures", 0) >= 2)
        status = camera.status
    assert status.state is CameraState.DOWN
    assert f"camera {not_a_camera}: OpenCV's V4L2 backend cannot open it" in status.reason
    assert "camera.source" in status.reason


def test_files_source_string_plays_a_directory_live_on_the_host_clock(tmp_path):
    make_image_dir(tmp_path / "run", [0, 0, 0])
    # 0.2 s apart: a loaded machine still takes every frame before the next replaces it
    (tmp_path / "run" / "times.csv").write_text("t_capture_s\n5.0\n5.2\n5.4\n")
    camera = open_camera(f"files:{tmp_path / 'run'}", width_px=16, height_px=12, fps=5.0)
    frames = []
    with camera:
        while len(frames) < 3:
            frame = camera.get(WAIT_S)
            assert frame is not None, camera.status
            frames.append(frame)
    assert [int(f.image[0, 0]) for f in frames] == [0, 10, 20]
    assert abs(frames[0].t_capture_s - time.monotonic()) < WAIT_S
    assert np.diff([f.t_capture_s for f in frames]) == pytest.approx([0.2, 0.2], abs=1e-9)


def test_v4l2_reader_stamps_from_the_capture_position_plus_half_the_exposure(tmp_path):
    """The reader takes ``CAP_PROP_POS_MSEC`` right after ``grab()`` (the V4L2 buffer stamp on a
    camera; the presentation time on this 25 fps file) and shifts it to the exposure midpoint."""
    video = tmp_path / "clip.avi"
    write_video(video, 4, (32, 24), fps=25.0)
    reader = V4L2Reader(cv2.VideoCapture(str(video)), "clip", stamp_offset_s=0.005)
    frames = [reader.read(1.0) for _ in range(4)]
    with pytest.raises(CameraError, match="clip: no frame from the device"):
        reader.read(1.0)
    reader.close()
    assert [f.t_capture_s for f in frames] == pytest.approx([0.005, 0.045, 0.085, 0.125], abs=1e-9)
    assert [f.seq for f in frames] == [1, 2, 3, 4]
    assert [int(to_grey(f.image)[0, 0]) for f in frames] == pytest.approx([0, 23, 46, 69], abs=2)


def test_unexpected_device_errors_reopen_instead_of_killing_the_thread(tmp_path):
    """An OpenCV error out of a decoder (here: YUYV decoding of a BGR frame) is a read error."""
    video = tmp_path / "clip.avi"
    write_video(video, 5, (32, 24))

    def open_reader():
        return V4L2Reader(cv2.VideoCapture(str(video)), "clip",
                          decode=lambda raw: cv2.cvtColor(raw, cv2.COLOR_YUV2GRAY_YUYV))

    statuses = []

    def flaky_owner(status):
        statuses.append(status)
        raise RuntimeError("the owner's callback is broken")

    camera = Camera(open_reader, "v4l2:clip", CaptureSettings(backoff_initial_s=0.01, backoff_max_s=0.02),
                    on_status=flaky_owner)
    with camera:
        assert wait_until(lambda: camera.counters.get("read_errors", 0) >= 3)
        status = camera.status
    assert status.state is CameraState.DOWN
    assert status.reason.startswith("v4l2:clip: unexpected error: OpenCV")
    assert statuses[-1].state is CameraState.STOPPED, "the thread ran to a clean stop"
