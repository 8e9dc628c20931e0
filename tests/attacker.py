"""A hostile client of the flight's router, as a real process (issue #8's attacks).

It knows the wire format (it imports ``common.packets``) but holds none of the flight's
keys: it may sign with keys of its own.  It reads the flight id and the current tick off
the UAV's sensor key, as anyone on an open network can, then runs a plan of steps and
writes how many packets each step sent::

    python -m tests.attacker --connect tcp/127.0.0.1:PORT --plan plan.json --out sent.json

A step: ``{"name": ..., "what": "control" | "sensor" | "notice" | "garbage" | "alive",
"key": "uav_rx" | "cloud_rx_sensor" | "cloud_rx_ack" | "relay_control" | "relay_sensor",
"sign": "none" | "foreign", "tick": "now" | "now+N" | N, "count": N, "rate_hz": R,
"flight": "real" | "other", "size": bytes of garbage (64)}``.
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import time
import zlib
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from cloudwing.common.auth import generate
from cloudwing.common.packets import (
    K_CONTROL,
    K_SENSOR,
    MAX_TICK,
    SCHEMA_VERSION,
    Codec,
    ControlPacket,
    RelayNotice,
    SensorPacket,
    parse,
)
from cloudwing.common.transport import ZenohNode, ZenohOptions, rx_key, tx_key

KEYS = {"uav_rx": ("rx", "control"), "cloud_rx_sensor": ("rx", "sensor"),
        "cloud_rx_ack": ("rx", "ack"), "relay_control": ("tx", "control"),
        "relay_sensor": ("tx", "sensor")}


class Attacker:
    def __init__(self, connect: str, uav_id: str) -> None:
        self.uav_id = uav_id
        self.node = ZenohNode("attacker", uav_id, ZenohOptions(mode="client",
                                                               connect=(connect,))).open()
        self.node.subscribe(tx_key(uav_id, "sensor"), "spy")
        self.flight, self.tick = -1, -1
        self.pubs: dict[str, Any] = {}
        self.tokens: list[Any] = []
        self.garbage: dict[tuple[int, int], bytes] = {}

    def spy(self, timeout_s: float = 0.0) -> None:
        """Read the flight id and the newest tick off the UAV's sensor packets."""
        end = time.monotonic() + timeout_s
        while True:
            item = self.node.get(0.0)           # drain everything queued
            if item is None:
                if time.monotonic() >= end:
                    return
                time.sleep(0.005)
                continue
            try:
                msg, flight = parse(item.data)
            except Exception:                   # noqa: BLE001 - not our business
                continue
            self.flight, self.tick = flight, max(self.tick, msg.tick)

    def pub(self, key: str) -> Any:
        if key not in self.pubs:
            side, ch = KEYS[key]
            k = (rx_key if side == "rx" else tx_key)(self.uav_id, ch)
            self.pubs[key] = self.node.publisher(k, block=True)
            time.sleep(0.2)                     # let the route to the subscriber settle
        return self.pubs[key]

    def codec(self, step: dict[str, Any]) -> Codec:
        flight = self.flight if step.get("flight", "real") == "real" else self.flight ^ 1
        if step.get("sign", "none") == "none":
            return Codec(flight, None)
        fk = generate(self.uav_id)              # keys of the attacker's own
        return Codec(flight, {"uav": fk.keys["link"], "cloud": fk.keys["link"],
                              "relay": fk.keys["relay"], "hop": fk.keys["hop"]})

    def tick_of(self, step: dict[str, Any]) -> int:
        t = step.get("tick", "now")
        if isinstance(t, int):
            return t
        return self.tick + (int(t.split("+")[1]) if "+" in t else 0)

    def packet(self, step: dict[str, Any], codec: Codec) -> bytes:
        what, tick = step["what"], self.tick_of(step)
        if tick > MAX_TICK:                     # our encoder refuses it; an attacker need not
            return self.raw_frame(what, tick, codec.flight_id)
        if what == "control":                   # full nose-down, throttle 0
            seq = np.tile([0.4363, 0.0, 0.0, 0.0], (10, 1))
            return codec.encode(ControlPacket.from_array(self.uav_id, tick, 0, 20_000_000, seq))
        if what == "sensor":
            return codec.encode(SensorPacket(self.uav_id, tick, 0, (0.0,) * 11))
        if what == "notice":
            return codec.encode(RelayNotice(self.uav_id, tick, 0, step["channel"], "dropped"))
        size = step.get("size", 64)             # garbage; "size" beyond a packet's limit
        key = (len(self.pubs), size)            # the same bytes each time: made once
        if key not in self.garbage:
            self.garbage[key] = bytes(np.random.default_rng(key[0]).integers(0, 256, size,
                                                                             np.uint8))
        return self.garbage[key]

    def raw_frame(self, what: str, tick: int, flight: int) -> bytes:
        """An unsigned frame built by hand (the attacker's own encoder)."""
        kind, body = ((K_CONTROL, [[0], [[0.4363, 0.0, 0.0, 0.0]]]) if what == "control"
                      else (K_SENSOR, [[0.0] * 11, -1, -1, False]))
        head = bytes((SCHEMA_VERSION, 0)) + msgpack.packb(
            [kind, self.uav_id, flight, tick, 0, *body], use_bin_type=True)
        return head + struct.pack(">I", zlib.crc32(head))

    def run(self, step: dict[str, Any]) -> int:
        if step["what"] == "alive":              # a liveliness token on the peer's key
            from cloudwing.common.transport import alive_key
            self.tokens.append(self.node.session.liveliness().declare_token(
                alive_key(self.uav_id, step["node"], self.flight)))
            return 1
        pub, codec = self.pub(step["key"]), self.codec(step)
        period = 1.0 / step.get("rate_hz", 1000.0)
        n = step.get("count", 1)
        for i in range(n):
            self.spy()
            pub.put(self.packet(step, codec))
            if i + 1 < n:
                time.sleep(period)
        return n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.attacker", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--uav-id", default="uav1")
    ap.add_argument("--plan", required=True, help="JSON list of steps")
    ap.add_argument("--out", required=True, help="JSON of packets sent per step")
    ap.add_argument("--hold-s", type=float, default=0.0,
                    help="stay connected this long after the plan (tokens stay up)")
    ap.add_argument("--ready", default=None,
                    help="write this file once the plan's publishers are declared: a flight "
                         "started then meets the whole attack (which waits for tick 5)")
    args = ap.parse_args(argv)
    plan = json.loads(Path(args.plan).read_text())
    a = Attacker(args.connect, args.uav_id)
    sent: dict[str, int] = {}
    try:
        for step in plan:                        # declared before the flight, not in it
            if step["what"] != "alive":
                a.pub(step["key"])
        if args.ready:
            Path(args.ready).write_text("ready\n")
        end = time.monotonic() + 60
        while a.tick < 5:                        # wait until the flight is flying
            if time.monotonic() > end:
                print("attacker: the flight never started", file=sys.stderr)
                return 2
            a.spy(0.2)
        for step in plan:
            sent[step["name"]] = a.run(step)
        Path(args.out).write_text(json.dumps({"sent": sent, "flight": a.flight,
                                              "last_tick": a.tick}))
        time.sleep(args.hold_s)
    finally:
        a.node.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
