"""Recording overhead (issue #5): lockstep real-time factor over Zenoh with and without
MCAP recording on all three nodes, and MCAP bytes per flight-minute.  Goal: recording
costs <= 10 %.  Run: ``python -m bench.bench_recording [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

from cloudwing.deploy.launch.stack import fly_stack


def flight(record: bool) -> tuple[float, int]:
    with tempfile.TemporaryDirectory() as d:
        extra = [] if record else ["--no-record"]
        st, _ = fly_stack(["--loss-rate", "0.3", "--duration-s", "60"], "lockstep", Path(d),
                          timeout_s=600, uav_extra=extra, cloud_extra=extra, relay_extra=extra)
        assert st.uav is not None
        res = st.uav.result()
        assert res is not None
        size = sum(p.stat().st_size for p in Path(d).glob("*.mcap"))
        return res["wall_s"], size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    off, on, sizes = [], [], []
    for _ in range(a.repeats):          # interleaved, so machine drift hits both alike
        off.append(flight(False)[0])
        w, s = flight(True)
        on.append(w)
        sizes.append(s)
    w_off, w_on = statistics.median(off), statistics.median(on)
    print(f"lockstep 60 s flight, 30 % loss, median of {a.repeats}: without recording "
          f"{w_off:.2f} s ({60 / w_off:.1f}x), with recording {w_on:.2f} s ({60 / w_on:.1f}x); "
          f"recording costs {100 * (w_on / w_off - 1):+.1f} % (goal <= 10 %)")
    print(f"MCAP per flight-minute (uav + cloud + relay, zstd): "
          f"{statistics.median(sizes) / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
