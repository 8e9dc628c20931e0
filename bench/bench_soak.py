"""Soak: a long real-time flight under ge_bursty with authentication on (issue #8).

Relay, Cloud and UAV as three processes on loopback, fresh keys, no MCAP (the recorder is
measured by bench_recording); every ``--sample-s`` the resident memory (VmRSS) of each
process.  At the end: the UAV's sensor -> actuator latency p50/p99/p99.9/max and its
deadline misses, each node's memory slope (least squares over the second half, so
start-up does not count) next to what its per-tick records are expected to add, and
whether every message is accounted for (UAV and Cloud buckets sum to their arrivals; the
relay's outcomes sum to what it received).
Run: ``python -m bench.bench_soak [--duration-s 7200] [--profile ge_bursty] [--out F.json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cloudwing.deploy.launch.stack import free_port, start_stack
from cloudwing.deploy.launch.zygote import SPAWN_ENV


def rss_kb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return float(line.split()[1])
    except OSError:
        pass
    return float("nan")


def slope_kb_per_h(t_s: np.ndarray, kb: np.ndarray) -> float:
    half = len(t_s) // 2
    t, y = t_s[half:], kb[half:]
    ok = np.isfinite(y)
    if ok.sum() < 3:
        return float("nan")
    return float(np.polyfit(t[ok], y[ok], 1)[0] * 3600.0)


def accounted(uav: dict, cloud: dict, relay: dict) -> dict[str, bool]:
    rc = uav["received_control"]
    out = {"uav": rc["total"] == sum(v for k, v in rc.items() if k != "total")}
    for ch, b in cloud["received"].items():
        out[f"cloud_{ch}"] = b["total"] == sum(v for k, v in b.items() if k != "total")
    for ch, c in relay["counts"].items():
        out[f"relay_{ch}"] = c.get("received", 0) == sum(
            v for k, v in c.items() if k not in ("received", "duplicated"))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.bench_soak", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration-s", type=float, default=7200.0)
    ap.add_argument("--profile", default="ge_bursty")
    ap.add_argument("--sample-s", type=float, default=30.0)
    ap.add_argument("--out", default=None, help="also write the result as JSON here")
    a = ap.parse_args(argv)
    # exec'd nodes: a forked node's resident memory also holds the pages it shares with
    # the fork server, copied as they are touched, which would read as growth
    os.environ[SPAWN_ENV] = "exec"
    with tempfile.TemporaryDirectory(prefix="cloudwing-soak-") as d:
        run = Path(d)
        argv_sc = ["--profile", a.profile, "--duration-s", str(a.duration_s), "--no-record"]
        st = start_stack(argv_sc, "realtime", free_port(), run, uav_extra=["--quiet"])
        nodes = {"uav": st.uav, "cloud": st.cloud, "relay": st.relay}
        t0 = time.monotonic()
        ts, mem = [], {n: [] for n in nodes}
        try:
            while st.the_uav().proc.poll() is None:
                ts.append(time.monotonic() - t0)
                for n, node in nodes.items():
                    mem[n].append(rss_kb(node.proc.pid) if node else float("nan"))
                print(f"soak: {ts[-1]:7.0f} s  RSS (MB) " + "  ".join(
                    f"{n} {mem[n][-1] / 1024:.0f}" for n in nodes), file=sys.stderr, flush=True)
                time.sleep(a.sample_s)
        finally:
            time.sleep(0.3)
            st.stop()
        res = {n: (node.result() if node else None) for n, node in nodes.items()}
    uav, cloud, relay = res["uav"], res["cloud"], res["relay"]
    if not (uav and cloud and relay):
        print(f"soak: a node left no summary: {[n for n, r in res.items() if not r]}")
        return 1
    t = np.array(ts)
    out = {
        "duration_s": a.duration_s, "profile": a.profile, "ticks": uav["ticks"],
        "latency_us": {q: uav[f"latency_sensor_to_actuator_us_{q}"]
                       for q in ("p50", "p99", "p999", "max")},
        "deadline_misses": uav["deadline_misses"], "overruns": uav["overruns"],
        "safe_mode_ticks": uav["safe_mode_ticks"],
        "rss_mb_end": {n: mem[n][-1] / 1024 for n in nodes},
        "rss_slope_mb_per_h": {n: slope_kb_per_h(t, np.array(mem[n])) / 1024 for n in nodes},
        # the per-tick records each node keeps for its summary, not a leak: 880 bytes a
        # tick at the UAV (its TickRecord, measured with tracemalloc), about 0.1 kB at the
        # Cloud (three lists of floats), none at the relay; at 50 Hz, per hour
        "records_mb_per_h_expected": {"uav": 880 * 180000 / 2**20,
                                      "cloud": 100 * 180000 / 2**20, "relay": 0.0},
        "accounted": accounted(uav, cloud, relay),
        "received_control": uav["received_control"],
        "relay_counts": relay["counts"],
    }
    text = json.dumps(out, indent=1)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
