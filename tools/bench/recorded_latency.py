"""Where an encoder sample's time goes inside the daemon, from a log ``robotd`` recorded.

    .venv/bin/python -m robotd.tools.bench.recorded_latency LOG [LOG ...]

For every encoder sample with a pose record, from the daemon's own stamps (host monotonic s):

- **link**: the encoder record's ``t_host_s`` (when the MCU link's reader received it) minus its
  ``t_sensor_s`` (the MCU's sample time mapped to the host clock): serial transport and the reader;
- **loop**: the pose record's ``t_host_s`` (when the event loop fused the sample's batch) minus the
  receive time: the hand-over to the loop and the wait for it;
- **total**: the two together, the sample's age when its pose was published.

p50, p90, p99 and max of each, in ms. The figures depend on the machine and what else runs on it.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from robotd.logfile import LogReader


def delays_ms(path: str) -> dict[str, np.ndarray]:
    """Per-sample link, loop and total delays of one log, ms."""
    received: dict[float, float] = {}
    handled: dict[float, float] = {}
    with LogReader(path) as reader:
        for record in reader.records(["encoder", "pose"]):
            if record.t_sensor_s is not None:
                (received if record.topic == "encoder" else handled)[record.t_sensor_s] = record.t_host_s
    times = sorted(set(received) & set(handled))
    link = np.array([received[t] - t for t in times]) * 1000.0
    loop = np.array([handled[t] - received[t] for t in times]) * 1000.0
    return {"link": link, "loop": loop, "total": link + loop}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench.recorded_latency", description=__doc__.split("\n\n")[0])
    parser.add_argument("logs", nargs="+", help="logs recorded by robotd (log.directory or --log-dir)")
    args = parser.parse_args(argv)
    for path in args.logs:
        delays = delays_ms(path)
        print(f"{path}: {len(delays['total'])} samples")
        for name, values in delays.items():
            if len(values):
                p50, p90, p99, top = np.percentile(values, [50, 90, 99, 100])
                print(f"  {name:<6} p50 {p50:7.2f}  p90 {p90:7.2f}  p99 {p99:7.2f}  max {top:7.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
