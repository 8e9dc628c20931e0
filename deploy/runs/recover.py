"""``cloudwing recover``: a finished recording from the stream file of a writer that did not
finish it (killed, or the machine went down while it flew).

While a flight runs, a node's writer files its node's bytes as they came (a *stream file*,
``common/recorder.py``); at the end it makes the recording's channels from them.  A stream
file is read by ``report`` and ``replay`` as it is, but a viewer such as Foxglove sees only
the stream: this makes of it the file the writer would have made, up to the stream's last
complete chunk (with the packets' ``/fields``; metadata ``recorder_cut_short`` when the
stream ends before its node's end, which ``report`` warns about).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cloudwing.common.errors import CloudwingError
from cloudwing.common.recorder import RecordingError, finished, recover


def run(args: argparse.Namespace) -> int:
    target = Path(args.target)
    if target.is_dir():
        if args.out is not None:
            raise CloudwingError("--out takes one file: give the .mcap file, not its run "
                                 "directory")
        # a run's nodes, its standby among them, and a fleet run's per-UAV directories
        files = sorted(target.rglob("*.mcap"))
        if not files:
            raise CloudwingError(f"{target}: no .mcap files in this run directory")
        todo = [f for f in files if not finished(f)]
        if not todo:
            print(f"{target}: all {len(files)} recordings are finished; nothing to recover",
                  file=sys.stderr)
            return 0
    elif not target.exists():
        raise CloudwingError(f"{target}: no such file or directory")
    else:
        todo = [target]
    failed = []
    for f in todo:
        out = Path(args.out) if args.out is not None else f
        try:
            n = recover(f, out)
        except RecordingError as exc:
            if len(todo) == 1:
                raise CloudwingError(str(exc)) from None
            print(f"error: {exc}", file=sys.stderr)
            failed.append(f.name)
            continue
        print(f"{f}: recovered {n / 1e6:.1f} MB of stream into "
              f"{'itself' if out == f else out}", file=sys.stderr)
    if failed:
        print(f"{len(failed)} of {len(todo)} files not recovered: {', '.join(failed)}",
              file=sys.stderr)
        return 1
    return 0
