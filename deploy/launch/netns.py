"""Three hosts on one machine: network namespaces uav, relay, cloud joined by veth pairs.

    [uav ns] u0 10.77.1.1 ---- r1 10.77.1.2 [relay ns] r2 10.77.2.2 ---- c0 10.77.2.1 [cloud ns]

IP forwarding is off in a new namespace and there is no route between the uav and cloud
namespaces, so the Cloud can reach the UAV only through the relay process.  Needs root.

    python -m cloudwing.deploy.launch.netns [--timing lockstep] [scenario flags...]

builds the namespaces, flies relay, Cloud and UAV across them, prints the summary and
removes everything it made (also on Ctrl-C).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from cloudwing.common.errors import CloudwingError

UAV_IP, RELAY_UAV_IP = "10.77.1.1", "10.77.1.2"
CLOUD_IP, RELAY_CLOUD_IP = "10.77.2.1", "10.77.2.2"
PORT = 7447


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise CloudwingError(f"ip {' '.join(args)}: {r.stderr.strip()}")


@dataclass
class Topology:
    suffix: str

    @property
    def uav(self) -> str:
        return f"cwuav{self.suffix}"

    @property
    def relay(self) -> str:
        return f"cwrelay{self.suffix}"

    @property
    def cloud(self) -> str:
        return f"cwcloud{self.suffix}"

    def create(self) -> Topology:
        try:
            for ns in (self.uav, self.relay, self.cloud):
                _ip("netns", "add", ns)
                _ip("-n", ns, "link", "set", "lo", "up")
            for a_ns, a_if, a_ip, b_if, b_ip in (
                    (self.uav, "u0", UAV_IP, "r1", RELAY_UAV_IP),
                    (self.cloud, "c0", CLOUD_IP, "r2", RELAY_CLOUD_IP)):
                tmp_a, tmp_b = f"cwa{self.suffix}{a_if}", f"cwb{self.suffix}{b_if}"
                _ip("link", "add", tmp_a, "type", "veth", "peer", "name", tmp_b)
                _ip("link", "set", tmp_a, "netns", a_ns, "name", a_if)
                _ip("link", "set", tmp_b, "netns", self.relay, "name", b_if)
                _ip("-n", a_ns, "addr", "add", f"{a_ip}/24", "dev", a_if)
                _ip("-n", self.relay, "addr", "add", f"{b_ip}/24", "dev", b_if)
                _ip("-n", a_ns, "link", "set", a_if, "up")
                _ip("-n", self.relay, "link", "set", b_if, "up")
        except BaseException:
            self.destroy()
            raise
        return self

    def destroy(self) -> None:
        for ns in (self.uav, self.relay, self.cloud):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)

    def __enter__(self) -> Topology:
        return self.create()

    def __exit__(self, *exc: object) -> None:
        self.destroy()


def fly_across(topo: Topology, sc_argv: list[str], timing: str, run_dir: Path,
               uav_extra: list[str] | None = None, timeout_s: float = 300.0) -> int:
    """Relay in its namespace (router on both links), Cloud and UAV in theirs; mutual TLS
    and the router's access control unless the flags say --insecure or --no-tls (the
    router's certificate then names both of its addresses)."""
    from cloudwing.deploy.launch.stack import endpoint, ensure_keys, secure_argv, spawn

    secure = secure_argv([*sc_argv, *(uav_extra or [])])
    if secure:
        ensure_keys(run_dir, hosts=(RELAY_UAV_IP, RELAY_CLOUD_IP))
    relay = spawn("relay", [*sc_argv, "--timing", timing,
                            "--listen", endpoint(RELAY_UAV_IP, PORT, secure),
                            "--listen", endpoint(RELAY_CLOUD_IP, PORT, secure)], run_dir,
                  netns=topo.relay)
    nodes = [relay]
    try:
        _wait_in(topo.uav, RELAY_UAV_IP, PORT)
        cloud = spawn("cloud", [*sc_argv, "--timing", timing, "--connect",
                                endpoint(RELAY_CLOUD_IP, PORT, secure)], run_dir,
                      netns=topo.cloud)
        nodes.append(cloud)
        uav = spawn("uav", [*sc_argv, "--timing", timing, "--connect",
                            endpoint(RELAY_UAV_IP, PORT, secure), *(uav_extra or [])], run_dir,
                    netns=topo.uav)
        nodes.append(uav)
        rc = uav.proc.wait(timeout_s)
        time.sleep(0.2)
        return rc
    finally:
        for n in reversed(nodes):
            n.stop()


def reachable(ns: str, host: str, port: int, timeout_s: float = 1.0) -> bool:
    """Can a TCP connection be opened from inside ``ns`` to host:port (anything answering)?"""
    code = (f"import socket,sys\ntry:\n socket.create_connection(('{host}',{port}),{timeout_s})"
            f"\nexcept ConnectionRefusedError: sys.exit(0)\nexcept OSError: sys.exit(1)\n")
    r = subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-c", code],
                       capture_output=True, timeout=timeout_s + 10)
    return r.returncode == 0


def _wait_in(ns: str, host: str, port: int, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    code = f"import socket; socket.create_connection(('{host}', {port}), 0.3).close()"
    while time.monotonic() < end:
        r = subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-c", code],
                           capture_output=True)
        if r.returncode == 0:
            return
        time.sleep(0.1)
    raise CloudwingError(f"relay not listening on {host}:{port} (seen from {ns})")


def main(argv: list[str] | None = None) -> int:
    from cloudwing.deploy.cli.parsers import add_scenario_args
    from cloudwing.deploy.launch.stack import print_flight_summary, scenario_argv

    ap = argparse.ArgumentParser(prog="python -m cloudwing.deploy.launch.netns",
                                 description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_scenario_args(ap)
    ap.add_argument("--timing", choices=("realtime", "lockstep"), default="lockstep")
    ap.add_argument("--out", default="runs/netns", help="run directory (default runs/netns)")
    args = ap.parse_args(argv)
    if os.geteuid() != 0:
        print("cloudwing.deploy.launch.netns: needs root to create network namespaces",
              file=sys.stderr)
        return 2
    run_dir = Path(args.out)
    with Topology(str(os.getpid() % 100000)) as topo:
        print(f"namespaces {topo.uav}, {topo.relay}, {topo.cloud}; cloud -> uav direct: "
              f"{'reachable (!)' if reachable(topo.cloud, UAV_IP, PORT) else 'unreachable'}")
        rc = fly_across(topo, scenario_argv(args), args.timing, run_dir)
    res = {}
    for name in ("uav", "cloud", "relay"):
        with contextlib.suppress(OSError, ValueError):
            res[name] = json.loads((run_dir / f"{name}.summary.json").read_text())
    if "uav" in res:
        print_flight_summary(res["uav"], res.get("cloud"), res.get("relay"))
    return rc


if __name__ == "__main__":
    sys.exit(main())
