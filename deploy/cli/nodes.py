"""Handlers of ``cloudwing uav``, ``cloudwing cloud`` and ``cloudwing relay``."""

from __future__ import annotations

import argparse
import faulthandler
import json
import signal
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cloudwing.common import transport
from cloudwing.common.errors import ConfigError, PeersTimeout, StartFailure
from cloudwing.common.transport import StopFlag, check_uav_id
from cloudwing.deploy.cli.scenario_args import scenario_from_args
from cloudwing.deploy.cli.security import control_endpoint, node_security
from cloudwing.deploy.runs.rundir import discard_unflown, recorder_for
from cloudwing.netem.profile import scenario_profile


def _finish(args: argparse.Namespace, summary: dict[str, Any]) -> int:
    text = json.dumps(summary)
    if args.summary:
        Path(args.summary).write_text(text + "\n")
    print(text, flush=True)
    return 0


def _fly(args: argparse.Namespace, recs: Any, flight: Callable[[], dict[str, Any]]) -> int:
    """Run the node's loop; its summary is written before its recordings (a recorder, a
    list of them, or None) are finished, so a supervisor that loses patience with a slow
    MCAP writer still gets the summary."""
    unflown = False
    try:
        return _finish(args, flight())
    except (StartFailure, PeersTimeout):
        unflown = True                     # no router, no TLS link, no peers: nothing flew
        raise
    finally:
        live = [r for r in (recs if isinstance(recs, list) else [recs]) if r is not None]
        for r in live:                     # every writer finishes at once, not in turn
            r.end_input()
        for r in live:
            r.close()
        if unflown:                        # no run directory left that report cannot read
            discard_unflown(live)


def _node(fn: Any) -> Any:
    """Run a node command with its Zenoh sessions closed last: its summary and recording
    are written first, so nothing it measured depends on Zenoh's teardown (a session
    close can block, eclipse-zenoh/zenoh#2675, or fail)."""
    def wrapped(args: argparse.Namespace) -> int:
        # a node that does not stop on SIGINT gets SIGUSR1 from its supervisor: say where
        # every thread is (and on a fatal signal), so a hang leaves its trace in the log
        faulthandler.enable()
        faulthandler.register(signal.SIGUSR1, all_threads=True)
        transport.DEFER_CLOSE[0] = True
        try:
            return int(fn(args))
        finally:
            transport.close_deferred()
            transport.DEFER_CLOSE[0] = False
    wrapped.__doc__ = fn.__doc__
    return wrapped


def _epoch(args: argparse.Namespace) -> int:
    from cloudwing.common.packets import MAX_EPOCH

    if not 0 <= args.epoch < MAX_EPOCH:
        raise ConfigError("command line", "--epoch", f"must be in [0, {MAX_EPOCH}), got "
                          f"{args.epoch}")
    return int(args.epoch)


def _check_fraction(name: str, v: float) -> None:
    if not 0.0 < v < 1.0:
        raise ConfigError("command line", name, f"must be a fraction of Ts in (0, 1), got {v}")


@_node
def _run_uav(args: argparse.Namespace) -> int:
    from cloudwing.deploy.inprocess.loop import onboard_lateral
    from cloudwing.uav_node.node import UavNodeSettings, run

    sc = scenario_from_args(args)
    _check_fraction("--actuation-deadline", args.actuation_deadline)
    from cloudwing.common.recorder import check_trajectory

    check_trajectory(args.trajectory)              # said before the flight, not after it
    s = UavNodeSettings(uav_id=check_uav_id(args.uav_id), timing=args.timing,
                        actuation_deadline=args.actuation_deadline,
                        stall_timeout_s=args.stall_timeout_s,
                        wait_for_peers_s=args.wait_for_peers_s, trajectory=args.trajectory,
                        quiet=args.quiet, progress_file=args.progress_file)
    sec = node_security(args, "uav", s.uav_id, sc.network.keys_dir)
    rec = recorder_for(args, "uav", sc, scenario_profile(sc), args.timing, s.uav_id)

    return _fly(args, rec, lambda: run(sc, sc.network.seed, sec.zenoh, s, sec.codec,
                                       StopFlag().install(), rec, onboard_lateral))


def _fleet_seeds(sc: Any, offsets: dict[str, int]) -> dict[str, int]:
    """Each UAV's seed: the scenario's + its index in the fleet."""
    return {u: sc.network.seed + i for u, i in offsets.items()}


def _fleet_recorders(args: argparse.Namespace, node: str, sc: Any, profile: Any,
                     seeds: dict[str, int], stem: str | None = None) -> dict[str, Any]:
    """One recording per UAV a fleet process serves (``seeds``: theirs), in
    ``--out``/<id>/<node>.mcap beside that UAV's own: each UAV's directory is then a lone
    flight's run directory, which ``report`` and ``replay`` read unchanged."""
    from cloudwing.deploy.runs.rundir import default_run_dir

    if getattr(args, "no_record", False):
        return {}
    if getattr(args, "mcap", None):
        raise ConfigError("command line", "--mcap", "names one file; a fleet process records "
                          "one per UAV: use --out DIR")
    base = Path(args.out) if args.out else default_run_dir()
    out = {}
    for u, seed in seeds.items():
        where = argparse.Namespace(out=str(base / u), mcap=None, no_record=False,
                                   compression=getattr(args, "compression", None))
        out[u] = recorder_for(where, node, sc.with_overrides(network__seed=seed), profile,
                              args.timing, u, stem)
    return out


def _fleet_summary(summaries: list[dict[str, Any]]) -> dict[str, Any]:
    return {"node": summaries[0]["node"] if summaries else "", "fleet": summaries}


@_node
def run_cloud_fleet(args: argparse.Namespace) -> int:
    """``cloudwing cloud --fleet DIR``: one Cloud process for the fleet's UAVs."""
    from cloudwing.cloud_node.node import CloudNodeSettings, Member, run_fleet
    from cloudwing.deploy.cli.fleet_keys import fleet_security

    sc = scenario_from_args(args)
    s = CloudNodeSettings(timing=args.timing, stall_timeout_s=args.stall_timeout_s,
                          max_ticks=args.max_ticks, quiet=args.quiet, quiet_ids=False,
                          standby=args.standby, epoch=_epoch(args), fleet=True,
                          trunk=args.trunk)
    sec = fleet_security(args, "cloud")
    roles = _shard_roles(args, list(sec.codecs))
    seeds = {u: seed for u, seed in _fleet_seeds(sc, sec.seeds).items() if u in roles}
    me = f"shard{args.shard}" if args.shard is not None else ""
    # primaries record; a shard joining in flight beside the first one's (cloud.mcap
    # goes on: that Cloud follows in step after the hand-over)
    recs = _fleet_recorders(args, "cloud", sc, scenario_profile(sc),
                            {u: seed for u, seed in seeds.items() if not roles[u]},
                            stem=f"cloud-{me}" if args.join else None)
    members = [Member(u, sec.codecs[u], recs.get(u), standby=roles[u], seed=seed,
                      join=("standby" if roles[u] else "primary") if args.join else None,
                      shard=me)
               for u, seed in seeds.items()]
    return _fly(args, list(recs.values()), lambda: _fleet_summary(
        run_fleet(sc, sec.zenoh, s, members, StopFlag().install())))


def _shard_roles(args: argparse.Namespace, ids: list[str]) -> dict[str, bool]:
    """uav -> standby? for this Cloud process: every UAV as primary, or (--shard I
    --shards S) its rendezvous share as primary and the next share as standby."""
    if args.shards is None:
        if args.shard is not None:
            raise ConfigError("command line", "--shard", "needs --shards S")
        if args.join:
            raise ConfigError("command line", "--join", "needs --shards S --shard I (the "
                              "fleet's shard count with this one, and its number)")
        return dict.fromkeys(ids, False)
    from cloudwing.cloud_node.shards import assignment, shard_names

    if args.standby:
        raise ConfigError("command line", "--standby", "and --shards exclude each other (a "
                          "shard is already its UAVs' standby or primary)")
    names = shard_names(args.shards)
    if args.shard is None:
        raise ConfigError("command line", "--shards", "needs --shard I (this process's, 1..S)")
    me = f"shard{args.shard}"
    roles = assignment(ids, names, me)
    if not roles:
        raise ConfigError("command line", "--shard", f"{me} serves none of the fleet's "
                          f"{len(ids)} UAVs; fewer shards?")
    return roles


@_node
def run_relay_fleet(args: argparse.Namespace) -> int:
    """``cloudwing relay --fleet DIR``: one relay for the fleet, UAV i with seed + i."""
    from cloudwing.deploy.cli.fleet_keys import fleet_security
    from cloudwing.netem.relay import LaneSpec, RelayNodeSettings, run_fleet

    sc = scenario_from_args(args, airframe=False)
    profile = scenario_profile(sc)
    sec = fleet_security(args, "relay")
    seeds = _fleet_seeds(sc, sec.seeds)
    recs = _fleet_recorders(args, "relay", sc, profile, seeds)
    specs = [LaneSpec(u, seeds[u], c, recs.get(u)) for u, c in sec.codecs.items()]
    s = RelayNodeSettings(timing=args.timing, quiet=args.quiet, trunk=args.trunk,
                          trunk_uavs=args.trunk_uavs)
    return _fly(args, list(recs.values()), lambda: _fleet_summary(
        run_fleet(profile, sc.flight.Ts_s, sec.zenoh, s, specs, StopFlag().install())))


@_node
def run_uav_fleet(args: argparse.Namespace) -> int:
    """``cloudwing uav --fleet DIR``: the fleet's UAV front-ends in one process (a lab's
    emulator; UAV i with seed + i)."""
    from cloudwing.deploy.cli.fleet_keys import fleet_security
    from cloudwing.deploy.inprocess.loop import onboard_lateral
    from cloudwing.uav_node.fleet import UavMember, run_fleet
    from cloudwing.uav_node.node import UavNodeSettings

    sc = scenario_from_args(args)
    _check_fraction("--actuation-deadline", args.actuation_deadline)
    s = UavNodeSettings(timing=args.timing, actuation_deadline=args.actuation_deadline,
                        stall_timeout_s=args.stall_timeout_s,
                        wait_for_peers_s=args.wait_for_peers_s, quiet=args.quiet,
                        trunk=args.trunk, progress_file=args.progress_file)
    sec = fleet_security(args, "uav")
    traj = Path(args.trajectory) if args.trajectory else None
    if traj is not None:
        traj.mkdir(parents=True, exist_ok=True)
    seeds = _fleet_seeds(sc, sec.seeds)
    recs = _fleet_recorders(args, "uav", sc, scenario_profile(sc), seeds)
    members = [UavMember(u, seeds[u], c, recs.get(u), str(traj / f"{u}.npz") if traj else None)
               for u, c in sec.codecs.items()]
    return _fly(args, list(recs.values()), lambda: _fleet_summary(
        run_fleet(sc, sec.zenoh, s, members, StopFlag().install(), onboard_lateral)))


def _check_trunk(args: argparse.Namespace) -> None:
    """Trunks are between a fleet's processes: without --fleet the flag would do nothing."""
    for flag in ("trunk", "trunk_uavs"):
        if getattr(args, flag, False) and not args.fleet:
            raise ConfigError("command line", f"--{flag.replace('_', '-')}",
                              "needs --fleet DIR (trunks carry a fleet's packets; a lone "
                              "flight uses its own keys)")


def run_uav(args: argparse.Namespace) -> int:
    _check_trunk(args)
    return run_uav_fleet(args) if args.fleet else _run_uav(args)


def run_cloud(args: argparse.Namespace) -> int:
    if args.action == "set":
        return cloud_set(args)
    _check_trunk(args)
    if args.join and not args.fleet:
        raise ConfigError("command line", "--join", "needs --fleet DIR --shards S --shard I "
                          "(a shard joins a fleet's shards)")
    return run_cloud_fleet(args) if args.fleet else _run_cloud(args)


def cloud_set(args: argparse.Namespace) -> int:
    """``cloudwing cloud set --set KEY=VALUE ...``: change a flying Cloud (issue #10)."""
    from cloudwing.common.settings import parse_set
    from cloudwing.common.transport import cloud_control_key

    if not args.set:
        raise ConfigError("command line", "--set", "is required for `cloud set` (e.g. --set "
                          "mpc.Nc=5)")
    changes = {}
    for item in args.set:
        key = item.split("=", 1)[0].strip()
        table: Any = parse_set([item])
        for part in key.split("."):
            table = table[part]
        changes[key] = table
    return _operator(args, "reconfigure", json.dumps({"set": changes, "at_tick": args.at_tick}),
                     cloud_control_key, "Cloud")


def _operator(args: argparse.Namespace, command: str, body: str,
              key: Callable[[str], str] | None = None, who: str = "relay") -> int:
    """Send an operator request to one UAV's relay or Cloud, or (``--fleet``) to every UAV
    of the fleet (or ``--uavs``), each signed with that UAV's operator key; print each
    reply (prefixed with the UAV in a fleet); 2 if any refused."""
    from cloudwing.netem.relay import send_control

    if args.mode == "router":              # a control client talks to the running node
        args.mode, args.listen = "client", []
        args.connect = args.connect or control_endpoint(args)
    if args.fleet:
        from cloudwing.deploy.cli.fleet_keys import fleet_security

        fsec = fleet_security(args, "operator")
        targets = [(u, fsec.zenoh, c) for u, c in fsec.codecs.items()]
    else:
        uav_id = check_uav_id(args.uav_id)
        sec = node_security(args, "operator", uav_id)
        targets = [(uav_id, sec.zenoh, sec.codec)]
    failed = 0
    for u, zopts, codec in targets:
        reply = send_control(zopts, u, command, codec, body, key=key(u) if key else None,
                             who=who)
        print(f"{u}: {reply.message}" if args.fleet else reply.message)
        failed += not reply.ok
    return 2 if failed else 0


@_node
def _run_cloud(args: argparse.Namespace) -> int:
    from cloudwing.cloud_node.node import CloudNodeSettings, run

    sc = scenario_from_args(args)
    s = CloudNodeSettings(uav_id=check_uav_id(args.uav_id), timing=args.timing,
                          stall_timeout_s=args.stall_timeout_s, max_ticks=args.max_ticks,
                          quiet=args.quiet, standby=args.standby, epoch=_epoch(args))
    sec = node_security(args, "cloud", s.uav_id, sc.network.keys_dir)
    rec = recorder_for(args, "cloud", sc, scenario_profile(sc), args.timing, s.uav_id,
                       stem="standby" if args.standby else None)
    return _fly(args, rec, lambda: run(sc, sec.zenoh, s, sec.codec, StopFlag().install(), rec))


def run_relay(args: argparse.Namespace) -> int:
    if args.action in ("set", "status"):
        return relay_control(args)
    _check_trunk(args)
    return run_relay_fleet(args) if args.fleet else _run_relay(args)


def relay_control(args: argparse.Namespace) -> int:
    """``relay set|status [--fleet DIR [--uavs ...]]``: a running relay's profile or
    counters, of one UAV or of every UAV of a fleet relay."""
    from cloudwing.netem.profile import load_profile, profile_path

    text = ""
    if args.action == "set":
        if not args.profile:
            raise ConfigError("command line", "--profile", "is required for `relay set`")
        load_profile(args.profile)                      # refuse a bad file before sending
        text = Path(profile_path(args.profile)).read_text()
    return _operator(args, "set_profile" if text else "status", text)


@_node
def _run_relay(args: argparse.Namespace) -> int:
    from cloudwing.netem.relay import RelayNodeSettings, run

    uav_id = check_uav_id(args.uav_id)
    sc = scenario_from_args(args, airframe=False)
    s = RelayNodeSettings(uav_id=uav_id, timing=args.timing, quiet=args.quiet)
    profile = scenario_profile(sc)
    sec = node_security(args, "relay", uav_id, sc.network.keys_dir)
    rec = recorder_for(args, "relay", sc, profile, args.timing, uav_id)
    return _fly(args, rec, lambda: run(profile, sc.network.seed, sc.flight.Ts_s, sec.zenoh, s,
                                       sec.codec, StopFlag().install(), rec))
