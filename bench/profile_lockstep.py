"""Where a lockstep tick's time goes (issue #13): hops, waits and CPU per process.

A lockstep tick is causal: y(k) leaves the UAV, reaches the Cloud through the relay, and
the UAV waits for u(k) (or the relay's notice that it was lost) before it steps the
plant.  Its critical path is 4 network hops (UAV -> relay, relay -> Cloud, Cloud -> relay,
relay -> UAV) and 4 Python wake-ups (the relay twice, the Cloud, the UAV); the ACK
travels off it.  This flies the stack in lockstep and prints, as medians over
``--repeats``:

- wall time per tick, and the UAV's wait for the control outcome (sensor out -> control
  in, p50) within it;
- CPU per tick of each node process while it flies (all its threads: Python, Zenoh's,
  TLS), their sum, and the speed the machine's cores would allow if nothing waited;
- the floor: the same 4-hop chain with nothing but a Python forwarder in a Zenoh router
  and a Python echo in a client (plain TCP, no packet work), round trip p50 and CPU, for
  each way a packet can reach that Python (``--floor-handlers``): in Zenoh's thread
  (``callback``), through a queue to another thread as the nodes' inbox does (``queue``),
  or from a Zenoh FIFO channel with no Python on Zenoh's thread (``fifo``; its receive
  has no timeout, so a lost packet would hang that floor);
- with ``--calls``, one more flight whose nodes time their main methods (CPU per call,
  against the same call in a warm loop: what the cold caches of a tick that wakes three
  processes in turn cost; a figure includes the timed calls nested in it: the
  recorder's ``write_all`` its ``hand``.  Since ed9babb the nodes hand their records
  after their answers, outside ``CloudFlight.advance`` and the UAV's ``hold_tick``, so
  those two no longer include ``Recorder.hand`` as they did before it).

Run: ``python -m bench.profile_lockstep [--duration-s 60] [--repeats 3] [--no-record]
[--no-tls|--insecure] [--floor-handlers callback queue fifo] [--calls]``.  It prints; it
never asserts.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import time

from bench.common import call_rows, fly_nodes, timed_methods
from cloudwing.common.transport import ZenohOptions

FLOOR_TRIPS = 3000

# --calls: what each node's main thread spends, per call, inside a lone lockstep flight
CALLS = {
    "uav": [("cloudwing.uav_node.node", "UavNode", m) for m in ("begin", "finish")] + [
        ("cloudwing.common.packets", "Codec", "decode"),
        ("cloudwing.common.packets", "Codec", "encode"),
        ("cloudwing.common.recorder", "Recorder", "write"),
        ("cloudwing.common.recorder", "Recorder", "write_all"),
        ("cloudwing.common.recorder", "Recorder", "hand"),
        ("cloudwing.uav_node.telemetry", "", "hold_tick"),
        ("cloudwing.common.transport", "ZenohNode", "get")],
    "cloud": [("cloudwing.cloud_node.node", "CloudFlight", m) for m in
              ("advance", "pump", "publish")] + [
        ("cloudwing.cloud_node.cloud", "Cloud", "on_sensor"),
        ("cloudwing.cloud_node.cloud", "Cloud", "on_ack"),
        ("cloudwing.common.packets", "Codec", "decode"),
        ("cloudwing.common.packets", "Codec", "encode"),
        ("cloudwing.common.recorder", "Recorder", "write"),
        ("cloudwing.common.recorder", "Recorder", "write_all"),
        ("cloudwing.common.recorder", "Recorder", "hand"),
        ("cloudwing.cloud_node.telemetry", "", "hold_control"),
        ("cloudwing.cloud_node.telemetry", "", "hold_bc"),
        ("cloudwing.common.transport", "ZenohNode", "get")],
    "relay": [("cloudwing.netem.relay_core", "RelayCore", "process"),
              ("cloudwing.common.packets", "Codec", "decode_hop"),
              ("cloudwing.common.recorder", "Recorder", "write"),
              ("cloudwing.common.recorder", "Recorder", "write_all"),
              ("cloudwing.common.recorder", "Recorder", "hand"),
              ("cloudwing.common.transport", "ZenohNode", "get")]}

def calls(argv: list[str]) -> None:
    """One flight with the nodes' methods timed; per call against the same calls in a
    warm loop."""
    from bench.profile_fleet_cloud import tight_loop

    with timed_methods(CALLS) as timings:
        s = fly_nodes(argv, "lockstep")
        acc = {r: timings(r) for r in CALLS}
    ticks = s["uav"]["ticks"]
    alone = tight_loop()
    print(f"main-thread CPU per call inside the flight ({ticks} ticks), against the same call "
          "in a warm loop (profile_fleet_cloud's) where there is one:")
    for r, a in acc.items():
        print(f"  {r}: process CPU {s[r]['process_cpu_s'] / ticks * 1e6:.0f} us per tick")
        for label, n, per, per_tick, solo in call_rows(a, ticks, alone):
            print(f"    {label:22} {n:5.2f} calls/tick {per:7.1f} us/call {per_tick:7.1f} us/tick"
                  + (f"   warm loop {solo:5.1f} us/call, ratio {per / solo:4.1f}" if solo else ""))


def fly(argv: list[str]) -> dict[str, float]:
    s = fly_nodes(argv, "lockstep")
    uav = s["uav"]
    return {"ticks": uav["ticks"], "wall_s": uav["wall_s"],
            "wait_p50_us": uav["latency_sensor_to_actuator_us_p50"],
            **{f"{n}_cpu_s": s[n]["process_cpu_s"] for n in ("uav", "cloud", "relay")}}


# --------------------------------------------------------------- the 4-hop floor
def _session(role: str, port: int):   # noqa: ANN202 (zenoh.Session)
    """The nodes' own Zenoh configuration (ZenohOptions), without TLS."""
    import zenoh

    ep = (f"tcp/127.0.0.1:{port}",)
    opts = (ZenohOptions(mode="router", listen=ep) if role == "relay"
            else ZenohOptions(connect=ep))
    return zenoh.open(opts.config())


HANDLERS = ("callback", "queue", "fifo")


def floor_role(role: str, port: int, handler: str) -> None:
    """A child of the floor: ``relay`` forwards tx -> rx, ``cloud`` echoes; each prints its
    CPU when stdin closes.  ``handler``: how a packet reaches the Python that forwards it --
    ``callback``: in Zenoh's own thread; ``queue``: Zenoh's thread puts it on a queue and
    another thread takes it, as the nodes' inbox does; ``fifo``: a Zenoh FIFO channel that
    the other thread receives from (no Python on Zenoh's thread)."""
    import queue
    import threading

    import zenoh

    s = _session(role, port)
    cc = zenoh.CongestionControl.BLOCK
    pubs = {k: s.declare_publisher(k, express=True, congestion_control=cc)
            for k in ("rx/cloud", "rx/uav", "tx/cloud")}
    route = {"tx/uav": "rx/cloud", "tx/cloud": "rx/uav", "rx/cloud": "tx/cloud"}
    keys = ("tx/uav", "tx/cloud") if role == "relay" else ("rx/cloud",)
    subs: list = []
    if handler == "fifo":
        sub = s.declare_subscriber("tx/*" if role == "relay" else "rx/cloud",
                                   zenoh.handlers.FifoChannel(1024))
        subs.append(sub)

        def take() -> tuple[str, bytes]:
            m = sub.recv()
            return str(m.key_expr), m.payload.to_bytes()
    else:
        q: queue.SimpleQueue = queue.SimpleQueue()

        def on(key: str):   # noqa: ANN202 (the sample callback)
            if handler == "callback":
                return lambda m: pubs[route[key]].put(m.payload.to_bytes())
            return lambda m: q.put((key, m.payload.to_bytes()))
        for k in keys:
            subs.append(s.declare_subscriber(k, zenoh.handlers.Callback(on(k), indirect=False)))
        take = q.get
    if handler != "callback":
        def loop() -> None:
            while True:
                k, data = take()
                pubs[route[k]].put(data)
        threading.Thread(target=loop, daemon=True).start()
    print("ready", flush=True)
    cpu0 = time.process_time()
    sys.stdin.read()
    print(json.dumps({"cpu_s": time.process_time() - cpu0}), flush=True)
    os._exit(0)          # the loop thread may sit in a Zenoh receive


def floor(handler: str = "queue") -> dict[str, float]:
    import queue

    import zenoh

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    kids = {}
    for role in ("relay", "cloud"):
        kids[role] = subprocess.Popen([sys.executable, "-m", "bench.profile_lockstep",
                                       "--floor-role", role, str(port), handler], text=True,
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        assert kids[role].stdout.readline().strip() == "ready"
    try:
        s = _session("uav", port)
        if handler == "fifo":
            sub = s.declare_subscriber("rx/uav", zenoh.handlers.FifoChannel(1024))
            get = sub.recv
        else:
            q: queue.SimpleQueue = queue.SimpleQueue()
            sub = s.declare_subscriber("rx/uav", zenoh.handlers.Callback(
                lambda m: q.put(m.payload.to_bytes()), indirect=False))

            def get() -> object:
                return q.get(timeout=5.0)
        pub = s.declare_publisher("tx/uav", express=True,
                                  congestion_control=zenoh.CongestionControl.BLOCK)
        time.sleep(1.0)                       # routes settle
        rtt, payload, cpu0 = [], os.urandom(200), time.process_time()
        for _ in range(FLOOR_TRIPS):
            t = time.perf_counter_ns()
            pub.put(payload)
            get()
            rtt.append((time.perf_counter_ns() - t) / 1e3)
        cpu = {"uav": time.process_time() - cpu0}
        del sub
        s.close()
    finally:
        for role, p in kids.items():
            out, _ = p.communicate("", timeout=30)
            cpu[role] = json.loads(out.strip().splitlines()[-1])["cpu_s"]
    return {"rtt_p50_us": statistics.median(rtt), **{f"{r}_cpu_s": c for r, c in cpu.items()}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--loss-rate", default="0.3")
    ap.add_argument("--calls", action="store_true",
                    help="then one more flight with the nodes' methods timed per call")
    ap.add_argument("--floor-handlers", nargs="+", choices=HANDLERS, default=list(HANDLERS),
                    help="how the floor's packets reach Python (default: all three)")
    ap.add_argument("--floor-role", nargs=3, metavar=("ROLE", "PORT", "HANDLER"),
                    help=argparse.SUPPRESS)
    a, extra = ap.parse_known_args(argv)
    if a.floor_role:
        floor_role(a.floor_role[0], int(a.floor_role[1]), a.floor_role[2])
        return 0
    runs, floors = [], []
    for i in range(a.repeats):
        runs.append(fly(["--loss-rate", a.loss_rate, "--duration-s", str(a.duration_s),
                         *extra]))
        floors.append({h: floor(h) for h in a.floor_handlers})
        print(f"  repeat {i + 1}/{a.repeats}: {a.duration_s / runs[-1]['wall_s']:.1f}x real "
              "time", file=sys.stderr, flush=True)

    def med(rows: list[dict], key: str, per_tick: bool = True) -> float:
        return statistics.median(r[key] / (r["ticks"] if per_tick else 1) for r in rows)

    wall = med(runs, "wall_s") * 1e6
    flags = " ".join(extra) or "TLS + ACL, signed, recording on"
    print(f"lockstep, {a.duration_s:g} s at {float(a.loss_rate):.0%} loss ({flags}), medians "
          f"of {a.repeats}:")
    speed = a.duration_s / med(runs, "wall_s", False)
    print(f"  wall per tick            {wall:7.0f} us  ({speed:.1f}x real time; 20x is 1000 us)")
    print(f"  UAV waits for u(k)       {med(runs, 'wait_p50_us', False):7.0f} us  p50, sensor "
          "out -> control in (relay, Cloud, relay and 4 hops)")
    cpu = {n: med(runs, f"{n}_cpu_s") * 1e6 for n in ("uav", "cloud", "relay")}
    for n, c in cpu.items():
        print(f"  CPU per tick, {n:<6}     {c:7.0f} us")
    total = sum(cpu.values())
    cores = os.cpu_count() or 1
    print(f"  CPU per tick, together   {total:7.0f} us  (on {cores} cores, at best "
          f"{a.duration_s / (total * 1e-6 * (a.duration_s / 0.02) / cores):.0f}x if nothing "
          "waited; 0.02 s ticks)")
    for h in a.floor_handlers:
        fl = {k: statistics.median(f[h][k] for f in floors) for k in floors[0][h]}
        print(f"  floor, {h:<8}: the same 4 hops, a Python forwarder and echo, plain TCP, no "
              f"packet work: round trip p50 {fl['rtt_p50_us']:.0f} us; CPU per trip uav "
              f"{fl['uav_cpu_s'] / FLOOR_TRIPS * 1e6:.0f}, cloud "
              f"{fl['cloud_cpu_s'] / FLOOR_TRIPS * 1e6:.0f}, relay "
              f"{fl['relay_cpu_s'] / FLOOR_TRIPS * 1e6:.0f} us")
    if a.calls:
        calls(["--loss-rate", a.loss_rate, "--duration-s", str(a.duration_s), *extra])
    return 0


if __name__ == "__main__":
    sys.exit(main())
