"""A client of the flight's router that should get nowhere, as a real process (issue #9).

It connects over TLS with whatever it is given (no certificate, one of another CA, an
expired one, or a real node's certificate used beyond its role), then runs a plan and
writes what happened: whether it connected (and Zenoh's reason when not), how many
messages each subscription received and how many replies each query got::

    python -m tests.intruder --connect tls/127.0.0.1:PORT --ca CA [--cert C --key K]
        --plan plan.json --out result.json [--ready FILE] [--hold-s S] [--until FILE]

A step: ``{"name": N, "op": "subscribe" | "put" | "query" | "token" | "watch",
"key": KEY, "count": N}`` (``watch``: count liveliness tokens appearing on KEY).
Every put carries the marker ``INTRUDER`` so the test can look for it
in the flight's recordings.  Subscriptions and tokens are declared first (then
``--ready`` is written); ``{"op": "wait", "name": SUB, "count": N}`` waits until a
subscription has received N messages (up to 60 s) before the steps after it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import zenoh

from cloudwing.common.transport import tls_failure

MARKER = b"INTRUDER"


def config(connect: str, ca: str, cert: str | None, key: str | None) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([connect]))
    c.insert_json5("scouting/multicast/enabled", "false")
    tls: dict[str, Any] = {"root_ca_certificate": ca, "enable_mtls": cert is not None}
    if cert:
        tls |= {"connect_certificate": cert, "connect_private_key": key}
    c.insert_json5("transport/link/tls", json.dumps(tls))
    return c


class Session:
    """The intruder's one session: its subscriptions' counts, replies and puts."""

    def __init__(self, session: Any) -> None:
        self.session = session
        self.got: dict[str, int] = {}
        self.replies: dict[str, int] = {}
        self.sent: dict[str, int] = {}
        self.keep: list[Any] = []

    def declare(self, st: dict[str, Any]) -> None:
        if st["op"] == "subscribe":
            self.got[st["name"]] = 0

            def on(_s: Any, n: str = st["name"]) -> None:
                self.got[n] += 1
            # only what came through the router (not its own puts, looped back)
            self.keep.append(self.session.declare_subscriber(
                st["key"], on, allowed_origin=zenoh.Locality.REMOTE))
        elif st["op"] == "token":
            self.keep.append(self.session.liveliness().declare_token(st["key"]))
        elif st["op"] == "watch":               # liveliness tokens that appear on a key
            self.got[st["name"]] = 0

            def up(smp: Any, n: str = st["name"]) -> None:
                if smp.kind == zenoh.SampleKind.PUT:
                    self.got[n] += 1
            self.keep.append(self.session.liveliness().declare_subscriber(
                st["key"], up, history=True))

    def act(self, st: dict[str, Any]) -> None:
        if st["op"] == "wait":
            end = time.monotonic() + 60
            while self.got[st["name"]] < st["count"] and time.monotonic() < end:
                time.sleep(0.01)
        elif st["op"] == "put":
            pub = self.session.declare_publisher(
                st["key"], express=True, congestion_control=zenoh.CongestionControl.BLOCK)
            self.keep.append(pub)
            time.sleep(0.2)                 # let routes settle
            for i in range(st.get("count", 1)):
                pub.put(MARKER + i.to_bytes(4, "big"))
                time.sleep(0.001)
            self.sent[st["name"]] = st.get("count", 1)
        elif st["op"] == "query":
            self.replies[st["name"]] = sum(
                r.ok is not None
                for r in self.session.get(st["key"], payload=MARKER, timeout=2.0))

    def close(self) -> None:
        for k in reversed(self.keep):
            try:
                k.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self.session.close()


def run(args: argparse.Namespace, plan: list[dict[str, Any]]) -> dict[str, Any]:
    def make() -> zenoh.Config:
        return config(args.connect, args.ca, args.cert, args.key)
    try:
        s = Session(zenoh.open(make()))
    except Exception:  # noqa: BLE001 - the refusal is the point; say why
        return {"connected": False, "cause": tls_failure(make)}
    try:
        for st in plan:
            s.declare(st)
        if args.ready:
            Path(args.ready).write_text("ready\n")
        for st in plan:
            s.act(st)
        time.sleep(args.hold_s)
        end = time.monotonic() + 300
        while args.until and not Path(args.until).exists() and time.monotonic() < end:
            time.sleep(0.05)
        return {"connected": True, "received": dict(s.got), "replies": s.replies,
                "sent": s.sent}
    finally:
        s.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.intruder", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--ca", required=True, help="the CA it trusts (to get to the handshake)")
    ap.add_argument("--cert", default=None)
    ap.add_argument("--key", default=None)
    ap.add_argument("--plan", default=None, help="JSON list of steps")
    ap.add_argument("--out", required=True)
    ap.add_argument("--ready", default=None)
    ap.add_argument("--hold-s", type=float, default=0.0)
    ap.add_argument("--until", default=None, help="stay until this file exists (<= 300 s)")
    args = ap.parse_args(argv)
    plan = json.loads(Path(args.plan).read_text()) if args.plan else []
    res = run(args, plan)
    Path(args.out).write_text(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
