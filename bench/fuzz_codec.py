"""A long fuzzing run of the codec properties of ``tests/test_codec_properties.py`` (issue #8).

Every property of that file, with its own strategies and oracles, runs for an equal
share of ``--seconds`` (or until ``--examples`` per property), in batches of seeded,
database-free Hypothesis runs that never stop at a failure: each input is counted, and
so is each crash.  A last property, ``havoc``, is a plain seeded mutation loop, about
ten times faster per input: frames of generated messages get bit flips, byte
overwrites, insertions, deletions, truncations and splices, and half of them are then
re-sealed (CRC and tags recomputed with this flight's keys) so the parser sees the
mutated payload through every codec.

A crash is a decoder raising anything but a ``DecodeError`` with a counted reason, or a
mutated signed packet that verified, or a broken round trip.  A frame altered only in a
hop tag that its receiver holds no key to check (the operator, a relay notice or reply)
is counted apart as a known gap, a crash only with ``--strict``.  Exit status 1 if any
crash.
Run: ``python -m bench.fuzz_codec [--examples N] [--seconds S] [--seed K] [--strict]``.
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from hypothesis import HealthCheck, Phase, given, seed, settings
from hypothesis import strategies as st

from tests import test_codec_properties as props

BATCH = 200             # Hypothesis examples per seeded batch; the clock is read between
INTERESTING = (0, 1, 2, 3, 0x7F, 0x80, 0xC1, 0xFF)   # 0xc1: never valid msgpack


@dataclass
class Tally:
    examples: int = 0
    inputs: int = 0
    crashes: int = 0
    gaps: int = 0
    seconds: float = 0.0
    samples: list[str] = field(default_factory=list)        # the first 3 crashes
    gap_samples: list[str] = field(default_factory=list)    # the first 2 gaps

    def add(self, r: props.Report) -> None:
        self.examples += 1
        self.inputs += r.inputs
        self.crashes += len(r.problems)
        self.gaps += len(r.gaps)
        self.samples += r.problems[:max(0, 3 - len(self.samples))]
        self.gap_samples += r.gaps[:max(0, 2 - len(self.gap_samples))]


def _guarded(check: Callable[[Any], props.Report]) -> Callable[[Any], props.Report]:
    def run(x: Any) -> props.Report:
        try:
            return check(x)
        except Exception as exc:  # an oracle's own call (an encode) crashed: count it
            return props.Report(1, [f"{type(exc).__name__}: {exc} on {x!r}"])
    return run


PROPERTIES: dict[str, tuple[st.SearchStrategy, Callable[[Any], props.Report]]] = {
    "random bytes": (props.raw_bytes, props.check_decoders),
    "mutated frames": (props.mutated_frames(), lambda c: props.check_decoders(*c)),
    "valid CRC and tags": (props.reframed(), props.check_decoders),
    "round trip": (props.messages(), props.check_round_trip),
    "every bit flipped": (props.small_messages, props.check_all_bit_flips),
    "foreign keys, flight": (st.tuples(props.small_messages, props.foreign_keys,
                                       props.flight_ids), lambda a: props.check_foreign(*a)),
}


def run_property(strategy: st.SearchStrategy, check: Callable[[Any], props.Report],
                 examples: int, seconds: float, base_seed: int) -> Tally:
    tally, t0, k = Tally(), time.perf_counter(), 0
    check = _guarded(check)
    while tally.examples < examples and time.perf_counter() - t0 < seconds:
        n = min(BATCH, examples - tally.examples)

        @seed(base_seed * 1_000_003 + k)
        @settings(max_examples=n, database=None, deadline=None, phases=[Phase.generate],
                  suppress_health_check=list(HealthCheck))
        @given(strategy)
        def batch(x: Any) -> None:
            tally.add(check(x))

        batch()
        k += 1
    tally.seconds = time.perf_counter() - t0
    return tally


@dataclass(frozen=True)
class Seed:
    frame: bytes               # as the sender's codec (or the insecure one) made it
    payload: bytes             # its msgpack part
    role: str | None           # who signed it (None: unsigned)


def corpus(n: int, base_seed: int) -> list[Seed]:
    """Frames, signed and insecure, of ``n`` generated messages."""
    out: list[Seed] = []

    @seed(base_seed)
    @settings(max_examples=n, database=None, deadline=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(props.small_messages)
    def collect(msg: Any) -> None:
        insecure = props.INSECURE.encode(msg)
        out.append(Seed(insecure, insecure[2:-4], None))
        out.append(Seed(props.sender(msg).encode(msg), insecure[2:-4], props.SENDER[msg.KIND]))

    collect()
    return out


def mutate(rng: random.Random, data: bytes, pool: list[Seed]) -> bytes:
    """1-6 havoc edits of ``data``."""
    b = bytearray(data)
    for _ in range(rng.randint(1, 6)):
        op, i = rng.randrange(9), rng.randint(0, len(b))
        j = min(i, len(b) - 1)
        if op == 0 and b:
            b[j] ^= 1 << rng.randrange(8)
        elif op == 1 and b:
            b[j] = rng.randrange(256)
        elif op == 2 and b:
            b[j] = rng.choice(INTERESTING)
        elif op == 3:
            b[i:i] = rng.randbytes(rng.randint(1, 8))
        elif op == 4:
            del b[i:i + rng.randint(1, 8)]
        elif op == 5:
            del b[i:]
        elif op == 6:
            b += rng.randbytes(rng.randint(1, 32))
        elif op == 7:
            other = rng.choice(pool).frame
            b = b[:i] + other[rng.randint(0, len(other)):]
        elif b:
            k = rng.randint(i, len(b))
            b[k:k] = b[i:k]
    return bytes(b)


def havoc_one(rng: random.Random, pool: list[Seed]) -> tuple[bytes, bytes | None]:
    """(input, the genuine frame it mutates, or None when re-sealed by a key holder)."""
    s = rng.choice(pool)
    if rng.random() < 0.5:
        return mutate(rng, s.frame, pool), s.frame
    payload = mutate(rng, s.payload, pool)
    role = rng.choice([None, s.role, *props.ROLE_IDS])
    hop = rng.choice([None, props.HOP]) if role != "operator" else None
    if role is None:
        return props.frame(payload, rng.choice((0, 0, 1, 2, 3)), hop=hop), None
    return props.frame(payload, key=props.KEY_OF[role], link=props.ROLE_IDS[role], hop=hop), None


def run_havoc(examples: int, seconds: float, base_seed: int) -> Tally:
    rng, pool = random.Random(base_seed), corpus(300, base_seed)
    # a splice can rebuild another seed's frame, or all of it but its hop tag: compare
    # with that seed, not the one mutated
    genuine = {s.frame[:-props.TAG_BYTES]: s.frame for s in pool}
    tally, t0 = Tally(), time.perf_counter()
    check = _guarded(lambda case: props.check_decoders(*case))
    while tally.examples < examples and time.perf_counter() - t0 < seconds:
        for _ in range(min(1000, examples - tally.examples)):
            raw, of = havoc_one(rng, pool)
            tally.add(check((raw, genuine.get(raw[:-props.TAG_BYTES], of))))
    tally.seconds = time.perf_counter() - t0
    return tally


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--examples", type=int, default=10**9,
                    help="at most this many examples per property")
    ap.add_argument("--seconds", type=float, default=240.0,
                    help="total time, shared equally by the properties")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", choices=[*PROPERTIES, "havoc"], action="append",
                    help="run only this property (repeatable)")
    ap.add_argument("--strict", action="store_true",
                    help="count the known hop-tag gap as crashes")
    a = ap.parse_args(argv)
    chosen = a.only or [*PROPERTIES, "havoc"]
    share = a.seconds / len(chosen)
    print(f"{'property':<22} {'examples':>9} {'inputs':>10} {'crashes':>8} "
          f"{'hop gaps':>9} {'seconds':>8}", flush=True)
    tallies: dict[str, Tally] = {}
    for name in chosen:
        if name == "havoc":
            tallies[name] = run_havoc(a.examples, share, a.seed)
        else:
            tallies[name] = run_property(*PROPERTIES[name], a.examples, share, a.seed)
        _row(name, tallies[name])
    crashes = sum(t.crashes + (t.gaps if a.strict else 0) for t in tallies.values())
    print(f"{'total':<22} {sum(t.examples for t in tallies.values()):>9} "
          f"{sum(t.inputs for t in tallies.values()):>10} "
          f"{sum(t.crashes for t in tallies.values()):>8} "
          f"{sum(t.gaps for t in tallies.values()):>9} "
          f"{sum(t.seconds for t in tallies.values()):>8.1f}")
    for name, t in tallies.items():
        for kind, samples in (("crash", t.samples), ("hop gap", t.gap_samples)):
            for s in samples:
                print(f"  {name}, {kind}: {s[:400]}")
    return 1 if crashes else 0


def _row(name: str, t: Tally) -> None:
    print(f"{name:<22} {t.examples:>9} {t.inputs:>10} {t.crashes:>8} {t.gaps:>9} "
          f"{t.seconds:>8.1f}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
