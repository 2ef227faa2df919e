"""Benchmark: MCU codec throughput, encoder frames decoded (and encoded) per second on one core.

The stream is fed in chunks the size a serial read returns, so buffering and resynchronisation
are part of the measurement. Target (issue 4): >= 100k encoder frames/s decoded.

    .venv/bin/python -m tools.bench_codec [--frames 200000] [--chunk-bytes 256] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

from drivers.mcu.protocol import Decoder, EncoderReport, encode


def encoder_stream(n_frames: int) -> bytes:
    """``n_frames`` encoder frames with realistic counters (zero bytes included, wraps crossed)."""
    return b"".join(encode(EncoderReport(i & 0xFFFF, (i * 5000) & 0xFFFFFFFF, (i * 7) & 0xFFFFFFFF,
                                         (0xFFFFFF00 + i * 3) & 0xFFFFFFFF)) for i in range(n_frames))


def decode_rate(stream: bytes, n_frames: int, chunk_bytes: int) -> float:
    """Frames per second decoding ``stream`` fed in ``chunk_bytes`` pieces; checks the count."""
    decoder = Decoder()
    decoded = 0
    start = time.perf_counter()
    for offset in range(0, len(stream), chunk_bytes):
        decoded += len(decoder.feed(stream[offset:offset + chunk_bytes]))
    elapsed = time.perf_counter() - start
    if decoded != n_frames or any(decoder.errors.values()):
        raise SystemExit(f"decoded {decoded} of {n_frames} frames, errors {decoder.errors}")
    return n_frames / elapsed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200_000)
    parser.add_argument("--chunk-bytes", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    start = time.perf_counter()
    stream = encoder_stream(args.frames)
    encode_rate = args.frames / (time.perf_counter() - start)
    rates = [decode_rate(stream, args.frames, args.chunk_bytes) for _ in range(args.repeats)]
    print(f"encode: {encode_rate / 1e3:.0f}k encoder frames/s")
    print(f"decode: best {max(rates) / 1e3:.0f}k, median {sorted(rates)[len(rates) // 2] / 1e3:.0f}k encoder "
          f"frames/s ({args.frames} frames of {len(stream) // args.frames} bytes, {args.chunk_bytes}-byte reads, "
          f"{args.repeats} repeats; target >= 100k)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
