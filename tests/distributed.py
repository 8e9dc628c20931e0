"""Helpers of the integration tests: real processes, real Zenoh sessions, bounded in time."""

from __future__ import annotations

import functools
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from cloudwing.deploy.launch.stack import Node, Stack, fly_stack, run_command

FLIGHT_TIMEOUT_S = 180.0


@functools.cache
def fifo_permitted() -> bool:
    """Whether a process here may enter SCHED_FIFO at the tests' priority (--rt-priority)."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))"
    return hasattr(os, "SCHED_FIFO") and subprocess.run(
        [sys.executable, "-c", probe], capture_output=True).returncode == 0


def fly_distributed(sc_argv: list[str], timing: str, run_dir: Path, *,
                    uav_extra: list[str] | None = None, cloud_extra: list[str] | None = None,
                    relay_extra: list[str] | None = None) -> dict[str, Any]:
    """Relay + Cloud + UAV on loopback; waits for the UAV, stops the rest with SIGINT."""
    traj = run_dir / "uav.npz"
    st, rc = fly_stack(sc_argv, timing, run_dir, timeout_s=FLIGHT_TIMEOUT_S,
                       uav_extra=["--trajectory", str(traj), *(uav_extra or [])],
                       cloud_extra=cloud_extra, relay_extra=relay_extra)
    return collect(st, rc, traj)


def collect(st: Stack, rc: int, traj: Path) -> dict[str, Any]:
    out: dict[str, Any] = {"rc": rc, "run_dir": st.run_dir, "execed": {}}
    for name in ("uav", "cloud", "relay"):
        node = getattr(st, name)
        out[name] = node.result() if node else None
        if node:                      # started by exec, not forked by the fork server
            out["execed"][name] = isinstance(node.proc, subprocess.Popen)
        log = st.run_dir / f"{name}.log"
        out[f"{name}_log"] = log.read_text() if log.exists() else ""
    out["traj"] = dict(np.load(traj)) if traj.exists() else None
    return out


def wait_for_log(node: Node | None, text: str, timeout_s: float = 90.0) -> None:
    """Wait until a node's log says ``text`` (e.g. its 5 s progress line), so a test acts on
    the flight's progress rather than on a guess of how long start-up takes."""
    import time

    if node is None or node.log is None:
        raise AssertionError("the node was started without a log")
    end = time.monotonic() + timeout_s
    while text not in node.log.read_text():
        if node.proc.poll() is not None:
            raise AssertionError(f"{node.name} exited before its log said {text!r}")
        if time.monotonic() > end:
            raise AssertionError(f"{node.name}'s log did not say {text!r} in {timeout_s:g} s")
        time.sleep(0.1)


def explain(res: dict[str, Any]) -> str:
    return "\n".join(f"--- {n}.log ---\n{res.get(n + '_log', '')[-3000:]}"
                     for n in ("uav", "cloud", "relay"))


def cloudwing(*args: str, timeout: float = 60.0, netns: str | None = None,
              env: dict[str, str] | None = None, cwd: str | Path | None = None
              ) -> subprocess.CompletedProcess:
    """``cloudwing args...`` to its end, output captured: forked by the launcher's fork
    server (the command's own ``main``, minus 2-3 s of imports), exec'd in a namespace."""
    return run_command(list(args), timeout, env=env, cwd=cwd, netns=netns)


def can_make_netns() -> str:
    """Empty string when network namespaces can be made here, else why not."""
    if os.geteuid() != 0:
        return "needs root to create network namespaces"
    if shutil.which("ip") is None:
        return "iproute2 ('ip') is not installed"
    probe = f"cwprobe{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"'ip netns add' failed: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return ""


def flight_of(run_dir: Path) -> int:
    """The flight id of the keys the launcher made for a run (``run_dir/keys``)."""
    from cloudwing.common.auth import load

    return load(run_dir / "keys", "operator").flight_id


def read_json(p: Path) -> Any:
    return json.loads(p.read_text())
