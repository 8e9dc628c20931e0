"""What a process forked by the fork server sees (tests/test_zygote.py): written as JSON."""

from __future__ import annotations

import json
import os
import sys
import time


def _umask() -> int:
    with open("/proc/self/status") as fh:
        return next(int(ln.split()[1], 8) for ln in fh if ln.startswith("Umask:"))


def main(argv: list[str]) -> int:
    out, mode = argv[0], argv[1]
    if mode == "sleep":
        time.sleep(60)
    stdin = sys.stdin.buffer.read() if mode == "stdin" else b""
    print("to stderr", file=sys.stderr, flush=True)
    with open(out, "w") as fh:
        json.dump({"pid": os.getpid(), "sid": os.getsid(0), "cwd": os.getcwd(),
                   "env": os.environ.get("CW_PROBE"), "env_keys": sorted(os.environ),
                   "nice": os.getpriority(os.PRIO_PROCESS, 0),
                   "cpus": sorted(os.sched_getaffinity(0)), "umask": _umask(),
                   "stdin": stdin.decode(), "argv": sys.argv}, fh)
    return int(argv[2]) if len(argv) > 2 else 0
