"""``python -m bench`` (``make bench``): every benchmark in turn, each printing medians."""

from __future__ import annotations

import importlib
import sys

BENCHES = ("bench.bench_plant", "bench.bench_cloud", "bench.bench_auth",
           "bench.bench_recording", "bench.bench_distributed")


def main() -> int:
    for name in BENCHES:
        print(f"== {name}", flush=True)
        mod = importlib.import_module(name)
        rc = mod.main([]) if "argv" in mod.main.__code__.co_varnames else mod.main()
        if rc:
            return int(rc)
    print("(side by side with the code before issue #7: python -m bench.bench_inprocess; "
          "long runs: python -m bench.bench_soak, python -m bench.fuzz_codec)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
