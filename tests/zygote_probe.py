"""What a process forked by the fork server sees (tests/test_zygote.py): written as JSON."""

from __future__ import annotations

import json
import os
import random
import sys
import time


def main(argv: list[str]) -> int:
    out, mode = argv[0], argv[1]
    if mode == "sleep":
        time.sleep(60)
    stdin = sys.stdin.buffer.read() if mode == "stdin" else b""
    print("to stderr", file=sys.stderr, flush=True)
    with open(out, "w") as fh:
        json.dump({"pid": os.getpid(), "sid": os.getsid(0), "cwd": os.getcwd(),
                   "env": os.environ.get("CW_PROBE"), "nice": os.getpriority(os.PRIO_PROCESS, 0),
                   "cpus": sorted(os.sched_getaffinity(0)), "umask": os.umask(0o22),
                   "random": random.random(), "stdin": stdin.decode(), "argv": sys.argv}, fh)
    return int(argv[2]) if len(argv) > 2 else 0
