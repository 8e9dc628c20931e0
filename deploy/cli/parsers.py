"""Argument parsers of every subcommand; each names its handler, imported only when it runs."""

from __future__ import annotations

import argparse
import importlib
import os
from collections.abc import Callable

from cloudwing.common.scenario import CONTROLLERS, FlightSettings
from cloudwing.deploy.cli.security import add_security_args

Handler = Callable[[argparse.Namespace], int]
SubAdder = Callable[[argparse._SubParsersAction], None]
SUBCOMMANDS: list[SubAdder] = []


def register(fn: SubAdder) -> SubAdder:
    SUBCOMMANDS.append(fn)
    return fn


def _wait_s(text: str) -> float:
    """A wait in seconds: a number >= 0, or ``inf``."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of seconds or inf, got "
                                         f"{text!r}") from None
    if not v >= 0:                           # NaN too
        raise argparse.ArgumentTypeError(f"must be >= 0 (or inf), got {text!r}")
    return v


def _lazy(module: str, func: str = "run") -> Handler:
    """A handler that imports its module only when the subcommand runs."""
    def call(args: argparse.Namespace) -> int:
        return int(getattr(importlib.import_module(module), func)(args) or 0)
    return call




@register
def _warm(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("warm", help="compile the flight kernels once, before the nodes start",
                       description="Compile every numba kernel into the cache, so that a node "
                       "started by hand loads its kernels at once instead of compiling them for "
                       "a minute or two while its peers wait (demo, fleet and the tests do this "
                       "themselves). Nothing to do when the cache is warm.")
    p.add_argument("--force", action="store_true", help="fly the warm-up flights even if the "
                   "cache is warm, and name any kernel they did not compile (exit 1)")
    p.set_defaults(handler=_lazy("cloudwing.deploy.warm"))


@register
def _trim(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("trim", help="solve the steady trim and print the linear models",
                       description="Solve the steady wings-level trim of the airframe, "
                       "linearise about it and discretise with zero-order hold at Ts.")
    f = FlightSettings()          # the defaults of every scenario: one source
    p.add_argument("--airspeed-mps", type=float, default=f.airspeed_mps,
                   help=f"true airspeed (default {f.airspeed_mps:g})")
    p.add_argument("--altitude-m", type=float, default=f.trim_altitude_m,
                   help=f"altitude (default {f.trim_altitude_m:g})")
    p.add_argument("--gamma-rad", type=float, default=f.gamma_rad,
                   help=f"flight-path angle (default {f.gamma_rad:g})")
    p.add_argument("--ts-s", type=float, default=f.Ts_s, help=f"sample time (default {f.Ts_s:g})")
    p.add_argument("--altitude-form", choices=("paper", "full"), default="paper",
                   help="altitude row: the paper's z_dot = -Va*theta (default) or full kinematics")
    p.add_argument("--airframe", default=None, help="airframe TOML (default: UltraStick-25e)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=_lazy("cloudwing.deploy.cli.trim"))


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    """Flags every flying command shares (they override the scenario file)."""
    p.add_argument("--scenario", default="paper",
                   help="packaged scenario name or TOML path (default: paper)")
    p.add_argument("--controller", choices=CONTROLLERS, default=None,
                   help="Cloud controller (default: the scenario's, mpc in paper)")
    p.add_argument("--loss-rate", type=float, default=None, metavar="P",
                   help="Bernoulli loss on both the sensor and the actuator channel, in "
                   "[0, 1] (default: the scenario's, 0 in paper; 0.3 in `demo`)")
    for flag, what, default in (("sensor", "sensor packets", ": the scenario's, 0 in paper"),
                                ("actuator", "control packets", ": the scenario's, 0 in paper"),
                                ("ack", "ACKs", " 0: the paper's ACKs are lossless")):
        p.add_argument(f"--{flag}-loss-rate", type=float, default=None, metavar="P",
                       help=f"Bernoulli loss of {what}, in [0, 1] (default{default})")
    p.add_argument("--profile", default=None,
                   help="netem loss profile (packaged name or TOML path); overrides rates")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of every random decision, >= 0 (default: the scenario's, 0)")
    p.add_argument("--duration-s", type=float, default=None,
                   help="flight length in seconds, up to 86400 (default: the scenario's, "
                   "60 in paper)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override any scenario key, e.g. --set mpc.Nc=5 (TOML value syntax)")


@register
def _sim(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="fly a scenario in one process (fast, for experiments)",
                       description="Fly a scenario with the in-process loop: the same UAV "
                       "front-end and Cloud as the distributed nodes, an in-memory network.")
    add_scenario_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object of metrics")
    p.add_argument("--mcap", default=None, metavar="FILE", help="record the flight to MCAP")
    _compression_arg(p)
    p.add_argument("--trajectory", default=None, metavar="FILE.npz",
                   help="save every per-tick signal to a NumPy .npz file")
    p.set_defaults(handler=_lazy("cloudwing.deploy.cli.sim"))


def _compression_arg(p: argparse._ActionsContainer) -> None:
    """The recordings' chunk compression, one of the writer's own."""
    from cloudwing.common.recorder import COMPRESSION, COMPRESSIONS

    p.add_argument("--compression", choices=COMPRESSIONS, default=None,
                   help=f"MCAP chunk compression (default {COMPRESSION}; lz4 is cheaper to "
                   "write, zstd's files are about 23 %% smaller)")


def _node_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--timing", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime: wall-clock Ts, late = lost (default); lockstep: virtual "
                   "time, as fast as the processes allow, identical to `cloudwing sim`")
    p.add_argument("--summary", default=None, metavar="FILE.json",
                   help="also write the node's end-of-run summary here")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    g = p.add_argument_group("recording")
    g.add_argument("--out", default=None, metavar="DIR",
                   help="run directory for <node>.mcap, scenario.json, profile.json "
                   "(default runs/<timestamp>)")
    g.add_argument("--mcap", default=None, metavar="FILE", help="record to this file instead")
    g.add_argument("--no-record", action="store_true", help="do not record")
    _compression_arg(g)
    g.add_argument("--live-view", default=None, metavar="[HOST:]PORT",
                   help="serve the node's recorded channels live to Foxglove on this port "
                   "(host default 127.0.0.1; README, 'Watching a flight live')")


@register
def _uav(sub: argparse._SubParsersAction) -> None:
    from cloudwing.common.transport import add_zenoh_args

    p = sub.add_parser("uav", help="run the UAV front-end node (plant, sensors, Ba)",
                       description="The UAV front-end as its own process: clock-driven "
                       "sensors, actuator buffer Ba, plant; talks to the Cloud via the relay.")
    add_scenario_args(p)
    _node_common(p)
    add_zenoh_args(p)
    p.add_argument("--trajectory", default=None, metavar="FILE.npz",
                   help="save the plant state of every tick")
    p.add_argument("--actuation-deadline", type=float, default=0.6, metavar="FRACTION",
                   help="real time: Ba plays if P(k) has not come this fraction of Ts after "
                   "the sample (default 0.6)")
    p.add_argument("--stall-timeout-s", type=float, default=2.0,
                   help="lockstep: treat a tick's packet as lost after this (faults only)")
    p.add_argument("--wait-for-peers-s", type=_wait_s, default=30.0, metavar="S",
                   help="wait this long for the relay and Cloud before the first tick, "
                   "saying every 5 s which is missing; 'inf' waits until they come (a UAV "
                   "started before its Cloud on another host). Then real time flies on "
                   "Ba and safe mode, lockstep stops (default 30)")
    p.add_argument("--progress-file", default=None, metavar="FILE",
                   help="write the flight seconds flown to FILE about once a second (for "
                   "a launcher; `fleet` reads them for its progress line, as its UAV "
                   "processes run --quiet)")
    add_security_args(p)
    _fleet_args(p, "emulate")
    p.set_defaults(handler=_lazy("cloudwing.deploy.cli.nodes", "run_uav"))


@register
def _cloud(sub: argparse._SubParsersAction) -> None:
    from cloudwing.common.transport import add_zenoh_args

    p = sub.add_parser("cloud", help="run the Cloud node (KFLN, PID, MPC, Bc), or change one",
                       description="The Cloud's control stack as its own process, "
                       "event-driven by the sensor packets the relay delivers. `cloudwing "
                       "cloud set --set mpc.Nc=5 [--at-tick K]` changes a flying Cloud: the "
                       "MPC's horizon and weights and the outer PIDs, switched at a tick "
                       "boundary, signed with the operator key, recorded (/cloud/reconfig).")
    p.add_argument("action", nargs="?", choices=("run", "set"), default="run")
    add_scenario_args(p)
    _node_common(p)
    add_zenoh_args(p)
    p.add_argument("--max-ticks", type=int, default=None,
                   help="stop after this many ticks (default: until SIGINT/SIGTERM)")
    p.add_argument("--stall-timeout-s", type=float, default=2.0,
                   help="lockstep: treat a tick's packet as lost after this (faults only; "
                   "default 2)")
    add_security_args(p)
    p.add_argument("--standby", action="store_true",
                   help="a hot standby: follow the same sensor packets and ACKs without "
                   "publishing, and take over (with a higher epoch: 1 after 0) when the "
                   "primary Cloud's token goes")
    p.add_argument("--at-tick", type=int, default=None, metavar="K",
                   help="cloud set: switch at this tick (default: the next tick boundary; "
                   "give it when a hot standby must switch in step)")
    p.add_argument("--epoch", type=int, default=0,
                   help="the epoch this Cloud commands with (a standby: the primary's); the "
                   "UAV follows the highest it has seen (default 0)")
    _fleet_args(p, "serve")
    p.add_argument("--shards", type=int, default=None, metavar="S",
                   help="with --fleet: the fleet is served by S shard processes; each UAV's "
                   "primary and hot standby are the first two by rendezvous hashing")
    p.add_argument("--shard", type=int, default=None, metavar="I",
                   help="with --shards: this process is shard I (1..S)")
    p.add_argument("--join", action="store_true",
                   help="with --shards S --shard I: join a flying fleet as its S-th shard; "
                   "the UAVs this shard ranks first or second are handed over by their "
                   "Clouds at a tick boundary, with their exact state (README, 'Adding a "
                   "shard in flight')")
    p.set_defaults(handler=_lazy("cloudwing.deploy.cli.nodes", "run_cloud"))


def _fleet_args(p: argparse.ArgumentParser, verb: str) -> None:
    g = p.add_argument_group("fleet")
    g.add_argument("--fleet", default=None, metavar="DIR",
                   help=f"{verb} every UAV of this fleet key directory (`cloudwing keys "
                   "--fleet N`) in one process; UAV i (from 0) has seed --seed + i; "
                   "recordings go to --out/<id>/ (uav: --trajectory is then a directory)")
    g.add_argument("--uavs", default=None, metavar="ID,ID,...",
                   help="with --fleet: only these UAVs of it")
    g.add_argument("--batch", action="store_true",
                   help="with --fleet: publish without Zenoh's express flag, so what is "
                   "queued leaves in batches (less CPU per packet, a little more latency)")
    other = {"serve": "the relay", "emulate": "the relay (--trunk-uavs)",
             "relay for": "the Clouds"}[verb]
    g.add_argument("--trunk", action="store_true",
                   help=f"with --fleet: the packets between this process and {other} go "
                   "in one message per burst each way (common/trunk.py), not one per packet "
                   "on each UAV's keys; both ends must agree")
    if verb == "relay for":
        g.add_argument("--trunk-uavs", action="store_true",
                       help="with --fleet: the same with the UAV emulators (`uav --fleet "
                       "--trunk`); a UAV on its own keys then gets no control packets")


@register
def _relay(sub: argparse._SubParsersAction) -> None:
    from cloudwing.common.transport import DEFAULT_PORT, add_zenoh_args

    p = sub.add_parser("relay", help="run the loss-injecting relay, or change its profile",
                       description="`cloudwing relay` forwards every packet between UAV and "
                       "Cloud through a loss profile (and is the Zenoh router by default). "
                       "`cloudwing relay set --profile F` changes the profile of a running "
                       "relay; `cloudwing relay status` prints its counters.")
    p.add_argument("action", nargs="?", choices=("run", "set", "status"), default="run")
    add_scenario_args(p)
    _node_common(p)
    add_zenoh_args(p, default_mode="router", default_listen=f"tcp/127.0.0.1:{DEFAULT_PORT}",
                   default_connect=None)
    add_security_args(p)
    p.add_argument("--acl-uav", action="append", default=None, metavar="ID",
                   help="as the router, also admit the nodes of this UAV (repeatable; a router "
                   "shared by several flights of one CA, see `keys --ca-from`); default: "
                   "--uav-id only")
    _fleet_args(p, "relay for")
    p.set_defaults(handler=_lazy("cloudwing.deploy.cli.nodes", "run_relay"))


@register
def _keys(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("keys", help="make the keys and certificates of one flight",
                       description="Write a fresh key directory for one flight: flight.toml "
                       "(UAV id, random flight id), the packet keys link.key (UAV and Cloud), "
                       "hop.key, relay.key (the relay's notices and replies), operator.key "
                       "(the relay's control endpoint); tls/ with a CA and one certificate "
                       "per node (uav.<id>, cloud.<id>, relay, operator, router); zenoh/ with "
                       "matching router (TLS + access control) and client configs. Every "
                       "node of the flight takes --keys DIR. With --for ROLE --from DIR: copy "
                       "only what one node needs, for another host.")
    p.add_argument("--out", required=True, metavar="DIR", help="directory to write")
    p.add_argument("--uav-id", default="uav1", help="the UAV these keys fly (default uav1)")
    p.add_argument("--host", action="append", default=None, metavar="NAME_OR_IP",
                   help="an address clients dial to reach the router, put in its certificate "
                   "(repeatable; localhost and 127.0.0.1 are always in)")
    p.add_argument("--valid-days", type=float, default=365.0,
                   help="certificate lifetime in days, (0, 36500] (default 365)")
    p.add_argument("--ca-from", default=None, metavar="DIR",
                   help="issue the certificates from this key directory's CA instead of a "
                   "new one: another UAV on a router shared with that flight (relay "
                   "--acl-uav ID)")
    p.add_argument("--for", dest="for_role", choices=("uav", "cloud", "relay", "operator"),
                   default=None, help="copy one node's share of --from DIR into --out")
    p.add_argument("--from", dest="source", default=None, metavar="DIR",
                   help="with --for: the flight's key directory")
    p.add_argument("--force", action="store_true", help="replace keys already in DIR")
    p.add_argument("--fleet", type=int, default=None, metavar="N",
                   help="the keys of a fleet of N UAVs (uav1 .. uavN): one flight's "
                   "directory per UAV under one CA, and the fleet-wide certificates of its "
                   "Cloud shards, relay and emulator (see deploy/cli/fleet_keys.py)")
    p.set_defaults(handler=_lazy("cloudwing.deploy.cli.fleet_keys", "run_keys"))


@register
def _fleet(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fleet", help="relay + one Cloud process + N UAV processes: a fleet",
                       description="Fly a fleet on this host: one relay and one Cloud process "
                       "serve N UAV processes (uav1 .. uavN, UAV i with seed --seed + i), with "
                       "fresh fleet keys; prints a per-UAV table and writes fleet.json and "
                       "fleet.csv. In lockstep every UAV's flight is bit for bit `cloudwing "
                       "sim` with its seed.")
    add_scenario_args(p)
    p.add_argument("--uavs", type=int, default=3, help="fleet size (default 3)")
    p.add_argument("--uav-procs", type=int, default=None, metavar="P",
                   help="UAV processes: P = --uavs is one per UAV, fewer are emulators of "
                   "many UAVs each (default: one per UAV up to 8 UAVs, else 1)")
    p.add_argument("--standby", action="store_true",
                   help="also run a hot-standby Cloud process that takes over (with a "
                   "higher epoch) if the primary dies")
    p.add_argument("--shards", type=int, default=None, metavar="S",
                   help="S Cloud shard processes instead of one: each UAV's primary and hot "
                   "standby are two of them, by rendezvous hashing")
    p.add_argument("--add-shard-after-s", type=float, default=None, metavar="T",
                   help="with --shards S: start shard S+1 T wall-clock seconds after the "
                   "UAVs, joining the flying fleet (`cloud --join`): the UAVs it ranks "
                   "first or second are handed over to it at a tick boundary")
    p.add_argument("--emulate", action="store_true",
                   help="run the UAVs in emulator processes (`uav --fleet`) even when there "
                   "are as many processes as UAVs")
    p.add_argument("--pin-cores", action="store_true",
                   help="run the Cloud processes on one half of this host's cores and the "
                   "relay and UAVs on the other (docs/scaling.md)")
    p.add_argument("--timing", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime: wall-clock Ts (default); lockstep: virtual time")
    p.add_argument("--port", type=int, default=0, help="relay port (default: a free one)")
    p.add_argument("--out", default=None, help="run directory (default runs/<timestamp>)")
    p.add_argument("--no-record", action="store_true", help="no MCAP recordings")
    _compression_arg(p)
    _rt_priority_arg(p)
    p.add_argument("--express", action="store_true",
                   help="the fleet processes publish with Zenoh's express flag (default: "
                   "batched, less CPU per packet)")
    p.add_argument("--no-trunk", action="store_true",
                   help="the relay and the Clouds exchange one Zenoh message per packet "
                   "on each UAV's keys (default: one per burst, in trunks; docs/scaling.md)")
    p.add_argument("--timeout-s", type=float, default=1800.0,
                   help="give up if the fleet has not landed after this (default 1800)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--insecure", action="store_true",
                   help="fly without authentication or TLS")
    g.add_argument("--no-tls", action="store_true",
                   help="signed packets over plain TCP (no TLS, no access control)")
    p.set_defaults(handler=_lazy("cloudwing.deploy.launch.fleet", "run_fleet"))


def _rt_priority_arg(p: argparse.ArgumentParser) -> None:
    from cloudwing.common.transport import RT_PRIORITY_MAX

    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="run every node process in SCHED_FIFO at priority N (1-"
                   f"{RT_PRIORITY_MAX}; Linux, root or CAP_SYS_NICE): a lockstep flight ran "
                   "1.27x faster here; default 0, normal scheduling")


@register
def _demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="relay + Cloud + UAV as three processes, flying in real time",
                       description="Start the relay, the Cloud and the UAV as three real "
                       "processes on loopback, fly the scenario in real time under a loss "
                       "profile, print a summary and stop everything.")
    add_scenario_args(p)
    p.add_argument("--timing", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime: wall-clock Ts (default); lockstep: virtual time, as fast "
                   "as the processes allow, identical to `cloudwing sim`")
    p.add_argument("--port", type=int, default=0, help="relay port (default: a free one)")
    p.add_argument("--insecure", action="store_true",
                   help="fly without authentication or TLS (default: fresh keys and "
                   "certificates in the run directory)")
    p.add_argument("--out", default=None, help="run directory (default runs/<timestamp>)")
    _compression_arg(p)
    _rt_priority_arg(p)
    p.add_argument("--live-view", default=None, metavar="[HOST:]PORT",
                   help="watch it live in Foxglove: the UAV's channels on PORT, the Cloud's "
                   "on PORT+1 (e.g. 8765; README, 'Watching a flight live')")
    p.set_defaults(handler=_lazy("cloudwing.deploy.launch.stack", "run_demo"))


@register
def _report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="metrics and plots of a recorded flight",
                       description="Merge the MCAP files of a run (or read one file) and "
                       "compute RMSE, drop rates, consecutive drops (N_cpd, eq. 10) and the "
                       "buffer length they imply, deadline misses and latencies; write PNG "
                       "plots.")
    p.add_argument("target", metavar="RUN_OR_FILE", help="run directory or .mcap file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="plot directory (default: <run>/report)")
    p.add_argument("--no-plots", action="store_true")
    p.set_defaults(handler=_lazy("cloudwing.deploy.runs.report"))


@register
def _replay(sub: argparse._SubParsersAction) -> None:
    from cloudwing.common.transport import add_zenoh_args

    p = sub.add_parser("replay", help="republish a recorded flight on Zenoh, or re-run its Cloud",
                       description="Republish the recorded packets with their original "
                       "timing (scaled by --speed); or, with --rerun-cloud, feed the recorded "
                       "sensor packets and ACKs to a fresh Cloud and compare its control "
                       "sequences with the recorded ones (exit 1 when they differ).")
    p.add_argument("target", metavar="RUN_OR_FILE", help="run directory or .mcap file")
    p.add_argument("--speed", type=float, default=1.0, help="time scale (default 1)")
    p.add_argument("--topics", nargs="+", default=None, metavar="TOPIC",
                   help="packet channels to replay (default: what the nodes and relay sent)")
    p.add_argument("--rerun-cloud", action="store_true")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="with --rerun-cloud: change the controller, e.g. --set mpc.qy_theta=0.1")
    p.add_argument("--json", action="store_true")
    add_zenoh_args(p, rt_priority=False)
    g = p.add_argument_group("security (republishing)")
    g.add_argument("--keys", default=os.environ.get("CLOUDWING_KEYS"), metavar="DIR",
                   help="the flight's key directory: one TLS session per node replayed, "
                   "with that node's certificate (default: $CLOUDWING_KEYS)")
    g.add_argument("--insecure", "--no-tls", dest="insecure", action="store_true",
                   help="publish into a plain TCP router")
    p.set_defaults(uav_id=None, no_tls=False)
    p.set_defaults(handler=_lazy("cloudwing.deploy.runs.replay"))


@register
def _recover(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("recover", help="finish the recording of a writer that was killed",
                       description="While a flight runs, each node's writer files its node's "
                       "bytes as they came (a stream file) and makes the recording's "
                       "channels when the flight ends. A stream file left by a writer that "
                       "did not get there (killed, or the machine went down) is read by "
                       "`report` and `replay` as it is; this makes the finished file of it, "
                       "up to its last complete chunk, for Foxglove and other viewers.")
    p.add_argument("target", metavar="RUN_OR_FILE",
                   help="a stream file, or a run directory (every unfinished .mcap in it)")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="write the finished file here (default: in place of the stream file)")
    p.set_defaults(handler=_lazy("cloudwing.deploy.runs.recover"))


@register
def _campaign(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("campaign", help="the paper's figures and more, as flight campaigns",
                       description="Run a campaign of flights in parallel (resumable) and write "
                       "CSV/JSON of every flight, PNG figures and a Markdown summary into "
                       "OUT/NAME/. `all` runs every campaign and regenerates docs/results.md.")
    p.add_argument("name", choices=("fig2", "fig3", "fig4", "sensitivity", "beyond",
                                     "readings", "all"),
                   help="readings: the paper's claims under each reading (README, Readings)")
    p.add_argument("--rates", default=None,
                   help="dropout rates: start:stop:step (inclusive) or a comma list")
    p.add_argument("--seeds", type=int, default=None,
                   help="seeds per point (fig2, readings: 20; sensitivity, beyond: 10)")
    p.add_argument("--runs", type=int, default=None,
                   help="fig4, readings: Monte Carlo runs per rate (100)")
    p.add_argument("--seed", type=int, default=None, help="fig3: the seed flown")
    p.add_argument("--controllers", nargs="+", default=None, metavar="C",
                   help=f"controllers (choices: {', '.join(CONTROLLERS)})")
    p.add_argument("--duration-s", type=float, default=None, help="flight length (default 60)")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: all cores)")
    p.add_argument("--dask", default=None, metavar="tcp://HOST:8786",
                   help="run on this Dask distributed scheduler instead")
    p.add_argument("--over-zenoh", action="store_true",
                   help="fly each flight as three real processes in lockstep (slow; small "
                   "campaigns)")
    p.add_argument("--out", default="campaigns", help="output root (default campaigns/)")
    p.add_argument("--results-dir", default="docs", help="all: where results.md goes")
    p.set_defaults(handler=_lazy("cloudwing.deploy.experiments.command"))


@register
def _configs(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("configs", help="list or copy the packaged configs (Zenoh, netns "
                       "script, scenarios, loss profiles, airframe)",
                       description="The files the README points at, from any install (a "
                       "wheel keeps them inside the package): list them, or copy them into "
                       "--out DIR to edit and deploy.")
    p.add_argument("--out", default=None, metavar="DIR", help="copy them here")
    p.add_argument("--force", action="store_true", help="replace files already in DIR")
    p.set_defaults(handler=_lazy("cloudwing.deploy.cli.configs"))


# ------------------------------------------------------------- operator actions
# `relay set|status` and `cloud set` talk to a running node: they get their own parser
# (and help) with only what reaching and authenticating to that node needs; everything
# else keeps the node command's defaults (main.parse).
OPERATOR_ACTIONS = {
    ("relay", "set"): "change the loss profile of a running relay (of one UAV, or with "
                      "--fleet of every UAV of a fleet relay, or --uavs)",
    ("relay", "status"): "print a running relay's counters (per UAV with --fleet)",
    ("cloud", "set"): "change a flying Cloud: the MPC's horizon and weights and the outer "
                      "PIDs, switched at a tick boundary, signed with the operator key, "
                      "recorded (/cloud/reconfig)",
}


def operator_parser(command: str, action: str) -> argparse.ArgumentParser:
    """The parser of one operator action (defaults suppressed: the node command's stay)."""
    p = argparse.ArgumentParser(prog=f"cloudwing {command} {action}",
                                description=OPERATOR_ACTIONS[(command, action)],
                                argument_default=argparse.SUPPRESS)
    if (command, action) == ("relay", "set"):
        p.add_argument("--profile", required=True, metavar="PROFILE",
                       help="the new netem profile: a packaged name (bernoulli30, ge_bursty, "
                       "...) or a TOML file")
    if command == "cloud":
        p.add_argument("--set", action="append", required=True, metavar="SECTION.KEY=VALUE",
                       help="a scenario key that may change in flight, e.g. mpc.Nc=5 "
                       "(repeatable)")
        p.add_argument("--at-tick", type=int, metavar="K",
                       help="switch at this tick (default: the next tick boundary; give it "
                       "when a hot standby must switch in step)")
    g = p.add_argument_group("reaching the node")
    g.add_argument("--uav-id", help="the UAV whose node to reach (default uav1)")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="the router to dial (default: the relay's --listen, or "
                   "127.0.0.1:7447)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="the running relay's --listen, when it is not the default")
    g.add_argument("--zenoh-config", metavar="FILE.json5", help="a Zenoh config file")
    g.add_argument("--wait-for-router-s", type=float, metavar="S",
                   help="wait this long for the router (default 30)")
    s = p.add_argument_group("authentication (docs/security.md)")
    s.add_argument("--keys", metavar="DIR", help="the flight's key directory (the operator "
                   "key signs the request; default: $CLOUDWING_KEYS)")
    s.add_argument("--insecure", action="store_true", help="the node runs with --insecure")
    s.add_argument("--no-tls", action="store_true", help="the node runs with --no-tls")
    s.add_argument("--flight-id", type=int, metavar="N", help="override the flight id")
    f = p.add_argument_group("fleet")
    f.add_argument("--fleet", metavar="DIR", help="every UAV of this fleet key directory")
    f.add_argument("--uavs", metavar="ID,ID,...", help="with --fleet: only these UAVs")
    return p
