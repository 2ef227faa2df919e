"""The daemon's recorder on real files: order, rotation, retention, and a write that fails mid-run."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading

import numpy as np
from polling import wait_until

from robotd.config import LogSection
from robotd.logfile import LogReader
from robotd.recorder import Recorder

MIB = 2**20


def _section(directory, **changes) -> LogSection:
    values = dict(directory=str(directory), max_file_bytes=MIB, keep_files=20, frames_every_n=1,
                  frame_encoding="mono8", jpeg_quality=90, flush_interval_s=0.05)
    values.update(changes)
    return LogSection(**values)


def test_records_keep_their_order_and_frames_are_encoded(tmp_path):
    recorder = Recorder(_section(tmp_path, frame_encoding="png"), {"robot": {}}, on_error=print).start()
    image = np.arange(64 * 48, dtype=np.uint8).reshape(48, 64)
    for i in range(100):
        recorder.record("encoder", float(i), {"left_ticks": i, "right_ticks": -i}, float(i))
        if i % 10 == 0:
            recorder.record_frame(float(i), float(i) - 0.01, image, i)
    recorder.close()
    (path,) = tmp_path.glob("robotd-*.log")
    with LogReader(path) as reader:
        records = list(reader.records())
        assert reader.header["config"] == {"robot": {}} and reader.header["source"] == "robotd"
    assert [r.t_host_s for r in records] == sorted(r.t_host_s for r in records)
    frames = [r for r in records if r.topic == "frame"]
    assert len(frames) == 10 and frames[0].body["encoding"] == "png"
    from robotd.records import decode_frame

    np.testing.assert_array_equal(decode_frame(frames[3].body), image)


def test_rotation_by_size_keeps_the_newest_files(tmp_path):
    recorder = Recorder(_section(tmp_path, keep_files=2), {}, on_error=print).start()
    image = np.zeros((480, 640), dtype=np.uint8)           # 300 KB a frame: a new file every 4 frames
    for i in range(24):
        recorder.record_frame(float(i), float(i), image, i)
        assert wait_until(lambda: recorder.queued == 0, 30)
        assert wait_until(lambda i=i: recorder.counters["flushes"] > i, 30)   # each frame flushed on its own
    recorder.close()
    files = sorted(tmp_path.glob("robotd-*.log"))
    assert recorder.counters["files"] >= 5 and len(files) == 2
    parts = []
    for path in files:
        with LogReader(path) as reader:
            assert not reader.damage
            parts.append(reader.header["part"])
            assert len(list(reader.records())) >= 1
    assert parts == sorted(parts) and parts[-1] == recorder.counters["files"]


_FILE_TOO_BIG = textwrap.dedent("""
    import resource, signal, sys, time
    import numpy as np
    from robotd.config import LogSection
    from robotd.recorder import Recorder
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)      # a write beyond the limit fails with EFBIG instead
    resource.setrlimit(resource.RLIMIT_FSIZE, (2 * 2**20, 2 * 2**20))
    errors = []
    section = LogSection(sys.argv[1], 2**30, 20, 1, "mono8", 90, 0.05)
    recorder = Recorder(section, {}, on_error=errors.append).start()
    image = np.zeros((480, 640), dtype=np.uint8)
    for i in range(20):
        recorder.record_frame(float(i), float(i), image, i)
        time.sleep(0.1)
    recorder.record("encoder", 99.0, {"left_ticks": 1, "right_ticks": 1}, 99.0)   # dropped, counted
    recorder.close()
    print(errors[0] if errors else "no error")
    print(recorder.status()["recording"], recorder.counters["dropped"])
""")


def test_a_failing_disk_stops_recording_with_one_error_and_keeps_what_was_written(tmp_path):
    result = subprocess.run([sys.executable, "-c", _FILE_TOO_BIG, str(tmp_path)], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    error, state = result.stdout.strip().splitlines()
    assert "cannot write" in error and "robotd-" in error
    assert state.split()[0] == "False" and int(state.split()[1]) >= 1
    (path,) = tmp_path.glob("robotd-*.log")
    with LogReader(path) as reader:
        frames = list(reader.records(["frame"]))
    assert 1 <= len(frames) <= 7        # 2 MiB of 300 KB frames, the torn one reported as damage


def test_an_unusable_directory_is_an_error_not_an_exception(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    errors: list[str] = []
    done = threading.Event()

    def failed(reason: str) -> None:
        errors.append(reason)
        done.set()
    recorder = Recorder(_section(blocker / "logs"), {}, on_error=failed).start()
    recorder.record("encoder", 1.0, {"left_ticks": 1, "right_ticks": 1}, 1.0)
    recorder.close()
    assert done.is_set() and "log.directory" in errors[0]
    assert recorder.status()["recording"] is False and recorder.counters["dropped"] == 1
