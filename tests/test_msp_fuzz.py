"""Seeded, bounded fuzzing of the MSP stream parser.

Properties checked on every case:

- the parser never raises on input bytes;
- every frame it returns is genuinely on the wire (its encoding occurs in the stream);
- every intact frame is recovered, unless a frame that is genuinely on the wire
  (a "phantom": garbage that happens to form a valid frame) overlaps it;
- a truncated or single-byte-corrupted frame is never returned as itself, and
  its bytes are counted as dropped.
"""

from __future__ import annotations

import random

from swooper_rt.betaflight.msp import MspFrame, MspParser, encode

SEED = 20240601


def _wire(f: MspFrame) -> bytes:
    return encode(f.cmd, f.payload, f.version, f.direction, f.flags)


def _random_frame(rng: random.Random) -> MspFrame:
    version = rng.choice([1, 1, 1, 2, 3])
    size = (
        rng.choice([0, 1, 2, 6, 18, 40, 254, 255, 300])
        if rng.random() < 0.3
        else rng.randint(0, 30)
    )
    cmd = rng.randint(0, 254) if version == 1 else rng.randint(0, 0xFFFF)
    flags = 0 if version == 1 else rng.randint(0, 255)
    return MspFrame(cmd, rng.randbytes(size), version, rng.choice("<>!"), flags)


def _garbage(rng: random.Random, with_headers: bool) -> bytes:
    parts = []
    for _ in range(rng.randint(0, 4)):
        if with_headers and rng.random() < 0.4:
            parts.append(rng.choice([b"$", b"$M", b"$M>", b"$X<", b"$M!\x05", b"$X>\x00\x01"]))
        else:
            chunk = rng.randbytes(rng.randint(0, 20))
            parts.append(chunk if with_headers else chunk.replace(b"$", b"#"))
    return b"".join(parts)


def _feed_chunked(p: MspParser, stream: bytes, rng: random.Random) -> list[MspFrame]:
    out: list[MspFrame] = []
    i = 0
    while i < len(stream):
        n = rng.choice([1, 2, 3, 7, 64, 1000])
        out += p.feed(stream[i : i + n])
        i += n
    while p.pending:
        out += p.resync()
    return out


def _spans(stream: bytes, frame: MspFrame) -> list[tuple[int, int]]:
    w = _wire(frame)
    spans, k = [], stream.find(w)
    while k >= 0:
        spans.append((k, k + len(w)))
        k = stream.find(w, k + 1)
    return spans


def _check(stream: bytes, placed: list[tuple[int, MspFrame]], out: list[MspFrame]) -> int:
    """Assert the properties; return the number of phantom frames seen."""
    intact = {f for _, f in placed}
    phantom_spans = []
    for f in out:
        spans = _spans(stream, f)
        assert spans, f"parser returned a frame that is not on the wire: {f}"
        if f not in intact:
            phantom_spans += spans
    remaining = list(out)
    for start, f in placed:
        end = start + len(_wire(f))
        overlapped = any(a < end and start < b for a, b in phantom_spans)
        if f in remaining:
            remaining.remove(f)
        else:
            assert overlapped, f"intact frame at {start} lost: {f}"
    return len(phantom_spans)


def test_random_streams_never_raise_and_return_only_wire_frames() -> None:
    rng = random.Random(SEED)
    for _ in range(400):
        stream = _garbage(rng, with_headers=True) + rng.randbytes(rng.randint(0, 300))
        p = MspParser(max_payload=rng.choice([64, 512, 4096]))
        out = _feed_chunked(p, stream, rng)
        for f in out:
            assert _spans(stream, f)
        assert p.stats["bytes"] == len(stream)


def test_frames_spliced_into_clean_garbage_are_all_recovered_exactly() -> None:
    rng = random.Random(SEED + 1)
    for _ in range(300):
        frames = [_random_frame(rng) for _ in range(rng.randint(1, 6))]
        gaps = [_garbage(rng, with_headers=False) for _ in range(len(frames) + 1)]
        stream = gaps[0] + b"".join(_wire(f) + g for f, g in zip(frames, gaps[1:], strict=True))
        p = MspParser()
        assert _feed_chunked(p, stream, rng) == frames
        assert p.stats["garbage_bytes"] == sum(map(len, gaps))


def test_frames_spliced_into_garbage_with_headers() -> None:
    rng = random.Random(SEED + 2)
    phantoms = 0
    for _ in range(300):
        stream = b""
        placed: list[tuple[int, MspFrame]] = []
        for _ in range(rng.randint(1, 6)):
            stream += _garbage(rng, with_headers=True)
            f = _random_frame(rng)
            placed.append((len(stream), f))
            stream += _wire(f)
        stream += _garbage(rng, with_headers=True)
        phantoms += _check(stream, placed, _feed_chunked(MspParser(), stream, rng))
    assert phantoms < 10


def _victims(rng: random.Random) -> list[MspFrame]:
    fixed = [
        MspFrame(102, rng.randbytes(18), 1, ">"),
        MspFrame(1, b"", 1, "<"),
        MspFrame(200, rng.randbytes(16), 1, "<"),
        MspFrame(0x1001, rng.randbytes(9), 2, ">"),
        MspFrame(105, rng.randbytes(4), 3, ">"),
        MspFrame(116, rng.randbytes(300), 1, ">"),
        MspFrame(7, b"", 1, "!"),
    ]
    return fixed


def test_every_truncation_is_rejected_and_following_frames_recovered() -> None:
    rng = random.Random(SEED + 3)
    tail = [MspFrame(108, b"\x10\x00\x20\x00\x05\x00", 1, ">"), MspFrame(101, bytes(22), 1, ">")]
    phantoms = 0
    for victim in _victims(rng):
        w = _wire(victim)
        for k in range(len(w)):
            stream = w[:k] + b"".join(_wire(f) for f in tail)
            p = MspParser()
            out = _feed_chunked(p, stream, rng)
            assert victim not in out
            if k:
                assert p.stats["garbage_bytes"] >= 1
            placed = [(k, tail[0]), (k + len(_wire(tail[0])), tail[1])]
            phantoms += _check(stream, placed, out)
    assert phantoms < 10


def test_every_single_byte_corruption_is_rejected_and_counted() -> None:
    rng = random.Random(SEED + 4)
    after = MspFrame(102, bytes(range(18)), 1, ">")
    cases = phantoms = 0
    for victim in _victims(rng):
        w = _wire(victim)
        positions = range(len(w)) if len(w) < 40 else sorted(rng.sample(range(len(w)), 40))
        for j in positions:
            values = [v for v in range(256) if v != w[j]]
            for v in values if len(w) < 40 else rng.sample(values, 16):
                bad = w[:j] + bytes((v,)) + w[j + 1 :]
                stream = bad + _wire(after)
                p = MspParser()
                out = _feed_chunked(p, stream, rng)
                assert victim not in out
                dropped = p.stats["garbage_bytes"]
                assert dropped >= 1 or any(f.direction != victim.direction for f in out)
                phantoms += _check(stream, [(len(bad), after)], out)
                cases += 1
    assert cases > 5000
    assert phantoms < cases // 50
