"""Benchmark: MCU codec throughput, encoder frames decoded (and encoded) per second on one core.

The stream is fed in chunks the size a serial read returns, so buffering and resynchronisation
are part of the measurement. Target (issue 4): >= 100k encoder frames/s decoded. Rates are given
per second of wall time and per second of this process's CPU time: on a shared, loaded machine the
CPU-time rate is what one core of its own would do.

    .venv/bin/python -m robotd.tools.bench.codec [--frames 200000] [--chunk-bytes 256] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

from robotd.drivers.mcu.protocol import Decoder, EncoderReport, encode


def encoder_stream(n_frames: int) -> bytes:
    """``n_frames`` encoder frames with realistic counters (zero bytes included, wraps crossed)."""
    return b"".join(encode(EncoderReport(i & 0xFFFF, (i * 5000) & 0xFFFFFFFF, (i * 7) & 0xFFFFFFFF,
                                         (0xFFFFFF00 + i * 3) & 0xFFFFFFFF)) for i in range(n_frames))


def decode_rates(stream: bytes, n_frames: int, chunk_bytes: int) -> tuple[float, float]:
    """(wall, CPU) frames per second decoding ``stream`` fed in ``chunk_bytes`` pieces; checks the count."""
    decoder = Decoder()
    decoded = 0
    start_wall_s, start_cpu_s = time.perf_counter(), time.process_time()
    for offset in range(0, len(stream), chunk_bytes):
        decoded += len(decoder.feed(stream[offset:offset + chunk_bytes]))
    wall_s, cpu_s = time.perf_counter() - start_wall_s, time.process_time() - start_cpu_s
    if decoded != n_frames or any(decoder.errors.values()):
        raise SystemExit(f"decoded {decoded} of {n_frames} frames, errors {decoder.errors}")
    return n_frames / wall_s, n_frames / cpu_s


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200_000)
    parser.add_argument("--chunk-bytes", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    start_cpu_s = time.process_time()
    stream = encoder_stream(args.frames)
    encode_rate = args.frames / (time.process_time() - start_cpu_s)
    wall, cpu = zip(*(decode_rates(stream, args.frames, args.chunk_bytes) for _ in range(args.repeats)))
    print(f"encode: {encode_rate / 1e3:.0f}k encoder frames per CPU second")
    print(f"decode: {max(cpu) / 1e3:.0f}k encoder frames per CPU second (best of {args.repeats}), "
          f"{max(wall) / 1e3:.0f}k per wall second; {args.frames} frames of {len(stream) // args.frames} bytes "
          f"in {args.chunk_bytes}-byte reads; target >= 100k")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
