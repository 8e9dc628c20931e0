"""What signing costs per packet (issue #8): encode and decode, signed against insecure, and
the HMAC-SHA256 part alone, for a sensor packet and a 10-row control packet; and the
relay's check (``Codec.decode_hop``: the hop tag, then the header only).

Each figure is the median, over ``--repeats`` runs, of the mean time per call of a loop
of ``--number`` calls, in microseconds.  "sign" is the frame's tags (the sender's tag,
and the hop tag where the kind carries one) computed with ``hmac``; "verify" is the same
tags recomputed and compared with ``hmac.compare_digest``, as ``Codec.decode`` does.
Run: ``python -m bench.bench_auth [--number 2000] [--repeats 25]``.
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import statistics
import time
from collections.abc import Callable

import numpy as np

from cloudwing.common.auth import generate
from cloudwing.common.measurement import N_MEASUREMENTS
from cloudwing.common.packets import F_HOP, TAG_BYTES, Codec, ControlPacket, SensorPacket


def per_call_us(fn: Callable[[], object], number: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for _ in range(number):
            fn()
        times.append((time.perf_counter_ns() - t0) / number / 1e3)
    return statistics.median(times)


def tag_spans(raw: bytes) -> list[int]:
    """The lengths of the prefixes the frame's tags cover, sender's tag first."""
    n = len(raw)
    hop = bool(raw[1] & F_HOP)
    sender_end = n - TAG_BYTES * (2 if hop else 1)
    return [sender_end, n - TAG_BYTES] if hop else [sender_end]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--number", type=int, default=2000, help="calls per timed loop")
    ap.add_argument("--repeats", type=int, default=25, help="timed loops per figure")
    a = ap.parse_args(argv)
    keys = generate("uav1")
    uav, cloud, relay = keys.codec("uav"), keys.codec("cloud"), keys.codec("relay")
    insecure = Codec(keys.flight_id, None)
    key, hop = keys.keys["link"], keys.keys["hop"]
    cases = {
        "sensor": (SensorPacket("uav1", 1234, 24_680_000_000,
                                tuple(np.linspace(-1, 1, N_MEASUREMENTS).tolist()),
                                1233, 1, False), uav, cloud),
        "control 10 rows": (ControlPacket.from_array("uav1", 1234, 24_680_000_000, 20_000_000,
                                                     np.linspace(-0.3, 0.6, 40).reshape(10, 4)),
                            cloud, uav),
    }
    rows: dict[str, list[str]] = {}
    for name, (msg, tx, rx) in cases.items():
        raw_s, raw_i = tx.encode(msg), insecure.encode(msg)
        if rx.decode(raw_s) != msg or insecure.decode(raw_i) != msg:
            raise RuntimeError(f"{name}: the round trip failed")
        spans = tag_spans(raw_s)
        tag_keys = [key, hop][:len(spans)]

        def sign(raw: bytes = raw_s, spans: list[int] = spans, ks: list[bytes] = tag_keys
                 ) -> list[bytes]:
            return [hmac.new(k, raw[:e], hashlib.sha256).digest()[:TAG_BYTES]
                    for k, e in zip(ks, spans, strict=True)]

        def verify(raw: bytes = raw_s, spans: list[int] = spans, ks: list[bytes] = tag_keys
                   ) -> bool:
            return all(hmac.compare_digest(raw[e:e + TAG_BYTES],
                                           hmac.new(k, raw[:e], hashlib.sha256).digest()
                                           [:TAG_BYTES]) for k, e in zip(ks, spans, strict=True))

        if not verify():
            raise RuntimeError(f"{name}: the tags were not where this benchmark looks")
        t = {label: per_call_us(fn, a.number, a.repeats) for label, fn in (
            ("enc_i", lambda m=msg: insecure.encode(m)),
            ("enc_s", lambda m=msg, c=tx: c.encode(m)),
            ("dec_i", lambda r=raw_i: insecure.decode(r)),
            ("dec_s", lambda r=raw_s, c=rx: c.decode(r)),
            ("sign", sign), ("verify", verify),
            ("hop", lambda r=raw_s: relay.decode_hop(r)))}
        rows[name] = [
            f"{len(raw_i)} / {len(raw_s)}",
            f"{t['enc_i']:.2f}", f"{t['enc_s']:.2f}", f"{t['enc_s'] / t['enc_i']:.2f}x",
            f"{t['dec_i']:.2f}", f"{t['dec_s']:.2f}", f"{t['dec_s'] / t['dec_i']:.2f}x",
            f"{t['sign']:.2f} ({len(spans)} tag{'s' * (len(spans) > 1)})", f"{t['verify']:.2f}",
            f"{100 * t['sign'] / t['enc_s']:.0f} %", f"{100 * t['verify'] / t['dec_s']:.0f} %",
            f"{t['enc_s'] - t['enc_i']:+.2f}", f"{t['dec_s'] - t['dec_i']:+.2f}",
            f"{t['hop']:.2f}",
        ]
    labels = ["bytes insecure / signed", "encode insecure [us]", "encode signed [us]",
              "  ratio signed/insecure", "decode insecure [us]", "decode signed [us]",
              "  ratio signed/insecure", "HMAC sign only [us]", "HMAC verify only [us]",
              "  HMAC share of encode", "  HMAC share of decode",
              "signing overhead, encode [us]", "signing overhead, decode [us]",
              "relay's hop check (header) [us]"]
    names = list(rows)
    print(f"medians of {a.repeats} loops of {a.number} calls")
    print(f"{'':<32}" + "".join(f"{n:>22}" for n in names))
    for i, label in enumerate(labels):
        print(f"{label:<32}" + "".join(f"{rows[n][i]:>22}" for n in names))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
