"""The security flags every node shares (``--keys``, ``--insecure``, ``--no-tls``,
``--flight-id``) and ``cloudwing keys``.

A node with keys signs and checks every packet (#8) and talks to the router over mutual
TLS with its own certificate, the router enforcing the access control generated from
the key layout (#9).  ``--no-tls`` keeps the signatures but uses plain TCP;
``--insecure`` drops both."""

from __future__ import annotations

import argparse
import ipaddress
import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cloudwing.common.auth import HOLDS, FlightKeys, flight_uav_id, generate, load, write
from cloudwing.common.errors import ConfigError
from cloudwing.common.packets import MAX_FLIGHT_ID, Codec
from cloudwing.common.pki import ROLES, TlsFiles, common_name, describe, load_ca, write_pki
from cloudwing.common.transport import (
    DEFAULT_PORT,
    LEASE_MS,
    ZenohOptions,
    default_endpoint,
    link_settings,
    zenoh_options,
)

KEYS_ENV = "CLOUDWING_KEYS"


def add_security_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("authentication (docs/security.md)")
    g.add_argument("--keys", default=os.environ.get(KEYS_ENV), metavar="DIR",
                   help=f"the flight's key directory from `cloudwing keys` (default: "
                   f"${KEYS_ENV}); every packet is signed and checked")
    g.add_argument("--insecure", action="store_true",
                   help="run without authentication or TLS: anyone on the network can fly "
                   "the UAV (for experiments on a closed network only)")
    g.add_argument("--no-tls", action="store_true",
                   help="packets stay signed, but links are plain TCP without access "
                   "control: anyone who reaches the router can read every packet")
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


def uses_tls(args: argparse.Namespace) -> bool:
    return not (args.insecure or getattr(args, "no_tls", False))


@dataclass(frozen=True)
class NodeSecurity:
    """A node's packet codec and the Zenoh options of its links, from its flags."""
    codec: Codec
    zenoh: ZenohOptions


def node_security(args: argparse.Namespace, role: str, uav_id: str,
                  keys_dir: str | None = None) -> NodeSecurity:
    """The codec (#8) and the TLS + ACL options (#9) of ``role``, or a one-line error.
    The relay listening as the router presents the router certificate and enforces the
    flight's access control; every node connects with its own role's certificate."""
    codec = codec_from_args(args, role, uav_id, keys_dir)
    from cloudwing.common.transport import check_uav_id

    served = [uav_id, *(check_uav_id(u, "--acl-uav") for u in getattr(args, "acl_uav", None)
                        or [] if u != uav_id)]
    return NodeSecurity(codec, transport_options(args, role, args.keys or keys_dir, served,
                                                 f"the certificate {common_name(role, uav_id)}"))


def transport_options(args: argparse.Namespace, role: str, keys: str | Path | None,
                      served: list[str], presents: str,
                      shared: dict[str, list[str]] | None = None) -> ZenohOptions:
    """The Zenoh options of ``role`` (#9): plain TCP with ``--no-tls``/``--insecure``
    (said loudly), else mutual TLS with ``role``'s certificate in ``keys``; the relay as
    the router listens with the router's and enforces the access control of ``served``
    (``shared``: certificate names admitted for all of them, a fleet's)."""
    from cloudwing.common.acl import router_acl

    if not uses_tls(args):
        if not args.insecure:
            print(f"[{role}] WARNING: --no-tls: links are plain TCP without access control; "
                  "anyone who reaches the router can read every packet (packets are still "
                  "signed and checked)", file=sys.stderr, flush=True)
        return zenoh_options(args)
    assert keys is not None                         # the codec's loader refused it otherwise
    modes = ("router", "client") if role == "relay" else ("client",)
    if args.mode not in modes:
        raise ConfigError("command line", "--mode", f"{args.mode}: with TLS the {role} is a "
                          f"{' or '.join(modes)} of the router (peers would link to each other "
                          "past the router's access control); --no-tls or --insecure for "
                          "other set-ups")
    listens = args.mode == "router"
    tls_listen = TlsFiles.of(keys, "router" if role == "relay" else role) if listens else None
    acl = router_acl(served, shared) if listens else None
    tls = TlsFiles.of(keys, role)
    print(f"[{role}] links: mutual TLS with {presents} of {tls.ca}"
          + (f"; the router's access control admits the nodes of "
             f"{', '.join(served[:5])}{' ...' if len(served) > 5 else ''} only" if acl
             else ""), file=sys.stderr, flush=True)
    return zenoh_options(args, tls, tls_listen, acl)


def control_endpoint(args: argparse.Namespace) -> list[str]:
    """Where ``relay set|status`` dials: the relay's --listen, or the default address."""
    return [args.listen[0] if args.listen else default_endpoint(
        f"tcp/127.0.0.1:{DEFAULT_PORT}", uses_tls(args))]


def run_keys(args: argparse.Namespace) -> int:
    """``cloudwing keys``: a fresh key directory for one flight, or one node's share."""
    from cloudwing.common.transport import check_uav_id

    if args.for_role:
        return _export(args)
    out = Path(args.out)
    hosts = tuple(check_host(h) for h in args.host or ())
    if not (math.isfinite(args.valid_days) and 0 < args.valid_days <= MAX_VALID_DAYS):
        raise ConfigError("command line", "--valid-days", f"must be in (0, {MAX_VALID_DAYS}], "
                          f"got {args.valid_days}")
    fk, files = make_key_dir(out, check_uav_id(args.uav_id), hosts, args.valid_days,
                             force=args.force, ca_from=Path(args.ca_from) if args.ca_from
                             else None)
    print(f"keys of flight {fk.flight_id:#x} for UAV '{fk.uav_id}' in {out}/:")
    for f in files:
        print(f"  {f.relative_to(out)}")
    for role in ROLES:
        print("  " + describe(out, role))
    print(f"every node of this flight takes --keys DIR. `cloudwing keys --from {out} --for "
          "ROLE --out DIR` copies only what ROLE needs (uav, cloud, relay, operator) for "
          "another host; tls/ca-key.pem issues certificates and never needs to leave this "
          "machine.")
    return 0


MAX_VALID_DAYS = 36500


def check_host(host: str) -> str:
    """A name or address for the router's certificate, as clients will dial it."""
    h = host.strip().removeprefix("[").removesuffix("]")
    try:
        return str(ipaddress.ip_address(h))
    except ValueError:
        pass
    try:
        ascii_name = h.encode("idna").decode("ascii")
    except UnicodeError:
        ascii_name = ""
    if not ascii_name or any(c in ascii_name for c in "/:@ *") or len(ascii_name) > 253:
        raise ConfigError("command line", "--host", f"{host!r}: give a host name or an IP "
                          "address as clients dial it (e.g. relay.example or 10.0.0.2), "
                          "without a scheme or port")
    return ascii_name


def make_key_dir(out: Path, uav_id: str, hosts: tuple[str, ...] = (),
                 valid_days: float = 365.0, force: bool = False, *,
                 ca_from: Path | None = None, keep_ca_key: bool = True,
                 roles: tuple[str, ...] = ROLES) -> tuple[FlightKeys, list[Path]]:
    """Packet keys (#8), certificates (#9) and Zenoh configs of one flight in ``out``.
    ``ca_from``: issue the certificates from that directory's CA (another UAV on a router
    shared with it) instead of a new one; ``keep_ca_key=False`` issues and forgets (the
    demo's throw-away keys, so the directory every node reads holds no CA key)."""
    fk = generate(uav_id)
    ca = load_ca(ca_from) if ca_from is not None else None
    clash = [p for p in (out / "tls", out / "flight.toml") if p.exists()]
    if clash and not force:
        raise ConfigError(str(clash[0]), "", "exists already; pass --force to replace "
                          "the keys (every node of the flight must then get the new ones)")
    files = write(fk, out, force=True)
    files += write_pki(out, fk.uav_id, hosts, valid_days, ca_name=f"{fk.flight_id:x}", ca=ca,
                       keep_ca_key=keep_ca_key, roles=roles)
    files += write_zenoh_configs(out, fk.uav_id, tuple(
        r for r in ("uav", "cloud", "relay", "operator") if r in roles))
    return fk, files


def share(role: str) -> tuple[str, ...]:
    """The files of a key directory ``role`` reads (relative paths): its packet keys
    (``common.auth.HOLDS``) and its TLS files (:meth:`TlsFiles.of`; the relay also the
    router's, which it listens with)."""
    roles = (role, "router") if role == "relay" else (role,)
    tls = [TlsFiles.of_paths(Path(), r) for r in roles]
    return ("flight.toml", *(f"{n}.key" for n in sorted(set(HOLDS[role].values()))),
            *dict.fromkeys(str(p) for f in tls for p in (f.ca, f.cert, f.key)))


def _export(args: argparse.Namespace) -> int:
    import shutil

    if not args.source:
        raise ConfigError("command line", "--for", "needs --from DIR, the flight's key "
                          "directory")
    src, out = Path(args.source), Path(args.out)
    if src.resolve() == out.resolve():
        raise ConfigError("command line", "--out", "must be another directory than --from")
    missing = [f for f in share(args.for_role) if not (src / f).is_file()]
    if missing:
        raise ConfigError(str(src / missing[0]), "", f"is missing (the {args.for_role} "
                          "needs it); is --from a directory made by `cloudwing keys`?")
    clash = [f for f in share(args.for_role) if (out / f).exists()]
    if clash and not args.force:
        raise ConfigError(str(out / clash[0]), "", "exists already; pass --force")
    (out / "tls").mkdir(parents=True, exist_ok=True)
    for f in share(args.for_role):
        shutil.copy2(src / f, out / f)
    uav_id = flight_uav_id(src)
    written = write_zenoh_configs(out, uav_id, (args.for_role,))
    print(f"the {args.for_role}'s share of {src}/ in {out}/: "
          + ", ".join([*share(args.for_role), *(str(w.relative_to(out)) for w in written)]))
    return 0


def write_zenoh_configs(out: Path, uav_id: str,
                        roles: tuple[str, ...] = ("uav", "cloud", "relay", "operator"),
                        fleet: list[str] | None = None,
                        shared: dict[str, list[str]] | None = None) -> list[Path]:
    """Zenoh configs matching the keys, for ``--zenoh-config`` and for a real ``zenohd``:
    ``zenoh/router.json5`` (TLS listener, mTLS, the flight's ACL) and one client config per
    role.  The nodes build the same settings from ``--keys`` themselves; these files are
    for other Zenoh tools and routers.  Paths in them are absolute."""
    from cloudwing.common.acl import router_acl

    d = out / "zenoh"
    d.mkdir(parents=True, exist_ok=True)
    tls_dir = (out / "tls").resolve()
    files = []

    def dump(name: str, conf: dict[str, Any], note: str) -> None:
        p = d / name
        p.write_text(f"// {note}\n// made by `cloudwing keys` for UAV '{uav_id}'; replace "
                     "ROUTER_HOST with the router's address (a name in tls/router.pem)\n"
                     + json.dumps(conf, indent=2) + "\n")
        files.append(p)
    scouting = {"multicast": {"enabled": False}}
    if "relay" in roles:
        tls = {"root_ca_certificate": str(tls_dir / "ca.pem"), "enable_mtls": True,
               "listen_certificate": str(tls_dir / "router.pem"),
               "listen_private_key": str(tls_dir / "router-key.pem")}
        router = {"mode": "router", "listen": {"endpoints": ["tls/0.0.0.0:7447"]},
                  "scouting": scouting, "transport": link_settings(LEASE_MS["realtime"], tls),
                  "access_control": router_acl(fleet or [uav_id], shared)}
        dump("router.json5", router, "the router of this flight: `zenohd -c router.json5`, "
             "or `cloudwing relay --zenoh-config router.json5`")
    for role in roles:
        tls = {"root_ca_certificate": str(tls_dir / "ca.pem"), "enable_mtls": True,
               "connect_certificate": str(tls_dir / f"{role}.pem"),
               "connect_private_key": str(tls_dir / f"{role}-key.pem"),
               "verify_name_on_connect": True}
        client = {"mode": "client", "connect": {"endpoints": ["tls/ROUTER_HOST:7447"]},
                  "scouting": scouting, "transport": link_settings(LEASE_MS["realtime"], tls)}
        dump(f"{role}.json5", client, f"a client with the {role}'s certificate")
    return files
