"""The security flags every node shares (``--keys``, ``--insecure``, ``--flight-id``) and
``cloudwing keys``."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from common.auth import FlightKeys, generate, load, write
from common.errors import ConfigError
from common.packets import MAX_FLIGHT_ID, Codec

KEYS_ENV = "CLOUDWING_KEYS"


def add_security_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("authentication (docs/security.md)")
    g.add_argument("--keys", default=os.environ.get(KEYS_ENV), metavar="DIR",
                   help=f"the flight's key directory from `cloudwing keys` (default: "
                   f"${KEYS_ENV}); every packet is signed and checked")
    g.add_argument("--insecure", action="store_true",
                   help="run without authentication: anyone on the network can fly the "
                   "UAV (for experiments on a closed network only)")
    g.add_argument("--flight-id", type=int, default=None, metavar="N",
                   help="override the flight id of the key directory (0 with --insecure)")


def codec_from_args(args: argparse.Namespace, role: str, uav_id: str,
                    keys_dir: str | None = None) -> Codec:
    """The node's codec, or a one-line error; ``--insecure`` says so on every start.
    ``keys_dir``: the scenario's ``network.keys_dir``, used when no flag or variable is."""
    fid = args.flight_id
    if fid is not None and not 0 <= fid <= MAX_FLIGHT_ID:
        raise ConfigError("command line", "--flight-id", f"must be in [0, 2^63), got {fid}")
    if args.insecure:
        if args.keys and os.environ.get(KEYS_ENV) != args.keys:
            raise ConfigError("command line", "--insecure", "and --keys exclude each other")
        print(f"[{role}] WARNING: --insecure: packets are neither signed nor checked; anyone "
              "who can reach the network can command this flight", file=sys.stderr,
              flush=True)
        return Codec(fid or 0, None)
    keys = args.keys or keys_dir
    if not keys:
        raise ConfigError("command line", "--keys", "is needed: make a flight's keys with "
                          "`cloudwing keys --out DIR` and give every node --keys DIR (or "
                          f"set ${KEYS_ENV}, or network.keys_dir in the scenario); "
                          "--insecure runs without authentication")
    fk = load(keys, role)
    if fk.uav_id != uav_id:
        raise ConfigError(str(Path(keys) / "flight.toml"), "uav_id",
                          f"is '{fk.uav_id}' but this node flies --uav-id '{uav_id}'")
    return fk.codec(role, fid)


def run_keys(args: argparse.Namespace) -> int:
    """``cloudwing keys``: a fresh key directory for one flight."""
    from common.transport import check_uav_id

    fk: FlightKeys = generate(check_uav_id(args.uav_id))
    files = write(fk, Path(args.out), force=args.force)
    print(f"keys of flight {fk.flight_id:#x} for UAV '{fk.uav_id}' in {args.out}/:")
    for f in files:
        print(f"  {f.name}")
    print(f"give every node of this flight --keys {args.out}: the UAV and the Cloud read "
          "flight.toml, link.key, hop.key and relay.key; the relay flight.toml, hop.key, "
          "relay.key and operator.key; the operator (relay set|status) operator.key and "
          "relay.key. link.key never needs to leave the UAV and the Cloud.")
    return 0
