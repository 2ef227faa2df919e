"""robotd-dump on a real small log: a simulated run replayed through vision and the estimator."""

import csv
import io
import json
import sys

import cv2
import numpy as np
import pytest

from robotd import records
from robotd.logfile import LogReader
from robotd.simchild import default_config
from robotd.simlog import SimSettings, write_run
from robotd.tools import dump_cli, replay_cli
from robotd.tools.cli import Progress


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    """A 3 s simulated run at 160x120, replayed: encoder, frame, truth, command, vision, pose, odom."""
    work = tmp_path_factory.mktemp("dump")
    sim = work / "sim.log"
    write_run(sim, SimSettings(duration_s=3, encoder_hz=50, fps=2, width_px=160, height_px=120, frame_encoding="png"),
              default_config(160, 120))
    out = work / "run.log"
    assert replay_cli.main([str(sim), "-o", str(out)]) == 0
    return out


def topic_counts(path):
    with LogReader(path) as log:
        counts = {}
        for record in log:
            counts[record.topic] = counts.get(record.topic, 0) + 1
    return counts


def test_info_lists_topics_counts_and_no_damage(run_log, capsys):
    assert dump_cli.main([str(run_log), "info"]) == 0
    out = capsys.readouterr().out
    counts = topic_counts(run_log)
    assert set(counts) == {"encoder", "frame", "truth", "command", "vision", "pose", "odom"}
    for topic, count in counts.items():
        line = next(row for row in out.splitlines() if row.startswith(topic + " "))
        assert int(line.split()[1]) == count
    encoder_line = next(row for row in out.splitlines() if row.startswith("encoder "))
    assert float(encoder_line.split()[2]) == pytest.approx(50.0, rel=1e-6)
    assert "damaged ranges: none" in out and "robotd-log schema 1" in out


def test_info_reports_damage_and_lost_records(run_log, tmp_path, capsys):
    data = bytearray(run_log.read_bytes())
    with LogReader(run_log) as log:
        victims = [r for r in log][40:42]
    for record in victims:
        data[record.offset + 14] ^= 0xFF
    damaged = tmp_path / "damaged.log"
    damaged.write_bytes(bytes(data))
    assert dump_cli.main([str(damaged), "info"]) == 0
    out = capsys.readouterr().out
    assert f"missing sequence numbers: 2 records lost ({victims[0].seq}-{victims[1].seq})" in out
    assert f"offset {victims[0].offset} length" in out and "CRC mismatch" in out


def test_export_csv_of_one_topic_in_a_time_window(run_log, tmp_path, capsys):
    out = tmp_path / "pose.csv"
    assert dump_cli.main([str(run_log), "export", "--topics", "pose", "--format", "csv",
                          "--start-s", "1.0", "--end-s", "2.0", "-o", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    with LogReader(run_log) as log:
        expected = [r for r in log.records({"pose"}) if 1.0 <= r.t_host_s <= 2.0]
    assert len(rows) == len(expected) > 10
    assert [float(row["x_m"]) for row in rows] == [r.body["x_m"] for r in expected]
    assert float(rows[0]["cov_5_5"]) == expected[0].body["cov"][5][5]
    assert "exported" in capsys.readouterr().err


def test_export_jsonl_with_frames_as_png(run_log, tmp_path):
    out = tmp_path / "export.jsonl"
    assert dump_cli.main([str(run_log), "export", "--topics", "frame,vision", "--format", "jsonl",
                          "--frames-dir", str(tmp_path / "frames"), "-o", str(out)]) == 0
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    with LogReader(run_log) as log:
        frames = [r for r in log.records({"frame"})]
    exported = [line for line in lines if line["topic"] == "frame"]
    assert len(exported) == len(frames) and any(line["topic"] == "vision" for line in lines)
    for line, record in zip(exported, frames):
        assert line["seq"] == record.seq and line["t_sensor_s"] == record.t_sensor_s
        image = cv2.imread(str(tmp_path / line["body"]["path"]), cv2.IMREAD_GRAYSCALE)
        assert np.array_equal(image, records.decode_frame(record.body))


def test_export_csv_refuses_several_topics(run_log, capsys):
    assert dump_cli.main([str(run_log), "export", "--topics", "pose,odom", "--format", "csv"]) == 2
    assert "CSV export takes exactly one topic" in capsys.readouterr().err


def test_plot_writes_a_png(run_log, tmp_path):
    out = tmp_path / "run.png"
    assert dump_cli.main([str(run_log), "plot", "-o", str(out)]) == 0
    image = cv2.imread(str(out))
    assert image is not None and image.shape[0] > 500 and image.shape[1] > 800


def test_mcap_reads_back_with_the_mcap_reader(run_log, tmp_path):
    from mcap.reader import make_reader

    out = tmp_path / "run.mcap"
    assert dump_cli.main([str(run_log), "mcap", "-o", str(out)]) == 0
    counts = topic_counts(run_log)
    with open(out, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        schemas = {channel.topic: summary.schemas[channel.schema_id].name
                   for channel in summary.channels.values()}
        messages = {}
        first_image = None
        for _schema, channel, message in reader.iter_messages():
            messages[channel.topic] = messages.get(channel.topic, 0) + 1
            if channel.topic == "/camera/image/png" and first_image is None:
                first_image = json.loads(message.data)
    assert schemas["/camera/image/png"] == "foxglove.CompressedImage"
    assert schemas["/pose"] == "robotd.pose" and schemas["/truth/frame"] == "foxglove.PoseInFrame"
    assert messages["/camera/image/png"] == counts["frame"] and messages["/encoder"] == counts["encoder"]
    assert messages["/pose/frame"] == counts["pose"]
    with LogReader(run_log) as log:
        frame = next(iter(log.records({"frame"})))
    assert first_image["format"] == "png"
    import base64
    assert base64.b64decode(first_image["data"]) == frame.body["data"]


def test_missing_log_is_a_clear_error(tmp_path, capsys):
    assert dump_cli.main([str(tmp_path / "nope.log"), "info"]) == 2
    assert "nope.log: cannot open log" in capsys.readouterr().err


def test_progress_bar_only_on_a_terminal():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    shown, hidden = Terminal(), io.StringIO()
    for stream in (shown, hidden):
        bar = Progress(200, "reading", stream)
        for done in range(0, 201, 50):
            bar.update(done)
        bar.close()
    assert "100%" in shown.getvalue() and "\r" in shown.getvalue()
    assert hidden.getvalue() == ""


@pytest.mark.parametrize("command,module,hint", [("plot", "matplotlib", "robotd[plot]"),
                                                 ("mcap", "mcap.writer", "robotd[mcap]")])
def test_missing_optional_extra_is_a_clear_message(run_log, tmp_path, monkeypatch, capsys, command, module, hint):
    monkeypatch.setitem(sys.modules, module, None)   # makes `import module` raise ImportError
    assert dump_cli.main([str(run_log), command, "-o", str(tmp_path / "out")]) == 3
    err = capsys.readouterr().err
    assert hint in err and "Traceback" not in err
