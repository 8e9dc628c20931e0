"""Turn the shared command-line flags into a validated Scenario."""

from __future__ import annotations

import argparse
from typing import Any

from cloudwing.common.errors import ConfigError
from cloudwing.common.scenario import Scenario, load_scenario
from cloudwing.common.settings import merge, parse_set


def _rate(name: str, v: float | None) -> float | None:
    if v is not None and not (0.0 <= v <= 1.0):
        raise ConfigError("command line", name, f"must be a probability in [0, 1], got {v}")
    return v


# the scenario keys the flags set (a bad value is the flag's, not the file's)
_FLAGS = (("flight.duration_s", "--duration-s", "duration_s"),
          ("controller", "--controller", "controller"),
          ("network.profile", "--profile", "profile"))


_RATE_FLAGS = ("loss_rate", "sensor_loss_rate", "actuator_loss_rate", "ack_loss_rate")


def _overlap(key: str, set_key: str) -> bool:
    """``key`` (of an error) is ``set_key`` or a section of it, or lies inside it (a
    sub-key, or an entry of a list)."""
    return key == set_key or set_key.startswith(key + ".") or \
        key.startswith((set_key + ".", set_key + "["))


def _network_flags(args: argparse.Namespace) -> tuple[dict[str, Any], list[str]]:
    """The [network] overrides of the rate, profile and seed flags; the rate flags given."""
    net: dict[str, Any] = {}
    lr = _rate("--loss-rate", args.loss_rate)
    if lr is not None:
        net["sensor_loss_rate"] = net["actuator_loss_rate"] = lr
    for flag, key in (("sensor_loss_rate", "sensor_loss_rate"),
                      ("actuator_loss_rate", "actuator_loss_rate"),
                      ("ack_loss_rate", "ack_loss_rate")):
        v = _rate("--" + flag.replace("_", "-"), getattr(args, flag))
        if v is not None:
            net[key] = v
    rates = [f for f in _RATE_FLAGS if getattr(args, f, None) is not None]
    if args.profile is not None:
        if rates:                      # the profile decides every fate: the rate would be moot
            raise ConfigError("command line", "--profile", "and --"
                              + rates[0].replace("_", "-") + " exclude each other: a "
                              "profile decides every packet's fate (give the rate in the "
                              "profile, or leave --profile out)")
        net["profile"] = args.profile
    if args.seed is not None:
        if args.seed < 0:
            raise ConfigError("command line", "--seed", f"must be >= 0, got {args.seed}")
        net["seed"] = args.seed
    return net, rates


def scenario_from_args(args: argparse.Namespace, airframe: bool = True) -> Scenario:
    over: dict[str, Any] = parse_set(getattr(args, "set", []) or [])
    net, rates = _network_flags(args)
    if net:
        over = merge(over, {"network": net})
    if args.controller is not None:
        over["controller"] = args.controller
    if args.duration_s is not None:
        over = merge(over, {"flight": {"duration_s": args.duration_s}})
    set_keys = [item.split("=", 1)[0].strip() for item in getattr(args, "set", []) or []]
    try:
        sc = load_scenario(args.scenario, over)
    except ConfigError as exc:            # a flag, not the scenario file, is wrong: name it
        given = {key: flag for key, flag, attr in _FLAGS if getattr(args, attr) is not None}
        flag = given.get(exc.key)
        if flag is not None:
            raise ConfigError("command line", flag, exc.detail) from None
        if any(_overlap(exc.key, k) for k in set_keys):
            raise ConfigError("--set", exc.key, exc.detail) from None
        near = [k for k in set_keys if k.split(".")[0] == exc.key.split(".")[0]]
        if near:                          # a check across keys, one of them the user's
            raise ConfigError(f"{exc.source} with --set {', '.join(near)}", exc.key,
                              exc.detail) from None
        raise
    if rates and sc.network.profile:   # a scenario file's profile: the same, said as such
        raise ConfigError("command line", "--" + rates[0].replace("_", "-"),
                          f"would be ignored: the scenario's network.profile = "
                          f"{sc.network.profile!r} decides every packet's fate (give "
                          "--set network.profile='' to fly on rates, or leave the rate out)")
    _check_files(sc, args.scenario, set_keys, airframe)
    return sc


def _check_files(sc: Scenario, scenario: str, set_keys: list[str], airframe: bool) -> None:
    """Fail now on a profile or (``airframe``: a relay never flies one) an airframe that
    is not there, naming whoever chose it."""
    if sc.network.profile:
        from cloudwing.netem.profile import load_profile

        load_profile(sc.network.profile)  # with the profile's own error
    if not airframe:
        return
    from cloudwing.common.airframe import airframe_path

    try:
        airframe_path(sc.flight.airframe)
    except ConfigError as exc:
        by_set = any(_overlap("flight.airframe", k) for k in set_keys)
        raise ConfigError("--set" if by_set else f"scenario {scenario!r}", exc.key,
                          exc.detail) from None
