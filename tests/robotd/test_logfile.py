"""The framed log: round trip of every topic, cuts at every byte, flipped bytes, SIGKILL."""

import math
import os
import signal
import subprocess
import sys
import zlib
from types import SimpleNamespace

import numpy as np
import pytest

import robotd
from robotd import records
from robotd.logfile import MAGIC, SYNC, LogFormatError, LogReader, LogWriter, copy_log, encode_frame

CONFIG = {"robot": {"wheel_radius_m": 0.05, "wheel_base_m": 0.3, "ticks_per_rev": 2048}}


def write_short_log(path, n_encoder=12):
    """A small log of encoder samples with one of every other kind in between; returns the list of
    (topic, t_host_s, t_sensor_s, body) written."""
    written = []
    with LogWriter(path, CONFIG) as log:
        for i in range(n_encoder):
            entry = ("encoder", 1.0 + 0.01 * i + 0.0005, 1.0 + 0.01 * i,
                     records.encoder_body(100 * i, 2**32 - 5 + i, mcu_seq=i, mcu_time_us=10_000 * i))
            written.append(entry)
            if i == 5:
                written.append(("event", 1.06, None, records.event_body("note", "half way", count=3)))
        for entry in written:
            log.write(entry[0], entry[1], entry[3], t_sensor_s=entry[2])
    return written


def as_tuples(reader):
    return [(r.topic, r.t_host_s, r.t_sensor_s, r.body) for r in reader]


def record_ends(path):
    """End offset of each data record, from an intact file."""
    with LogReader(path) as log:
        offsets = [r.offset for r in log] + [log.size_bytes]
    return offsets[1:]


def test_header_and_sequence(tmp_path):
    path = tmp_path / "a.log"
    write_short_log(path)
    with LogReader(path) as log:
        assert log.header["format"] == "robotd-log"
        assert log.header["schema_version"] == 1
        assert log.header["software_version"] == robotd.__version__
        assert log.header["config"] == CONFIG
        assert [r.seq for r in log] == list(range(13))
        assert log.damage == []
    assert path.read_bytes().startswith(MAGIC + SYNC)


def test_round_trip_of_every_topic(tmp_path):
    image = (np.arange(48 * 64) % 251).astype(np.uint8).reshape(48, 64)
    cov2 = np.array([[1e-4, 2e-6], [2e-6, 4e-4]])
    measurement = SimpleNamespace(ok=True, yaw_rad=0.01, pitch_rad=0.05, lateral_m=-0.2, cov=cov2,
                                  vp_px=np.array([320.5, 200.25]), corners=("floor_left", "floor_right"),
                                  error=None, lines_px=np.zeros((7, 4)),
                                  timings_s={"edges": 0.001, "total": 0.004})
    decision = SimpleNamespace(accepted=True, probability=0.97, reason="accepted",
                               innovation=np.array([0.001, -0.01]))
    estimate = SimpleNamespace(t_s=2.0, state=np.array([1.0, -0.2, 0.1, 1.01, 0.99, 1.02]),
                               cov=np.diag(np.arange(1.0, 7.0)), odom_pose=np.array([1.1, -0.1, 0.12]))
    bodies = {
        "encoder": records.encoder_body(2**32 - 1, 7, 65535, 2**32 - 1),
        "frame": records.frame_body(image, "mono8", source_seq=4),
        "vision": records.vision_body(measurement, decision),
        "pose": records.pose_body(estimate),
        "odom": records.odom_body(estimate),
        "command": records.command_body(0.3, -0.25, 17),
        "event": records.event_body("mcu_reconnected", "link back", attempts=2),
        "truth": records.planar_pose_body(1.0, -0.21, 0.099),
    }
    assert tuple(bodies) == records.TOPICS
    path = tmp_path / "all.log"
    with LogWriter(path, CONFIG) as log:
        for i, (topic, body) in enumerate(bodies.items()):
            log.write(topic, 2.0 + i, body, t_sensor_s=None if topic in ("command", "event") else 1.5 + i)
    with LogReader(path) as log:
        got = {r.topic: r for r in log}
    assert {topic: r.body for topic, r in got.items()} == bodies
    assert got["command"].t_sensor_s is None and got["truth"].t_sensor_s == 8.5
    assert np.array_equal(records.decode_frame(got["frame"].body), image)
    assert records.parse_encoder(got["encoder"].body) == (2**32 - 1, 7)
    yaw, lateral, cov = records.parse_vision(got["vision"].body)
    assert (yaw, lateral) == (0.01, -0.2) and np.array_equal(cov, cov2)
    assert got["vision"].body["decision"]["probability"] == 0.97
    state, cov6 = records.parse_pose(got["pose"].body)
    assert np.array_equal(state, estimate.state) and np.array_equal(cov6, estimate.cov)
    assert records.parse_planar_pose(got["odom"].body, "odom") == (1.1, -0.1, 0.12)


@pytest.mark.parametrize("encoding", ["png", "jpeg"])
def test_encoded_frames(encoding):
    image = np.tile(np.linspace(0, 255, 80).astype(np.uint8), (60, 1))
    body = records.frame_body(image, encoding, jpeg_quality=95)
    decoded = records.decode_frame(body)
    assert decoded.shape == (60, 80)
    assert np.abs(decoded.astype(int) - image).max() <= (0 if encoding == "png" else 8)


def test_bad_frame_bodies_name_the_key():
    body = records.frame_body(np.zeros((4, 5), np.uint8))
    with pytest.raises(records.RecordError, match="expected 5x4"):
        records.decode_frame({**body, "data": b"\0" * 19})
    with pytest.raises(records.RecordError, match="lacks key 'encoding'"):
        records.decode_frame({k: v for k, v in body.items() if k != "encoding"})
    with pytest.raises(records.RecordError, match="undecodable"):
        records.decode_frame({**body, "encoding": "png", "data": b"not a png"})


def test_cut_at_every_byte_keeps_every_complete_record(tmp_path):
    path = tmp_path / "full.log"
    written = write_short_log(path)
    data = path.read_bytes()
    ends = record_ends(path)
    cut = tmp_path / "cut.log"
    cut.write_bytes(b"")
    with pytest.raises(LogFormatError, match="empty file"):     # nothing at all is not a log
        LogReader(cut)
    for size in range(1, len(data) + 1):
        cut.write_bytes(data[:size])
        with LogReader(cut) as log:
            got = as_tuples(log)
            damage = log.damage
        complete = sum(1 for end in ends if end <= size)
        assert got == written[:complete], size
        # whatever was cut off mid-record is reported, and nothing else
        tail = size - (ends[complete - 1] if complete else 0)
        if complete and tail:
            assert damage == [(ends[complete - 1], tail, "truncated record at end of file")], size
        elif complete:
            assert damage == [], size


def test_flipped_bytes_cost_only_the_records_they_hit(tmp_path):
    path = tmp_path / "full.log"
    written = write_short_log(path)
    data = bytearray(path.read_bytes())
    with LogReader(path) as log:
        offsets = [r.offset for r in log]
    # corrupt the body of record 3, the length field of record 7 and the sync marker of record 10
    data[offsets[3] + 20] ^= 0x40
    data[offsets[7] + 5] ^= 0x01
    data[offsets[10]] ^= 0xFF
    path.write_bytes(bytes(data))
    with LogReader(path) as log:
        got = as_tuples(log)
        damage = log.damage
    assert got == [w for i, w in enumerate(written) if i not in (3, 7, 10)]
    assert [(d.offset, d.length) for d in damage] == [
        (offsets[i], offsets[i + 1] - offsets[i]) for i in (3, 7, 10)]
    assert [d.reason for d in damage] == ["CRC mismatch", "CRC mismatch", "no sync marker"]


def test_damaged_header_still_yields_records(tmp_path):
    path = tmp_path / "h.log"
    written = write_short_log(path)
    data = bytearray(path.read_bytes())
    data[len(MAGIC) + 12] ^= 0x10
    path.write_bytes(bytes(data))
    with LogReader(path) as log:
        assert log.header is None
        assert as_tuples(log) == written
        assert log.damage[0].offset == len(MAGIC) and "header" in log.damage[0].reason


def test_garbage_between_records_is_skipped(tmp_path):
    path = tmp_path / "g.log"
    written = write_short_log(path)
    data = path.read_bytes()
    with LogReader(path) as log:
        offsets = [r.offset for r in log]
    junk = b"\x00" * 5 + SYNC + b"\xff\xff\x00\x00" + SYNC + b"\x03\x00\x00\x00abc" + b"1234"
    path.write_bytes(data[:offsets[4]] + junk + data[offsets[4]:])
    with LogReader(path) as log:
        assert as_tuples(log) == written
        assert log.damage == [(offsets[4], len(junk), "no sync marker")]


def test_not_a_log(tmp_path):
    path = tmp_path / "x.log"
    path.write_bytes(b"hello, this is text\n")
    with pytest.raises(LogFormatError, match="x.log: not a robotd log"):
        LogReader(path)
    with pytest.raises(LogFormatError, match="missing.log: cannot open log"):
        LogReader(tmp_path / "missing.log")


def test_newer_schema_is_refused(tmp_path):
    path = tmp_path / "new.log"
    import msgpack

    from robotd.logfile import encode_frame
    header = msgpack.packb({"format": "robotd-log", "schema_version": 99, "software_version": "9",
                            "config": {}})
    path.write_bytes(MAGIC + encode_frame(header))
    with pytest.raises(LogFormatError, match="schema version 99"):
        LogReader(path)


def test_frame_layout_is_as_documented():
    from robotd.logfile import encode_frame
    frame = encode_frame(b"\x93\x01\x02\x03")
    assert frame[:4] == SYNC
    assert frame[4:8] == (4).to_bytes(4, "little")
    assert frame[8:12] == b"\x93\x01\x02\x03"
    assert int.from_bytes(frame[12:], "little") == zlib.crc32(frame[4:12])


def test_sigkill_while_logging_keeps_earlier_records(tmp_path):
    path = tmp_path / "killed.log"
    script = (
        "import sys\n"
        "from robotd.logfile import LogWriter\n"
        "log = LogWriter(sys.argv[1], {})\n"
        "i = 0\n"
        "while True:\n"
        "    log.write('encoder', float(i), {'left_ticks': i, 'right_ticks': -i, 'pad': b'x' * 5000})\n"
        "    i += 1\n"
        "    if i == 200:\n"
        "        print('ready', flush=True)\n")
    proc = subprocess.Popen([sys.executable, "-c", script, str(path)], stdout=subprocess.PIPE)
    try:
        assert proc.stdout.readline().strip() == b"ready"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    with LogReader(path) as log:
        got = list(log)
        damage = log.damage
    assert len(got) >= 200
    assert [r.body["left_ticks"] for r in got] == list(range(len(got)))
    assert all(d.reason == "truncated record at end of file" for d in damage) and len(damage) <= 1


def test_numpy_values_are_stored_as_plain_numbers(tmp_path):
    path = tmp_path / "np.log"
    with LogWriter(path, {"gain": np.float64(2.5)}) as log:
        log.write("odom", np.float64(1.0), {"x_m": np.float32(0.5), "v": np.arange(3)})
    with LogReader(path) as log:
        (record,) = list(log)
        assert log.header["config"] == {"gain": 2.5}
    assert record.body == {"x_m": 0.5, "v": [0, 1, 2]} and math.isclose(record.t_host_s, 1.0)


def test_worked_example_of_the_documentation(tmp_path):
    """docs/log-format.md shows these exact bytes; a writer change that alters them breaks readers."""
    documented = bytes.fromhex(
        "89524254444c4f47c152424c5f00000084a6666f726d6174aa726f626f74642d6c6f67ae736368656d615f7665"
        "7273696f6e01b0736f6674776172655f76657273696f6ea5302e312e30a6636f6e66696781a5726f626f7481ac"
        "776865656c5f626173655f6dcb3fd33333333333335cc3eb87c152424c5600000095a7656e636f64657200cb40"
        "2800c49ba5e354cb402800000000000084aa6c6566745f7469636b73cd03e8ab72696768745f7469636b73ceff"
        "fffffaa76d63755f73657107ab6d63755f74696d655f7573ce00b71b0038d5e34f")
    path = tmp_path / "example.log"
    with LogWriter(path, {"robot": {"wheel_base_m": 0.3}}, "0.1.0") as log:
        log.write("encoder", 12.0015, records.encoder_body(1000, 4294967290, 7, 12_000_000), t_sensor_s=12.0)
    assert path.read_bytes() == documented


@pytest.mark.parametrize("flush_each_record", [True, False])
def test_camera_sized_frames_are_framed_like_any_record(tmp_path, flush_each_record):
    """Frames with a large blob take the copy-saving write path; the bytes on disk are the same."""
    import msgpack

    from robotd.logfile import encode_frame

    rng = np.random.default_rng(5)
    images = [rng.integers(0, 256, (480, 640), dtype=np.uint8) for _ in range(3)]
    path = tmp_path / "frames.log"
    with LogWriter(path, {"k": 1}, flush_each_record=flush_each_record) as log:
        for seq, image in enumerate(images):
            log.write("frame", 1.0 + seq, records.frame_body(image, source_seq=seq), t_sensor_s=0.9 + seq)
            log.write("encoder", 1.5 + seq, records.encoder_body(seq, seq), t_sensor_s=1.5 + seq)
    data = path.read_bytes()
    first = encode_frame(msgpack.packb(["frame", 0, 1.0, 0.9, records.frame_body(images[0], source_seq=0)],
                                       use_bin_type=True))
    assert first in data
    with LogReader(path) as log:
        got = list(log)
        assert log.damage == []
    assert [r.topic for r in got] == ["frame", "encoder"] * 3
    for seq, image in enumerate(images):
        np.testing.assert_array_equal(records.decode_frame(got[2 * seq].body), image)


def streamed(log, block_records=3):
    """stream() expanded back to (topic, t_host_s, t_sensor_s, seq, body, offset) per record."""
    from robotd.logfile import EncoderBlock

    out = []
    for item in log.stream(block_records=block_records):
        if isinstance(item, EncoderBlock):
            out += [("encoder", t_host, t_sensor, seq, body, offset) for offset, seq, t_host, t_sensor, body
                    in zip(item.offset.tolist(), item.seq.tolist(), item.t_host_s.tolist(),
                           item.t_sensor_s.tolist(), item.bodies())]
        else:
            out.append(tuple(item))
    return out


def test_stream_equals_records_on_intact_cut_and_corrupted_logs(tmp_path):
    """The compiled encoder scanner gives what the general reader gives, damage included."""
    path = tmp_path / "run.log"
    written = write_short_log(path, n_encoder=20)
    with LogWriter(tmp_path / "odd.log", CONFIG) as log:    # integers of every msgpack width, and
        for value in (0, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 2**63 - 1, 2**64 - 1, -1):
            log.write("encoder", 1.0, records.encoder_body(value, 5, mcu_seq=value if value >= 0 else 0), 0.5)
        log.write("encoder", 2.0, {"right_ticks": 1, "left_ticks": 2}, 2.0)   # other key order
        log.write("encoder", 3, records.encoder_body(1, 2), None)             # int time, no sensor time
    data = path.read_bytes()
    variants = [data[:cut] for cut in range(len(data) + 1)]
    for offset in range(len(MAGIC) + 40, len(data), 37):
        flipped = bytearray(data)
        flipped[offset] ^= 0x5A
        variants.append(bytes(flipped))
    checked = [tmp_path / "odd.log"]
    for i, variant in enumerate(variants):
        checked.append(tmp_path / f"v{i}.log")
        checked[-1].write_bytes(variant)
    for file in checked:
        if file.stat().st_size < len(MAGIC):
            continue
        with LogReader(file) as log:
            general = [tuple(r) for r in log.records()]
            general_damage = log.damage
        with LogReader(file) as log:
            assert repr(streamed(log)) == repr(general), file.name
            assert log.damage == general_damage, file.name
    from robotd.logfile import EncoderBlock

    with LogReader(path) as log:
        assert len(streamed(log)) == len(written)
        assert sum(len(item.seq) for item in log.stream() if isinstance(item, EncoderBlock)) == 20


def test_buffered_writer_writes_only_on_flush_and_the_bytes_do_not_depend_on_when(tmp_path):
    """LogWriter frames records into a buffer: nothing reaches the file between flushes, and the
    file is the same whether it was flushed after every record, never, or from another thread."""
    import threading

    def write_all(log, flush_every=None):
        for i in range(300):
            log.write("encoder", 0.001 * i, records.encoder_body(i, 2 * i), t_sensor_s=0.001 * i - 0.0005)
            if flush_every and i % flush_every == 0:
                flusher = threading.Thread(target=log.flush)
                flusher.start()
                flusher.join()

    each = tmp_path / "each.log"
    with LogWriter(each, CONFIG) as log:
        write_all(log)
    buffered = tmp_path / "buffered.log"
    log = LogWriter(buffered, CONFIG, flush_each_record=False, buffer_bytes=1 << 30)
    header_only = buffered.stat().st_size
    write_all(log)
    assert buffered.stat().st_size == header_only          # all 300 records still in the buffer
    log.flush()
    assert buffered.stat().st_size == each.stat().st_size  # one flush wrote them
    log.close()
    threaded = tmp_path / "threaded.log"
    with LogWriter(threaded, CONFIG, flush_each_record=False, buffer_bytes=1 << 30) as log:
        write_all(log, flush_every=7)
    assert buffered.read_bytes() == each.read_bytes() == threaded.read_bytes()


def test_writer_refuses_times_a_reader_would_not_accept(tmp_path):
    with LogWriter(tmp_path / "t.log", CONFIG) as log:
        for t_host, t_sensor in ((math.nan, 0.0), (0.0, math.inf), (1e308, None), (-2.0**34, 0.0)):
            with pytest.raises(ValueError, match="not finite or beyond"):
                log.write("encoder", t_host, records.encoder_body(0, 0), t_sensor_s=t_sensor)
        log.write("encoder", 2.0**34 - 1, records.encoder_body(0, 0), t_sensor_s=-(2.0**34 - 1))
    with LogReader(tmp_path / "t.log") as log:
        assert [(r.seq, r.t_host_s) for r in log] == [(0, 2.0**34 - 1)] and log.damage == []


def test_reader_refuses_what_is_not_a_log_without_blocking(tmp_path):
    fifo = tmp_path / "fifo.log"
    os.mkfifo(fifo)
    with pytest.raises(LogFormatError, match="not a regular file"):
        LogReader(fifo)         # a blocking open would wait for a writer forever
    with pytest.raises(LogFormatError, match="directory"):
        LogReader(tmp_path)
    with pytest.raises(LogFormatError, match="not a regular file"):
        LogReader(os.devnull)
    import msgpack

    path = tmp_path / "config5.log"
    header = {"format": "robotd-log", "schema_version": 1, "software_version": "0", "config": 5}
    path.write_bytes(MAGIC + encode_frame(msgpack.packb(header)))
    with pytest.raises(LogFormatError, match="header key 'config' must be a map, got 5"):
        LogReader(path)


def test_copy_log_keeps_header_and_chosen_topics(tmp_path):
    path = tmp_path / "run.log"
    written = write_short_log(path)
    copy_log(path, tmp_path / "copy.log", {"encoder"})
    with LogReader(path) as source, LogReader(tmp_path / "copy.log") as copy:
        assert copy.header == source.header
        assert [(r.topic, r.t_host_s, r.body) for r in copy] == [
            (w[0], w[1], w[3]) for w in written if w[0] == "encoder"]
