"""Benchmark: MCU codec throughput, and a fuzz run of the decoder over hostile streams.

Throughput: encoder frames decoded (and encoded) per second on one core. The stream is fed in
chunks the size a serial read returns, so buffering and resynchronisation are part of the
measurement. Target (issue 4): >= 100k encoder frames/s decoded. Rates are given per second of wall
time and per second of this process's CPU time: on a shared, loaded machine the CPU-time rate is
what one core of its own would do.

Fuzz (``--fuzz N``): N seeded random inputs (:func:`fuzz_pieces`: intact frames of every message
type, line noise with zeros, frames with flipped bytes, torn frames, oversize runs, zero runs,
frames of unknown types), concatenated and fed in random read sizes. It checks that the decoder
never raises, that its buffered partial frame never exceeds the frame limit, and that every intact
frame comes out, in order (noise may by chance hold a valid frame too: those are counted, not
failed). The test suite runs a few thousand inputs of the same generator.

    .venv/bin/python -m robotd.tools.bench.codec [--frames 200000] [--chunk-bytes 256] [--repeats 3]
    .venv/bin/python -m robotd.tools.bench.codec --fuzz 1000000 [--seed 0]
"""

from __future__ import annotations

import argparse
import random
import resource
import struct
import time
from collections.abc import Iterator

from robotd.drivers.mcu import protocol
from robotd.drivers.mcu.protocol import (
    MAX_ENCODED_BYTES,
    Decoder,
    EmergencyStop,
    EncoderReport,
    Heartbeat,
    HostHello,
    McuHello,
    Message,
    Status,
    VelocityCommand,
    encode,
)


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


def _f32(rng: random.Random) -> float:
    """A random finite float32 (any bit pattern but NaN and infinities; NaN != NaN breaks comparing)."""
    while True:
        value = struct.unpack("<f", rng.getrandbits(32).to_bytes(4, "little"))[0]
        if value == value and abs(value) != float("inf"):
            return value


def random_message(rng: random.Random) -> Message:
    """A message of any type with random field values in their wire ranges."""
    u8, u16, u32 = (lambda: rng.getrandbits(8)), (lambda: rng.getrandbits(16)), (lambda: rng.getrandbits(32))
    kind = rng.randrange(9)
    if kind < 3:                                           # the common case on a real line
        return EncoderReport(u16(), u32(), u32(), u32())
    others: list[Message] = [HostHello(u8(), u8(), u16()),
            McuHello(u8(), u8(), u8(), u8(), u8(), u16(), u32()),
            McuHello(u8(), u8(), u8(), u8(), u8(), u16(), u32(), u32(), u16()),
            VelocityCommand(u16(), _f32(rng), _f32(rng)), Heartbeat(u16()), EmergencyStop(u8()),
            Status(u32(), u16(), u16(), u16())]
    return others[kind - 3]


def fuzz_pieces(rng: random.Random, n_inputs: int) -> Iterator[tuple[bytes, Message | None]]:
    """``n_inputs`` pieces of a hostile stream: (bytes, the message if they are one intact frame).

    Intact frames carry their own leading delimiter, so whatever garbage precedes one is ended
    before it: each of them must decode.
    """
    for _ in range(n_inputs):
        kind = rng.randrange(10)
        if kind < 4:
            message = random_message(rng)
            yield encode(message), message
        elif kind == 4:                                     # line noise, zeros included
            yield rng.randbytes(rng.randrange(1, 80)), None
        elif kind == 5:                                     # a frame with one to three bytes changed
            damaged = bytearray(encode(random_message(rng)))
            for _ in range(rng.randrange(1, 4)):
                damaged[rng.randrange(len(damaged))] = rng.getrandbits(8)
            yield bytes(damaged), None
        elif kind == 6:                                     # a torn frame: no trailing delimiter
            frame = encode(random_message(rng))
            yield frame[:rng.randrange(1, len(frame) - 1)], None
        elif kind == 7:                                     # an oversize run without delimiters
            yield bytes(rng.randrange(1, 256) for _ in range(rng.randrange(MAX_ENCODED_BYTES + 1, 700))), None
        elif kind == 8:
            yield b"\x00" * rng.randrange(1, 5), None
        else:                                               # well-formed frame of an undefined type
            type_id = rng.choice([t for t in range(256) if t not in protocol.TYPE_IDS.values()])
            yield protocol.encode_payload(type_id, rng.randbytes(rng.randrange(0, 40))), None


def fuzz_decoder(n_inputs: int, seed: int, batch: int = 20_000) -> dict[str, int]:
    """Feed ``n_inputs`` fuzz pieces through one Decoder in random read sizes; counts of what happened.

    Raises
    ------
    AssertionError
        When an intact frame does not come out (in order), or the buffer passes the frame limit.
    """
    rng = random.Random(seed)
    decoder = Decoder()
    result = {"inputs": 0, "bytes": 0, "intact_frames": 0, "decoded": 0, "max_pending_bytes": 0}
    while result["inputs"] < n_inputs:
        pieces = list(fuzz_pieces(rng, min(batch, n_inputs - result["inputs"])))
        stream = b"".join(data for data, _ in pieces)
        expected = [message for _, message in pieces if message is not None]
        decoded: list[Message] = []
        position = 0
        while position < len(stream):
            size = rng.choice((1, 2, 7, 20, 64, 256, 4096))
            decoded += decoder.feed(stream[position:position + size])
            position += size
            result["max_pending_bytes"] = max(result["max_pending_bytes"], len(decoder._pending))
            assert len(decoder._pending) <= MAX_ENCODED_BYTES, "the decoder's buffer passed the frame limit"
        remaining = iter(decoded)
        missing = [m for m in expected if not any(got == m for got in remaining)]
        assert not missing, f"intact frames not decoded (seed {seed}): {missing[:3]}"
        result["inputs"] += len(pieces)
        result["bytes"] += len(stream)
        result["intact_frames"] += len(expected)
        result["decoded"] += len(decoded)
    return result | {f"error_{kind}": count for kind, count in decoder.errors.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200_000)
    parser.add_argument("--chunk-bytes", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--fuzz", type=int, default=0, metavar="N", help="run N fuzz inputs instead")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.fuzz:
        start_s = time.perf_counter()
        result = fuzz_decoder(args.fuzz, args.seed)
        print(f"fuzz: {result['inputs']} inputs ({result['bytes'] / 1e6:.1f} MB, seed {args.seed}) in "
              f"{time.perf_counter() - start_s:.0f} s: no exception; all {result['intact_frames']} intact frames "
              f"decoded in order ({result['decoded'] - result['intact_frames']} more found in the noise); "
              f"largest buffered partial frame {result['max_pending_bytes']} bytes (limit {MAX_ENCODED_BYTES}); "
              f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB; errors "
              + ", ".join(f"{k.removeprefix('error_')} {v}" for k, v in result.items() if k.startswith("error_")))
        return 0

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
