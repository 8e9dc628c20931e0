"""Process launch: relay, Cloud and UAV as real OS processes; ``cloudwing demo``.

Every node runs the command a user would run (``cloudwing <node> ...``: the CLI's
``main(argv)``) in a process of its own and is stopped with SIGINT, so the demo and the
integration tests exercise the real commands.  The process is forked from the launcher's
fork server (:mod:`deploy.launch.zygote`: the nodes' imports paid once, not in every node)
or, where a fork cannot give what the node needs, exec'd as
``python -m cloudwing.deploy.cli.main <node> ...``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, TextIO

from cloudwing.common.errors import CloudwingError, ConfigError
from cloudwing.common.transport import STOP_ON_EOF, rt_priority_of

# below the kernels' ephemeral ranges (Linux 32768-60999, macOS and Windows 49152-65535)
PORT_RANGE = (20000, 32000)


# what a run directory of `demo` holds: one of them there means a run is already in it
RUN_FILES = ("scenario.json", "keys", "uav.mcap", "cloud.mcap", "relay.mcap",
             "uav.summary.json")


def free_port() -> int:
    """A free loopback port for a router to listen on, chosen at random outside the
    ephemeral range: a port the kernel hands out for ``bind(0)`` comes from the range it
    also takes outgoing connections' source ports from, so in the second or two before the
    router binds it, another flight's Zenoh client could connect from it (two test workers
    start a stack every few seconds)."""
    pick = random.SystemRandom()
    for _ in range(200):
        port = pick.randrange(*PORT_RANGE)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:           # taken (or lingering): another one
                continue
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:   # a crowded range
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(host: str, port: int, timeout_s: float = 15.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        with contextlib.suppress(OSError), socket.create_connection((host, port), timeout=0.2):
            return
        time.sleep(0.05)
    raise CloudwingError(f"nothing is listening on {host}:{port} after {timeout_s:g} s")


@dataclass
class Node:
    name: str
    proc: Any                     # subprocess.Popen, or zygote.ForkedProc (its interface)
    summary: Path
    log: Path | None
    _fh: TextIO | None = None
    _asked: bool = False          # ask_to_stop sent its SIGINT; stop waits on it

    def ask_to_stop(self) -> None:
        """EOF on its stdin (the first way to ask) and SIGINT, without waiting: a stack
        asks all its nodes at once, so their recordings are finished side by side
        (:meth:`stop` then waits)."""
        if self.proc.stdin is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()
        if self.proc.poll() is None and not self._asked:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGINT)
            self._asked = True

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGINT (unless :meth:`ask_to_stop` sent it), then SIGTERM, then SIGKILL: the node
        closes its session on the first."""
        self.ask_to_stop()
        sent = ["SIGINT"] if self._asked else []
        self._asked = False
        if self.proc.poll() is None:
            for sig, wait in ((None, timeout_s), (signal.SIGTERM, 3.0),
                              (signal.SIGKILL, 3.0)):
                if sig is not None:
                    with contextlib.suppress(ProcessLookupError):
                        self.proc.send_signal(sig)
                    sent.append(sig.name)
                try:
                    self.proc.wait(wait)
                    break
                except subprocess.TimeoutExpired:
                    if sig is None:                    # stuck: where? (the node's log)
                        with contextlib.suppress(ProcessLookupError):
                            self.proc.send_signal(signal.SIGUSR1)
                        time.sleep(1.0)
                    continue
        if self._fh is not None and len(sent) > 1:    # it did not stop when asked: say so
            self._fh.write(f"[launcher] {self.name} did not stop on SIGINT within "
                           f"{timeout_s:g} s; sent {', '.join(sent)}; exit status "
                           f"{self.proc.returncode}\n")
            self._fh.flush()
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        return int(self.proc.returncode if self.proc.returncode is not None else -9)

    def result(self) -> dict[str, Any] | None:
        try:
            return json.loads(self.summary.read_text())
        except (OSError, ValueError):
            return None


def ensure_keys(run_dir: Path, uav_id: str = "uav1", hosts: tuple[str, ...] = ()) -> Path:
    """The run's key directory (``run_dir/keys``: packet keys, certificates with ``hosts``
    in the router's, Zenoh configs), made fresh the first time it is asked."""
    from cloudwing.deploy.cli.security import make_key_dir

    d = run_dir / "keys"
    if not (d / "flight.toml").exists():
        make_key_dir(d, uav_id, hosts, keep_ca_key=False)   # issued, then forgotten
    return d


EXEC = (sys.executable, "-m", "cloudwing.deploy.cli.main")   # `cloudwing`, exec'd
NODE_COMMANDS = ("uav", "cloud", "relay")   # the flying nodes (keys, recordings, stop on EOF)


def secure_argv(argv: list[str]) -> bool:
    """Whether nodes started with these flags use TLS (the default)."""
    return not {"--insecure", "--no-tls"} & set(argv)


def endpoint(host: str, port: int, secure: bool) -> str:
    return f"{'tls' if secure else 'tcp'}/{host}:{port}"


def _uav_id_of(argv: list[str]) -> str:
    return argv[argv.index("--uav-id") + 1] if "--uav-id" in argv else "uav1"


def spawn(command: str, argv: list[str], run_dir: Path, *, name: str | None = None,
          log: bool = True, netns: str | None = None, env: dict[str, str] | None = None,
          cpus: set[int] | None = None, summary: bool = True) -> Node:
    """Start ``cloudwing <command> argv...`` (optionally inside a network namespace);
    ``name`` (default: the command) names its summary and log files in ``run_dir``.  A
    node given neither ``--keys`` nor ``--insecure`` gets the run's own keys (secure by
    default; :func:`ensure_keys`).  ``cpus``: the cores it may run on (set before it has
    started any thread, so Zenoh's inherit them).  ``summary``: pass ``--summary`` (a
    command without it, such as ``replay``: False)."""
    name = name or command
    run_dir.mkdir(parents=True, exist_ok=True)
    node = command in NODE_COMMANDS
    if node and not {"--keys", "--insecure", "--fleet"} & set(argv):
        argv = [*argv, "--keys", str(ensure_keys(run_dir, _uav_id_of(argv)))]
    summary_path = run_dir / f"{name}.summary.json"
    if node and not {"--out", "--mcap", "--no-record"} & set(argv):
        argv = [*argv, "--out", str(run_dir)]      # recordings go with the rest of the run
    args = [command, *argv, *(["--summary", str(summary_path)] if summary else [])]
    fh = (run_dir / f"{name}.log").open("w") if log else None
    node_env = {**os.environ, **(env or {})}
    if node:
        node_env[STOP_ON_EOF] = "1"                   # Node.stop closes stdin, then signals
    zygote = None if netns else _zygote(node_env)
    proc = None if zygote is None else _fork(zygote, args, node_env, fh, node, cpus)
    if proc is None:
        proc = subprocess.Popen(_exec_cmd(args, netns), stdin=subprocess.PIPE if node else None,
                                stdout=subprocess.DEVNULL, stderr=fh if fh else None,
                                env=node_env, start_new_session=True)
        if cpus:
            try:
                os.sched_setaffinity(proc.pid, cpus)
            except OSError:        # gone already, or not allowed: it runs anywhere
                pass
    return Node(name, proc, summary_path, run_dir / f"{name}.log" if log else None, fh)


_ZYGOTE: list[Any] = []            # the launcher's fork server, once started (or None)
_ZYGOTE_LOCK = threading.Lock()


def _zygote(env: dict[str, str]) -> Any:
    """The launcher's fork server if a node with ``env`` may be forked from it, started
    on first use; None: exec (``CLOUDWING_SPAWN=exec``, an environment the server's imports
    did not see, or a server that could not start, which is said once)."""
    from cloudwing.deploy.launch.zygote import SPAWN_ENV, Zygote, ZygoteError

    if env.get(SPAWN_ENV) == "exec":      # not even started
        return None
    with _ZYGOTE_LOCK:
        if not _ZYGOTE:
            # the kernels' module exports numba's cache directory on import: settle it here
            # first, or the server would see another environment than every later node
            import cloudwing.common.kernels  # noqa: F401

            try:
                _ZYGOTE.append(Zygote())
            except (ZygoteError, OSError) as exc:
                print(f"[launcher] no fork server ({exc}); starting each node with "
                      f"python -m", file=sys.stderr)
                _ZYGOTE.append(None)
        z = _ZYGOTE[0]
    return z if z is not None and z.fits(env) else None


def _exec_cmd(args: list[str], netns: str | None) -> list[str]:
    cmd = [*EXEC, *args]
    return ["ip", "netns", "exec", netns, *cmd] if netns else cmd


def run_command(args: list[str], timeout_s: float = 60.0, *, env: dict[str, str] | None = None,
                cwd: str | Path | None = None,
                netns: str | None = None) -> subprocess.CompletedProcess:
    """``cloudwing args...`` to its end, its output captured as text: forked by the fork
    server where it may be (as :func:`spawn`), else exec'd (``netns``: inside it)."""
    full = {**os.environ, **(env or {})}
    z = None if netns else _zygote(full)
    if z is not None:
        from cloudwing.deploy.launch.zygote import ZygoteError

        with contextlib.suppress(ZygoteError):
            return z.run(args, full, timeout_s, cwd=None if cwd is None else str(cwd))
    return subprocess.run(_exec_cmd(args, netns), capture_output=True, text=True,
                          timeout=timeout_s, env=full, cwd=cwd)


def _fork(zygote: Any, args: list[str], env: dict[str, str], fh: TextIO | None,
          node: bool, cpus: set[int] | None) -> Any:
    """``cloudwing args...`` forked by the server (None if it has gone), with the fds an
    exec'd node gets: a pipe for a flying node's stdin (else the launcher's), /dev/null
    for stdout, the log (else the launcher's stderr)."""
    from cloudwing.deploy.launch.zygote import ZygoteError

    rd, wr = os.pipe() if node else (0, -1)
    devnull = os.open(os.devnull, os.O_RDWR)
    try:
        writer = os.fdopen(wr, "wb") if node else None
        if fh is not None:
            fh.flush()
        try:
            return zygote.spawn(args, env, stdin=rd, stdout=devnull,
                                stderr=fh.fileno() if fh is not None else 2,
                                stdin_writer=writer, cpus=cpus)
        except ZygoteError:            # it has gone since: exec this one
            if writer is not None:
                writer.close()
            return None
    finally:
        os.close(devnull)
        if node:
            os.close(rd)


@dataclass
class Stack:
    """Relay + Cloud + UAV processes of one flight."""
    run_dir: Path
    relay: Node | None = None
    cloud: Node | None = None
    uav: Node | None = None
    extra: list[Node] = field(default_factory=list)
    uav_argv: list[str] = field(default_factory=list)   # start_stack's, for start_uav
    uav_log: bool = True

    def start_uav(self) -> Node:
        """The UAV of ``start_stack(..., start_uav=False)``, with the flags it would have
        had (a test starts it once something else is ready)."""
        self.uav = spawn("uav", self.uav_argv, self.run_dir, log=self.uav_log)
        return self.uav

    def the_uav(self) -> Node:
        if self.uav is None:
            raise CloudwingError("this stack was started without a UAV node")
        return self.uav

    def stop(self, together: bool = True) -> None:
        """Every node asked at once, then each waited for (and pressed if it does not
        stop): their writers finish the recordings side by side, not one after another
        (``together=False``: in turn, as before; bench/bench_stop.py compares them)."""
        nodes = [n for n in (self.uav, self.cloud, *self.extra, self.relay) if n is not None]
        for n in nodes if together else ():
            n.ask_to_stop()
        for n in nodes:
            n.stop()


def scenario_argv(args: argparse.Namespace) -> list[str]:
    """The scenario flags of a parsed command line, to pass on to the nodes."""
    out = ["--scenario", args.scenario]
    for flag in ("controller", "loss_rate", "sensor_loss_rate", "actuator_loss_rate",
                 "ack_loss_rate", "profile", "seed", "duration_s"):
        v = getattr(args, flag, None)
        if v is not None:
            out += ["--" + flag.replace("_", "-"), str(v)]
    for item in getattr(args, "set", []) or []:
        out += ["--set", item]
    return out


def invoked_as() -> str:
    """How the user ran ``cloudwing``, for the next commands a launcher suggests:
    ``.venv/bin/cloudwing`` after ``make demo`` (the venv is not on PATH), ``cloudwing``
    when it came from PATH or ``python -m``."""
    exe = Path(sys.argv[0]) if sys.argv and sys.argv[0] else Path("cloudwing")
    if exe.name != "cloudwing" or str(exe.parent) in ("", "."):
        return "cloudwing"
    import shutil

    found = shutil.which("cloudwing")
    if found and Path(found).resolve() == exe.resolve():
        return "cloudwing"
    return str(exe)


def rt_priority_argv(args: argparse.Namespace) -> list[str]:
    """A launcher's --rt-priority, for each of its nodes (checked before any starts)."""
    n = rt_priority_of(args)
    return ["--rt-priority", str(n)] if n else []


def start_stack(sc_argv: list[str], timing: str, port: int, run_dir: Path, *,
                uav_extra: list[str] | None = None, cloud_extra: list[str] | None = None,
                relay_extra: list[str] | None = None, start_uav: bool = True,
                uav_log: bool = True) -> Stack:
    """Relay (router on 127.0.0.1:port), then Cloud, then UAV, each a real process; the
    links are mutual TLS unless the flags say --insecure or --no-tls."""
    from cloudwing.deploy.warm import ensure_warm

    ensure_warm()                     # once, not in each node
    ep = endpoint("127.0.0.1", port, secure_argv(
        [*sc_argv, *(uav_extra or []), *(cloud_extra or []), *(relay_extra or [])]))
    st = Stack(run_dir, uav_argv=[*sc_argv, "--timing", timing, "--connect", ep,
                                  *(uav_extra or [])], uav_log=uav_log)
    try:
        st.relay = spawn("relay", [*sc_argv, "--timing", timing, "--listen", ep,
                                   *(relay_extra or [])], run_dir)
        try:
            wait_port("127.0.0.1", port)
        except CloudwingError:
            log = st.relay.log.read_text()[-1500:] if st.relay.log else ""
            raise CloudwingError(f"the relay did not start listening on {ep}"
                                 + (f": {log.strip()}" if log.strip() else "")) from None
        st.cloud = spawn("cloud", [*sc_argv, "--timing", timing, "--connect", ep,
                                   *(cloud_extra or [])], run_dir)
        if start_uav:
            st.start_uav()
    except BaseException:
        st.stop()
        raise
    return st


def fly_stack(sc_argv: list[str], timing: str, run_dir: Path, *, timeout_s: float = 900.0,
              **extras: Any) -> tuple[Stack, int]:
    """Start relay, Cloud and UAV, wait for the UAV's flight, stop the others (SIGINT)."""
    st = start_stack(sc_argv, timing, free_port(), run_dir, **extras)
    try:
        rc = st.the_uav().proc.wait(timeout_s)
    finally:
        time.sleep(0.2)
        st.stop()
    return st, rc


def _buckets(counts: dict[str, int]) -> str:
    """``{'used': 500, 'total': 500}`` as ``used 500, total 500``."""
    return ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in counts.items()) or "none"


def _fmt(v: Any, spec: str = ".3f", unit: str = "") -> str:
    return "n/a" if v is None else f"{v:{spec}}{unit}"


def run_demo(args: argparse.Namespace) -> int:
    from cloudwing.deploy.cli.scenario_args import scenario_from_args
    from cloudwing.deploy.runs.rundir import compression_argv

    sc = scenario_from_args(args)                  # refuse bad input before starting anything
    if all(getattr(args, f) is None for f in ("loss_rate", "sensor_loss_rate",
                                              "actuator_loss_rate", "profile")) \
            and not sc.network.profile:            # (a scenario's own profile is its network)
        args.loss_rate = 0.3                       # the demo's default network
        sc = scenario_from_args(args)
    rt_argv = rt_priority_argv(args)
    run_dir = Path(args.out) if args.out else Path("runs") / datetime.now().strftime(
        "%Y%m%d-%H%M%S")
    held = [n for n in RUN_FILES if (run_dir / n).exists()]
    if held:                        # its keys, scenario and time origin would mix with ours
        raise ConfigError(f"--out {run_dir}", "", f"holds a run already ({', '.join(held)}): "
                          "give another directory, or remove this one")
    port = args.port or free_port()
    print(f"cloudwing demo: relay, Cloud and UAV as three processes on 127.0.0.1:{port}, "
          f"{args.timing}, '{sc.name}' with {sc.controller}, {sc.flight.duration_s:g} s, "
          f"network '{_network_name(sc)}'; logs in {run_dir}/", flush=True)
    sc_argv = scenario_argv(args) + (["--insecure"] if args.insecure else []) \
        + compression_argv(args) + rt_argv
    if not args.insecure:
        print(f"  fresh keys and certificates of this flight in {ensure_keys(run_dir)}/: "
              "every packet signed, every link mutual TLS with the router's access control "
              "(--insecure to fly without either)", flush=True)
    live: dict[str, list[str]] = {"uav_extra": [], "cloud_extra": []}
    if args.live_view:
        from cloudwing.common.live import parse_endpoint

        host, lport = parse_endpoint(args.live_view)
        live = {"uav_extra": ["--live-view", f"{host}:{lport}"],
                "cloud_extra": ["--live-view", f"{host}:{lport + 1}"]}
        print(f"  live view: the UAV on ws://{host}:{lport}, the Cloud on "
              f"ws://{host}:{lport + 1} (Foxglove > Open connection > Foxglove WebSocket; "
              "layout deploy/foxglove/cloudwing.json)", flush=True)
    st = start_stack(sc_argv, args.timing, port, run_dir, uav_log=False, **live)
    try:
        rc = st.the_uav().proc.wait()
    except KeyboardInterrupt:
        print("interrupted: stopping the three processes", file=sys.stderr)
        rc = 130
    finally:
        time.sleep(0.3)
        st.stop()
    uav, cloud, relay = (n.result() if n else None for n in (st.uav, st.cloud, st.relay))
    if uav is None:
        raise CloudwingError(f"the UAV node failed (exit {rc}); see {run_dir}/")
    print_flight_summary(uav, cloud, relay)
    from cloudwing.deploy.runs.flightlog import load
    from cloudwing.deploy.runs.plots import plots
    from cloudwing.deploy.runs.report import ticks_of

    log = load(run_dir)
    files = plots(log, run_dir / "report", ticks_of(log))
    print(f"\nrecorded to {run_dir}/ (uav.mcap, cloud.mcap, relay.mcap, scenario.json, "
          f"profile.json); plots:")
    for f in files:
        print(f"  {f}")
    me = invoked_as()
    print(f"more: {me} report {run_dir}   |   {me} replay --rerun-cloud {run_dir}")
    return 0 if rc == 0 else rc


def _network_name(sc: Any) -> str:
    from cloudwing.netem.profile import scenario_profile

    return scenario_profile(sc).name


def print_flight_summary(uav: dict[str, Any], cloud: dict[str, Any] | None,
                         relay: dict[str, Any] | None) -> None:
    from cloudwing.common.metrics import rmse_note

    print("\nflight summary")
    print(f"  altitude RMSE                 {_fmt(uav.get('rmse_altitude_m'), '.2f', ' m')}"
          f"{rmse_note(uav)}")
    print(f"  stable                        {uav.get('stable')} {uav.get('unstable_reason', '')}")
    if cloud:
        print(f"  sensor drops (at the Cloud)   {_fmt(cloud.get('sensor_drop_rate'), '.1%')}, "
              f"longest run {cloud.get('max_consecutive_drops_sensor')}")
    print(f"  control drops (at the UAV)    {_fmt(uav.get('actuator_drop_rate'), '.1%')}, "
          f"longest run {uav.get('max_consecutive_drops_actuator')}")
    counts = (relay or {}).get("counts", {})

    def lost(ch: str) -> int:             # what the relay itself kept from arriving
        c = counts.get(ch, {})
        return c.get("dropped", 0) + c.get("corrupted", 0)
    lost_c, lost_s = lost("control"), lost("sensor")
    if uav.get("timing") == "lockstep":      # no deadlines: the relay's notices resolve ticks
        print(f"  control lost by the relay     {lost_c} of {uav.get('ticks')} ticks; stalls "
              f"{uav.get('stalls')} (UAV), {(cloud or {}).get('stalls')} (Cloud)")
    else:
        missed = uav.get("deadline_misses") or 0
        late = f", of which {max(missed - lost_c, 0)} late (the rest lost by the relay)" \
            if relay else ""
        print(f"  control not in time (UAV)     {missed} of {uav.get('ticks')} ticks{late}; "
              f"loop overruns {uav.get('overruns')}")
        if cloud:
            s_missed = cloud.get("sensor_deadline_misses") or 0
            s_late = f", of which {max(s_missed - lost_s, 0)} late" if relay else ""
            print(f"  sensors not in time (Cloud)   {s_missed}{s_late}")
    rc = uav.get("received_control", {})
    print(f"  control packets at the UAV    {_buckets(rc)}")
    if uav.get("safe_mode_ticks"):
        print(f"  safe mode (onboard hold)      {uav['safe_mode_ticks']} of {uav.get('ticks')} "
              "ticks")
    if not rc.get("total") and uav.get("ticks"):
        print("  note: no control packet reached the UAV: the Cloud never commanded this "
              "flight, which the UAV flew on its onboard safe mode (see cloud.log)")
    print(f"  sensor->actuator latency      (when P(k) came in time; includes the Cloud's wait "
          "for a lost y(k))\n                                p50 "
          f"{_fmt(uav.get('latency_sensor_to_actuator_us_p50'), '.0f', ' us')}, p99 "
          f"{_fmt(uav.get('latency_sensor_to_actuator_us_p99'), '.0f', ' us')}")
    if cloud and cloud.get("cloud_step_us_p50") is not None:
        print(f"  Cloud step                    p50 {cloud['cloud_step_us_p50']:.0f} us, "
              f"p99 {cloud['cloud_step_us_p99']:.0f} us")
    if relay:
        for ch, c in relay.get("counts", {}).items():
            print(f"  relay {ch:<8}                {_buckets(c)}")
