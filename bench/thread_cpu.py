"""CPU of running processes by thread name (issue #13): how much of a node's CPU is its
Python main thread and how much Zenoh's own runtime threads (rx-*, tx-*, acc-*, app-*,
net-*), from ``/proc/PID/task`` over a window.  Linux only.

Start a flight, then point this at its node processes, e.g. for a lockstep demo::

    cloudwing demo --timing lockstep --duration-s 600 --out /tmp/d &
    python -m bench.thread_cpu --seconds 10 $(pgrep -f cloudwing.deploy.launch.zygote)

It prints each process's CPU in the window (% of one core) and the share of each thread
name (threads of one name added up; Zenoh's rx-0 and rx-1 are two names).  It never asserts.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def snapshot(pid: int) -> dict[int, tuple[str, int]]:
    """Each thread's (name, clock ticks of CPU so far: user + system), by thread id."""
    out: dict[int, tuple[str, int]] = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                stat = f.read()
        except OSError:                 # the thread ended meanwhile
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2:].split()
        out[int(tid)] = (name, int(fields[11]) + int(fields[12]))
    return out


def by_name(before: dict[int, tuple[str, int]],
            after: dict[int, tuple[str, int]]) -> dict[str, float]:
    """Seconds of CPU in the window by thread name (threads of one name added up; a thread
    started in the window counts from zero)."""
    out: dict[str, float] = {}
    for tid, (name, ticks) in after.items():
        used = ticks - (before[tid][1] if tid in before else 0)
        out[name] = out.get(name, 0.0) + used / TICKS
    return out


def role(pid: int) -> str:
    """What a node process runs, from its command line (a forked node keeps its server's
    command line: then its pid)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmd = f.read().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return f"pid {pid}"
    return f"pid {pid} ({cmd[:70]})"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("pids", type=int, nargs="+", metavar="PID")
    ap.add_argument("--seconds", type=float, default=10.0, help="the window (default 10)")
    a = ap.parse_args(argv)
    if not os.path.isdir("/proc/self/task"):
        ap.error("needs Linux's /proc")
    if a.seconds <= 0:
        ap.error("--seconds must be positive")
    missing = [p for p in a.pids if not os.path.isdir(f"/proc/{p}")]
    if missing:
        ap.error(f"no such process: {', '.join(map(str, missing))}")
    before = {p: snapshot(p) for p in a.pids}
    t0 = time.monotonic()
    time.sleep(a.seconds)
    after = {p: snapshot(p) for p in a.pids if os.path.isdir(f"/proc/{p}")}
    window = time.monotonic() - t0
    total_all = 0.0
    for p, now in after.items():
        used = by_name(before[p], now)
        total = sum(used.values())
        total_all += total
        print(f"{role(p)}: {100 * total / window:.0f} % of a core")
        for k, v in sorted(used.items(), key=lambda kv: -kv[1]):
            if v > 0:
                print(f"    {k:16} {100 * v / max(total, 1e-9):5.1f} %")
    print(f"together: {100 * total_all / window:.0f} % of a core over {window:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
