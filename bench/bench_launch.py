"""What starting a flight's nodes costs: exec'd (``python -m cloudwing.deploy.cli.main``)
against forked by the launcher's fork server (``deploy/launch/zygote.py``).

Each round flies the same short lockstep stack (relay, Cloud, UAV, mutual TLS, recording
on) once each way, in alternating order, from this one launcher process, and reads: the
wall time from starting the stack until every node has stopped, the part of it that is
not the UAV's flight loop (start-up, waiting for peers, stopping), and the CPU time the
whole machine spent meanwhile (``/proc/stat``: every process, so run it on an otherwise
idle machine).  The fork server's own start (paid once per launcher) is timed apart.
Run: ``python -m bench.bench_launch [--rounds 5] [--duration-s 5]``.  It prints; it
never asserts.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from cloudwing.deploy.launch import stack
from cloudwing.deploy.launch.zygote import SPAWN_ENV


def machine_cpu_s() -> float:
    """Busy CPU seconds of the whole machine since boot (user, nice, system, irq)."""
    f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return (f[0] + f[1] + f[2] + f[5] + f[6]) / os.sysconf("SC_CLK_TCK")


def one(mode: str, duration_s: float) -> tuple[float, float, float]:
    """(wall s, wall s less the UAV's flight loop, machine CPU s) of one stack."""
    if mode == "exec":
        os.environ[SPAWN_ENV] = "exec"
    else:
        os.environ.pop(SPAWN_ENV, None)
    with tempfile.TemporaryDirectory() as d:
        c0, t0 = machine_cpu_s(), time.monotonic()
        st, rc = stack.fly_stack(["--profile", "bernoulli30", "--seed", "3", "--duration-s",
                                  str(duration_s)], "lockstep", Path(d), timeout_s=600)
        wall, cpu = time.monotonic() - t0, machine_cpu_s() - c0
        res = st.the_uav().result()
        if rc != 0 or res is None:
            raise RuntimeError(f"{mode}: the UAV exited {rc}: "
                               + (Path(d) / "uav.log").read_text()[-1500:])
    return wall, wall - res["wall_s"], cpu


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=5, help="stacks flown each way")
    ap.add_argument("--duration-s", type=float, default=5.0, help="each flight's length")
    a = ap.parse_args(argv)
    from cloudwing.deploy.warm import ensure_warm

    ensure_warm()
    t0 = time.monotonic()
    z = stack._zygote(dict(os.environ))
    print(f"fork server ready in {time.monotonic() - t0:.2f} s"
          + ("" if z else " (none: every stack below is exec'd)"), flush=True)
    got: dict[str, list[tuple[float, float, float]]] = {"exec": [], "fork": []}
    for r in range(a.rounds):
        for mode in (("exec", "fork") if r % 2 == 0 else ("fork", "exec")):
            got[mode].append(one(mode, a.duration_s))
            w, o, c = got[mode][-1]
            print(f"  round {r + 1} {mode}: wall {w:.2f} s, not flying {o:.2f} s, "
                  f"machine CPU {c:.2f} s", flush=True)
    med = {m: [statistics.median(x[i] for x in v) for i in range(3)] for m, v in got.items()}
    print(f"\nmedians over {a.rounds} rounds, {a.duration_s:g} s lockstep flights:")
    print("| | wall s | not flying s | machine CPU s |")
    print("|---|---|---|---|")
    for m in ("exec", "fork"):
        print(f"| {m} | " + " | ".join(f"{v:.2f}" for v in med[m]) + " |")
    print("| exec / fork | " + " | ".join(f"{e / f:.2f}" for e, f in
                                         zip(med["exec"], med["fork"], strict=True)) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
