"""Handlers of ``cloudwing uav``, ``cloudwing cloud`` and ``cloudwing relay``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from common.errors import ConfigError
from common.transport import StopFlag, check_uav_id, zenoh_options
from deploy.cli.scenario_args import scenario_from_args
from deploy.cli.security import codec_from_args
from deploy.runs.rundir import recorder_for
from netem.profile import scenario_profile


def _finish(args: argparse.Namespace, summary: dict[str, Any]) -> int:
    text = json.dumps(summary)
    if args.summary:
        Path(args.summary).write_text(text + "\n")
    print(text, flush=True)
    return 0


def _check_fraction(name: str, v: float) -> None:
    if not 0.0 < v < 1.0:
        raise ConfigError("command line", name, f"must be a fraction of Ts in (0, 1), got {v}")


def run_uav(args: argparse.Namespace) -> int:
    from uav_node.node import UavNodeSettings, run

    sc = scenario_from_args(args)
    _check_fraction("--actuation-deadline", args.actuation_deadline)
    s = UavNodeSettings(uav_id=check_uav_id(args.uav_id), timing=args.timing,
                        actuation_deadline=args.actuation_deadline,
                        stall_timeout_s=args.stall_timeout_s,
                        wait_for_peers_s=args.wait_for_peers_s, trajectory=args.trajectory,
                        quiet=args.quiet)
    codec = codec_from_args(args, "uav", s.uav_id, sc.network.keys_dir)
    rec = recorder_for(args, "uav", sc, scenario_profile(sc), args.timing, s.uav_id)
    try:
        summary = run(sc, sc.network.seed, zenoh_options(args), s, codec, StopFlag().install(),
                      rec)
    except TimeoutError as exc:
        raise ConfigError("uav", "peers", str(exc)) from None
    finally:
        if rec is not None:
            rec.close()
    return _finish(args, summary)


def run_cloud(args: argparse.Namespace) -> int:
    from cloud_node.node import CloudNodeSettings, run

    sc = scenario_from_args(args)
    s = CloudNodeSettings(uav_id=check_uav_id(args.uav_id), timing=args.timing,
                          stall_timeout_s=args.stall_timeout_s, max_ticks=args.max_ticks,
                          quiet=args.quiet)
    codec = codec_from_args(args, "cloud", s.uav_id, sc.network.keys_dir)
    rec = recorder_for(args, "cloud", sc, scenario_profile(sc), args.timing, s.uav_id)
    try:
        summary = run(sc, zenoh_options(args), s, codec, StopFlag().install(), rec)
    finally:
        if rec is not None:
            rec.close()
    return _finish(args, summary)


def run_relay(args: argparse.Namespace) -> int:
    from netem.profile import profile_path
    from netem.relay import RelayNodeSettings, run, send_control

    uav_id = check_uav_id(args.uav_id)
    if args.action in ("set", "status"):
        if args.mode == "router" and args.connect is None:
            args.mode = "client"           # a control client talks to the running relay
            args.connect = [args.listen[0] if args.listen else "tcp/127.0.0.1:7447"]
            args.listen = []
        if args.action == "set":
            if not args.profile:
                raise ConfigError("command line", "--profile", "is required for `relay set`")
            from netem.profile import load_profile

            load_profile(args.profile)                  # refuse a bad file before sending
            text = Path(profile_path(args.profile)).read_text()
            reply = send_control(zenoh_options(args), uav_id, "set_profile",
                                 codec_from_args(args, "operator", uav_id), text)
        else:
            reply = send_control(zenoh_options(args), uav_id, "status",
                                 codec_from_args(args, "operator", uav_id))
        print(reply.message)
        return 0 if reply.ok else 2
    sc = scenario_from_args(args)
    s = RelayNodeSettings(uav_id=uav_id, timing=args.timing, quiet=args.quiet)
    profile = scenario_profile(sc)
    codec = codec_from_args(args, "relay", uav_id, sc.network.keys_dir)
    rec = recorder_for(args, "relay", sc, profile, args.timing, uav_id)
    try:
        summary = run(profile, sc.network.seed, sc.flight.Ts_s, zenoh_options(args), s, codec,
                      StopFlag().install(), rec)
    finally:
        if rec is not None:
            rec.close()
    return _finish(args, summary)
