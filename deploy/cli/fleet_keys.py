"""A fleet's key directory (issue #10) and the security of the processes that serve it.

Layout of ``cloudwing keys --fleet N --out DIR``::

    DIR/fleet.toml           the UAV ids, in order (UAV i flies seed + i)
    DIR/tls/                 the fleet's CA; cloud (cloud.fleet: every Cloud shard),
                             uav (uav.fleet: the lab's many-UAV emulator), relay, router,
                             operator
    DIR/<uav id>/            one flight's key directory per UAV (``cloudwing keys``): its
                             own packet keys and flight id, the certificates uav.<id> and
                             cloud.<id> from the fleet's CA (no relay, router or operator
                             one: those are fleet-wide, in DIR/tls/)

A UAV flies with ``--keys DIR/<id>`` as any lone flight does.  The router's access control
gives each UAV's rights to ``uav.<id>`` and the Cloud's to ``cloud.<id>`` *and*
``cloud.fleet``, so any shard may serve any UAV of the fleet and nobody else can.
"""

from __future__ import annotations

import argparse
import secrets
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

from cloudwing.common.auth import load
from cloudwing.common.errors import ConfigError
from cloudwing.common.packets import Codec
from cloudwing.common.pki import CA_KEY, TLS_DIR, write_pki
from cloudwing.common.transport import ZenohOptions, check_uav_id

FLEET = "fleet"                 # the name in the fleet-wide certificates (cloud.fleet ...)
FLEET_FILE = "fleet.toml"
SHARED_ROLES = ("uav", "cloud", "relay", "router", "operator")
SHARED_CNS = {"cloud": [f"cloud.{FLEET}"], "uav": [f"uav.{FLEET}"]}   # in every UAV's ACL
MAX_FLEET = 10_000


def fleet_ids(n: int, flag: str = "--fleet") -> list[str]:
    if not 1 <= n <= MAX_FLEET:
        raise ConfigError("command line", flag, f"must be in [1, {MAX_FLEET}], got {n}")
    return [f"uav{i + 1}" for i in range(n)]


def make_fleet_dir(out: Path, uav_ids: list[str], hosts: tuple[str, ...] = (),
                   valid_days: float = 365.0, force: bool = False, *,
                   keep_ca_key: bool = True, quiet: bool = True) -> Path:
    """Write a fleet's keys (layout above); ``keep_ca_key=False`` forgets the CA's key
    once every certificate is issued (a launcher's throw-away fleet)."""
    from cloudwing.deploy.cli.security import make_key_dir, write_zenoh_configs

    for u in uav_ids:
        check_uav_id(u)
    if FLEET in uav_ids:
        raise ConfigError("command line", "--uav-id", f"'{FLEET}' names the fleet-wide "
                          "certificates; choose another UAV id")
    if len(set(uav_ids)) != len(uav_ids):
        raise ConfigError("command line", "--fleet", "has a UAV id twice")
    if (out / FLEET_FILE).exists() and not force:
        raise ConfigError(str(out / FLEET_FILE), "", "exists already; pass --force")
    write_pki(out, FLEET, hosts, valid_days, roles=SHARED_ROLES,
              ca_name=f"fleet {secrets.token_hex(8)}", keep_ca_key=True)
    for i, u in enumerate(uav_ids):
        # only the UAV's and its own Cloud's certificates: the relay, router and operator
        # ones are the fleet's (DIR/tls/), admitted for every UAV, and stay out of here
        make_key_dir(out / u, u, hosts, valid_days, force=force, ca_from=out,
                     roles=("uav", "cloud"))
        if not quiet and (i + 1) % 100 == 0:
            print(f"  keys of {i + 1}/{len(uav_ids)} UAVs", file=sys.stderr, flush=True)
    (out / FLEET_FILE).write_text("# the UAVs of this fleet; UAV i (from 0) flies seed + i\n"
                                  "uavs = [" + ", ".join(f'"{u}"' for u in uav_ids) + "]\n")
    # the fleet's router for a real zenohd: every UAV's rules, the fleet certificates'
    write_zenoh_configs(out, FLEET, ("uav", "cloud", "relay", "operator"), uav_ids, SHARED_CNS)
    if not keep_ca_key:
        (out / TLS_DIR / CA_KEY).unlink()
    return out


def load_fleet(directory: str | Path) -> list[str]:
    """The UAV ids of a fleet directory, in order."""
    p = Path(directory) / FLEET_FILE
    if not p.is_file():
        raise ConfigError(str(p), "", "is missing: make a fleet's keys with "
                          "`cloudwing keys --fleet N --out DIR`")
    try:
        ids = tomllib.loads(p.read_text()).get("uavs")
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), "", f"is not TOML ({exc})") from None
    if not isinstance(ids, list) or not ids or not all(isinstance(u, str) for u in ids):
        raise ConfigError(str(p), "uavs", "must be a non-empty list of UAV ids")
    return [check_uav_id(u, "uavs") for u in ids]


def select(ids: list[str], wanted: str | None) -> list[str]:
    """``--uavs a,b,c`` (a subset of the fleet, in the fleet's order), or all of them."""
    if not wanted:
        return ids
    want = [w.strip() for w in wanted.split(",") if w.strip()]
    if not want:
        raise ConfigError("command line", "--uavs", f"names no UAV (got {wanted!r}); give "
                          "ids of the fleet separated by commas, e.g. uav1,uav3")
    unknown = [w for w in want if w not in ids]
    if unknown:
        raise ConfigError("command line", "--uavs", f"'{unknown[0]}' is not in the fleet "
                          f"({ids[0]} .. {ids[-1]})")
    return [u for u in ids if u in want]


@dataclass(frozen=True)
class FleetSecurity:
    codecs: dict[str, Codec]            # per UAV, in the fleet's order
    zenoh: ZenohOptions
    seeds: dict[str, int]               # UAV id -> its index in the fleet (seed offset)


def fleet_security(args: argparse.Namespace, role: str) -> FleetSecurity:
    """Codecs of every UAV a fleet process serves, and its TLS + ACL options: the
    fleet-wide certificate of ``role``; the relay as router admits the whole fleet."""
    from cloudwing.deploy.cli.security import transport_options

    fleet = Path(args.fleet)
    every = load_fleet(fleet)
    ids = select(every, getattr(args, "uavs", None))
    index = {u: i for i, u in enumerate(every)}
    if args.insecure:
        print(f"[{role}] WARNING: --insecure: packets are neither signed nor checked; anyone "
              "who can reach the network can command this fleet", file=sys.stderr, flush=True)
        codecs = {u: Codec(0, None) for u in ids}
    else:
        codecs = {u: load(fleet / u, role).codec(role) for u in ids}
    zopts = transport_options(args, role, fleet, every, "the fleet certificate", SHARED_CNS)
    return FleetSecurity(codecs, zopts, {u: index[u] for u in ids})


def run_keys(args: argparse.Namespace) -> int:
    """``cloudwing keys``: a fleet's keys with ``--fleet N``, else one flight's."""
    from cloudwing.deploy.cli.security import check_host
    from cloudwing.deploy.cli.security import run_keys as run_flight_keys

    if args.fleet is None or args.for_role:
        return run_flight_keys(args)
    out = Path(args.out)
    ids = fleet_ids(args.fleet)
    make_fleet_dir(out, ids, tuple(check_host(h) for h in args.host or ()), args.valid_days,
                   force=args.force, quiet=False)
    print(f"keys of a fleet of {len(ids)} UAVs ({ids[0]} .. {ids[-1]}) in {out}/: "
          f"fleet.toml, tls/ (the CA and the fleet-wide certificates), zenoh/ (a router "
          f"config with the fleet's access control), one flight's key directory per UAV "
          f"({out}/{ids[0]}/ ...)")
    return 0
