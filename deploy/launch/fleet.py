"""``cloudwing fleet``: a relay, one Cloud process and N UAV processes of a fleet on one
host (issue #10), with a progress line and a per-UAV summary.

Every UAV i (from 0) flies the scenario with seed ``--seed + i``; in lockstep each flight
is bit for bit the ``cloudwing sim`` flight of that seed.  The run directory holds the
fleet's keys (``keys/``), one directory per UAV (``<id>/``: its recordings from all three
processes, its logs, its summaries: a lone flight's run directory for ``report``) and the
fleet's summary (``fleet.json``, ``fleet.csv``).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from cloudwing.common.errors import CloudwingError, ConfigError
from cloudwing.common.progress import read_progress
from cloudwing.deploy.launch.stack import (
    Node,
    endpoint,
    free_port,
    invoked_as,
    rt_priority_argv,
    scenario_argv,
    spawn,
    wait_port,
)
from cloudwing.deploy.runs.rundir import compression_argv, compression_of, default_run_dir

COLUMNS = ("uav_id", "seed", "stable", "failure_class", "rmse_altitude_m",
           "actuator_drop_rate", "sensor_drop_rate", "deadline_misses", "late", "stalls",
           "safe_mode_ticks", "handovers", "ticks", "reference_steps")
MAX_LAUNCHED = 64          # UAV processes one host launches (a UAV process is ~100 MiB)
FINISH_S = 300.0           # how long the relay and Clouds may take to finish, once flown


def _security_argv(args: argparse.Namespace) -> list[str]:
    return ["--insecure"] if args.insecure else (["--no-tls"] if args.no_tls else [])


def run_fleet(args: argparse.Namespace) -> int:
    from cloudwing.deploy.cli.fleet_keys import fleet_ids, make_fleet_dir
    from cloudwing.deploy.cli.scenario_args import scenario_from_args

    sc = scenario_from_args(args)                 # refuse bad input before starting anything
    ids = fleet_ids(args.uavs, "--uavs")
    procs = _check_args(args, ids)
    rt_argv = rt_priority_argv(args)              # refused before anything is made
    run_dir = Path(args.out) if args.out else default_run_dir()
    keys = run_dir / "keys"
    if (keys / "fleet.toml").exists():
        raise ConfigError(f"--out {run_dir}", "", "holds a fleet run already: choose another")
    make_fleet_dir(keys, ids, keep_ca_key=False)   # issued, then the CA's key forgotten
    from cloudwing.deploy.warm import ensure_warm

    ensure_warm()                     # once, not in each node
    secure = not (args.insecure or args.no_tls)
    port = args.port or free_port()
    ep = endpoint("127.0.0.1", port, secure)
    seed0 = sc.network.seed
    node_argv = ["--timing", args.timing, *_security_argv(args), *rt_argv]
    loud = [*scenario_argv(args), *node_argv]
    common = [*loud, "--quiet"]
    emulated = procs < len(ids) or args.emulate
    batch = [] if args.express else ["--batch"]
    trunk = [] if args.no_trunk else ["--trunk"]      # relay <-> Clouds (and emulators)
    compress = compression_argv(args)              # refused with --no-record: _check_args
    rec = ["--no-record"] if args.no_record else ["--out", str(run_dir), *compress]
    print(f"cloudwing fleet: {len(ids)} UAVs ({ids[0]} .. {ids[-1]}, seeds {seed0} .. "
          f"{seed0 + len(ids) - 1}), one relay, "
          + (f"{args.shards} Cloud shards" if args.shards else "one Cloud process"
             + (" and its hot standby" if args.standby else "")) + f"; {args.timing}, "
          f"{sc.flight.duration_s:g} s, on 127.0.0.1:{port}; "
          f"{'mutual TLS + signed packets' if secure else 'NOT secure'}; in {run_dir}/",
          flush=True)
    nodes: list[Node] = []
    uavs: dict[str, Node] = {}
    cores = pinned(args.pin_cores)
    t0 = time.monotonic()
    interrupted = False
    rcs: dict[str, int] | None = None
    try:
        relay = spawn("relay", [*common, "--fleet", str(keys), "--listen", ep, *rec, *batch,
                              *trunk, *(["--trunk-uavs"] if trunk and emulated else [])],
                      run_dir, cpus=cores["edge"])
        nodes.append(relay)
        try:
            wait_port("127.0.0.1", port)
        except CloudwingError:
            raise CloudwingError(f"the relay did not start; see {relay.log}") from None
        cloud = [*loud, "--fleet", str(keys), "--connect", ep, *batch, *trunk]  # every Cloud's
        if args.shards:                    # each UAV: a primary shard and a standby shard
            for i in range(1, args.shards + 1):
                nodes.append(_shard(i, args.shards, [*cloud, *rec], run_dir, cores["cloud"]))
        else:
            nodes.append(spawn("cloud", [*cloud, *rec], run_dir, cpus=cores["cloud"]))
        if args.standby:                   # follows silently; takes over if cloud dies
            nodes.append(spawn("cloud", [*cloud, "--standby", "--no-record"], run_dir,
                               name="standby", cpus=cores["cloud"]))
        for n in nodes[1:]:                # every Cloud subscribed (a standby in step from
            _wait_ready(n)                 # the first tick) before any UAV starts
        if not emulated:                   # one process per UAV, as on aircraft
            for i, u in enumerate(ids):
                d = run_dir / u
                own = argparse.Namespace(**{**vars(args), "seed": seed0 + i})
                argv = [*scenario_argv(own), *node_argv, "--quiet", "--uav-id", u,
                        "--connect", ep,
                        "--trajectory", str(d / "uav.npz"),
                        "--progress-file", str(d / "uav.progress"),
                        *(["--keys", str(keys / u)] if not args.insecure else []),
                        *(["--no-record"] if args.no_record else ["--out", str(d), *compress])]
                uavs[u] = spawn("uav", argv, d, cpus=cores["edge"])
        else:                              # emulators: many UAVs per process
            for j, part in enumerate(_split(ids, procs)):
                argv = [*common, "--fleet", str(keys), "--uavs", ",".join(part), "--connect",
                        ep, "--trajectory", str(run_dir / "trajectories"), *rec, *batch,
                        *trunk, "--progress-file", str(run_dir / f"uavs{j + 1}.progress")]
                uavs[f"uavs{j + 1}"] = spawn("uav", argv, run_dir, name=f"uavs{j + 1}",
                                             cpus=cores["edge"])
        join = None if args.add_shard_after_s is None else (   # joins the flying fleet
            time.monotonic() + args.add_shard_after_s,
            lambda: nodes.append(_shard(args.shards + 1, args.shards + 1, [*cloud, *rec],
                                        run_dir, cores["cloud"], "--join")))
        rcs = _wait(uavs, args.timeout_s, t0, "UAV processes" if emulated else "UAVs", join,
                    sc.flight.duration_s)
        _finish(nodes, t0)
    except KeyboardInterrupt:
        print("interrupted: stopping the fleet", file=sys.stderr)
        if rcs is None:                # during the flight (not while its recordings finish)
            rcs = {u: 130 for u in uavs}
            interrupted = True
    finally:
        time.sleep(0.3)
        for n in [*uavs.values(), *reversed(nodes)]:   # the standby before the primary
            n.stop()
    rows = _rows(ids, uavs, nodes, seed0)
    _write(run_dir, rows, args, time.monotonic() - t0)
    print_fleet(rows)
    files = _plots(run_dir, rows, uavs, nodes[1:], sc.flight.Ts_s, emulated)
    if interrupted:
        print(f"\ninterrupted: the table is of the ticks flown until then; run directories "
              f"{run_dir}/<id>/", file=sys.stderr)
        return 130
    failed = [u for u, rc in rcs.items() if rc != 0] + [
        n.name for n in nodes if n.proc.returncode not in (0, None, -2, 130)
        and n.result() is None]
    if failed:
        print(f"{len(failed)} UAV process(es) failed: {', '.join(failed[:10])}; see "
              f"{run_dir}/<id>/uav.log", file=sys.stderr)
        return 1
    print(f"\nper-UAV run directories {run_dir}/<id>/ ({invoked_as()} report {run_dir}/{ids[0]}); "
          f"fleet.json, fleet.csv; plots: {', '.join(f.name for f in files)}")
    return 0


def _plots(run_dir: Path, rows: list[dict[str, Any]], uavs: dict[str, Node],
           clouds: list[Node], Ts_s: float, emulated: bool) -> list[Path]:
    from cloudwing.deploy.runs.fleet_plots import fleet_plots

    ids = [r["uav_id"] for r in rows]
    flown = _by_uav(list(uavs.values()))
    traj = {u: (run_dir / "trajectories" / f"{u}.npz") if emulated
            else (run_dir / u / "uav.npz") for u in ids}
    served = _served_by(ids, clouds)
    return fleet_plots(run_dir, rows, traj,
                       {u: flown.get(u, {}).get("epochs", {}) for u in ids}, Ts_s, served)


def _shard(i: int, n: int, argv: list[str], run_dir: Path, cpus: set[int] | None,
           *extra: str) -> Node:
    """Cloud shard i of n (``extra``: ``--join`` for one joining a flying fleet)."""
    return spawn("cloud", [*argv, "--shards", str(n), "--shard", str(i), *extra], run_dir,
                 name=f"shard{i}", cpus=cpus)


def pinned(pin: bool) -> dict[str, set[int] | None]:
    """Which cores the Cloud processes and the rest (relay, UAVs) run on: with ``pin``
    and two cores or more, each its own half (the Clouds the upper one), so the processes
    that wake each other for every packet do not also take each other's caches."""
    mine = sorted(os.sched_getaffinity(0))
    if not pin or len(mine) < 2:
        return {"cloud": None, "edge": None}
    half = len(mine) // 2
    return {"cloud": set(mine[half:]), "edge": set(mine[:half])}


def _served_by(ids: list[str], clouds: list[Node]) -> dict[str, dict[int, str]]:
    """uav -> epoch -> the Cloud process that commanded it with it (their summaries)."""
    by: dict[str, dict[int, str]] = {u: {} for u in ids}
    for n in clouds:
        for s in (n.result() or {}).get("fleet", []):
            for e in s.get("commanded_epochs", []):
                by.setdefault(s["uav_id"], {})[e] = n.name
    return by


def _wait_ready(n: Node, timeout_s: float = 120.0) -> None:
    """Until a Cloud process says it is waiting for sensors (its subscribers declared)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        text = n.log.read_text() if n.log and n.log.exists() else ""
        if "waiting for sensors" in text:
            return
        if n.proc.poll() is not None:
            raise CloudwingError(f"the Cloud process {n.name} exited ({n.proc.returncode}): "
                                 + (text.strip().splitlines() or ["no output"])[-1])
        time.sleep(0.1)
    raise CloudwingError(f"the Cloud process {n.name} did not start within {timeout_s:g} s; "
                         f"see {n.log}")


def _check_args(args: argparse.Namespace, ids: list[str]) -> int:
    """Refuse what cannot fly before anything starts; the number of UAV processes."""
    procs: int = args.uav_procs if args.uav_procs is not None else (
        len(ids) if len(ids) <= 8 else 1)
    compression_of(args, not args.no_record)
    if args.shards is not None:
        _check_shards(args, ids)
    elif args.add_shard_after_s is not None:
        raise ConfigError("command line", "--add-shard-after-s", "needs --shards S")
    if not 1 <= procs <= min(MAX_LAUNCHED, len(ids)):
        raise ConfigError("command line", "--uav-procs", f"must be in [1, "
                          f"{min(MAX_LAUNCHED, len(ids))}], got {procs}")
    return procs


def _check_shards(args: argparse.Namespace, ids: list[str]) -> None:
    from cloudwing.cloud_node.shards import assignment, shard_names

    if args.add_shard_after_s is not None and not args.add_shard_after_s >= 0:
        raise ConfigError("command line", "--add-shard-after-s", "must be seconds >= 0, got "
                          f"{args.add_shard_after_s:g}")

    if args.standby:
        raise ConfigError("command line", "--standby", "and --shards exclude each other: "
                          "with shards every UAV already has a standby shard (two standbys "
                          "would take over with the same epoch)")
    if args.shards < 2:
        raise ConfigError("command line", "--shards", f"must be >= 2 (each UAV gets a primary "
                          f"and a standby shard), got {args.shards}; without --shards one "
                          "Cloud process serves the fleet")
    names = shard_names(args.shards)
    idle = [s for s in names if not assignment(ids, names, s)]
    if idle:
        raise ConfigError("command line", "--shards", f"{len(idle)} of {args.shards} shards "
                          f"would serve none of the {len(ids)} UAVs; use fewer shards")


def _split(ids: list[str], parts: int) -> list[list[str]]:
    n, r = divmod(len(ids), parts)
    out, i = [], 0
    for j in range(parts):
        size = n + (1 if j < r else 0)
        out.append(ids[i:i + size])
        i += size
    return out


def _flown(uavs: dict[str, Node]) -> float | None:
    """The flight seconds the slowest of these (running) UAV processes has flown (their
    ``--progress-file``s), None before every one has said."""
    got = [read_progress(n.log.with_suffix(".progress")) if n.log else None
           for n in uavs.values()]
    return None if not got or None in got else min(g for g in got if g is not None)


def _wait(uavs: dict[str, Node], timeout_s: float, t0: float, what: str,
          join: tuple[float, Any] | None = None, duration_s: float | None = None
          ) -> dict[str, int]:
    """Until every UAV process has ended, with a progress line every few seconds: the
    flight time the slowest has flown, and how many have ended (``join``: (monotonic s,
    start): a shard to start then)."""
    rcs: dict[str, int] = {}
    last = 0.0
    end = time.monotonic() + timeout_s
    while len(rcs) < len(uavs):
        if join is not None and time.monotonic() >= join[0]:
            join[1]()
            join = None
            print(f"[fleet] {time.monotonic() - t0:5.0f} s: a shard joins the fleet",
                  flush=True)
        for u, n in uavs.items():
            if u not in rcs and n.proc.poll() is not None:
                rcs[u] = n.proc.returncode
        now = time.monotonic()
        if now - last >= 5.0 or len(rcs) == len(uavs):
            bad = sum(1 for rc in rcs.values() if rc != 0)
            running = {u: n for u, n in uavs.items() if u not in rcs}   # an ended one: done
            flown = _flown(running) if duration_s and running else None
            print(f"[fleet] {now - t0:5.0f} s: "
                  + (f"flown {flown:.1f} of {duration_s:g} s, " if flown is not None else "")
                  + f"{len(rcs)}/{len(uavs)} {what} done"
                  + (f", {bad} failed" if bad else ""), flush=True)
            last = now
        if now > end:
            raise CloudwingError(f"the fleet did not finish within {timeout_s:g} s")
        time.sleep(0.2)
    return rcs


def _finish(nodes: list[Node], t0: float, patience_s: float = FINISH_S) -> None:
    """The flight is over: every relay and Cloud process is asked to stop at once (EOF on
    its stdin), so that their recordings finish side by side, not one after another;
    waited for, with a line every few seconds, up to ``patience_s`` before the signals
    of :meth:`Node.stop` (a fleet's writers decode every packet once the flight is over:
    for 50 UAVs, tens of seconds)."""
    for n in nodes:
        if n.proc.stdin is not None:
            with contextlib.suppress(OSError):
                n.proc.stdin.close()
    end, last = time.monotonic() + patience_s, time.monotonic()
    said = False
    while time.monotonic() < end:
        busy = [n.name for n in nodes if n.proc.poll() is None]
        if not busy:
            break
        if time.monotonic() - last >= 5.0 or not said:
            print(f"[fleet] {time.monotonic() - t0:5.0f} s: the flight is over; "
                  f"{', '.join(busy)} finishing {'its' if len(busy) == 1 else 'their'} "
                  "recordings", flush=True)
            said, last = True, time.monotonic()
        time.sleep(0.1)


def _by_uav(nodes: list[Node]) -> dict[str, dict[str, Any]]:
    """Every UAV's summary from these processes' (a lone node's, or a fleet process's;
    of a UAV's two Cloud shards, the one that commanded it last)."""
    out: dict[str, dict[str, Any]] = {}
    for n in nodes:
        r = n.result() or {}
        for s in r.get("fleet", [r] if "uav_id" in r else []):
            old = out.get(s["uav_id"])
            if old is None or _last_commanded(s) > _last_commanded(old):
                out[s["uav_id"]] = s
    return out


def _last_commanded(summary: dict[str, Any]) -> int:
    """A Cloud summary's last tick published (-1: none, or not a Cloud's)."""
    t = summary.get("last_published_tick")
    return -1 if t is None else int(t)


def _rows(ids: list[str], uavs: dict[str, Node], nodes: list[Node], seed0: int
          ) -> list[dict[str, Any]]:
    cloud, relay = _by_uav([n for n in nodes[1:] if n.name != "standby"]), _by_uav(nodes[:1])
    flown = _by_uav(list(uavs.values()))
    rows = []
    for i, u in enumerate(ids):
        r = flown.get(u)
        row: dict[str, Any] = {"uav_id": u, "seed": seed0 + i}
        if r is not None:
            row.update({c: r.get(c) for c in COLUMNS if c in r})
            counts = relay.get(u, {}).get("counts", {}).get("control", {})
            lost = counts.get("dropped", 0) + counts.get("corrupted", 0)
            if r.get("timing") == "realtime":  # a miss the relay did not cause: late
                row["late"] = max((r.get("deadline_misses") or 0) - lost, 0)
        row["sensor_drop_rate"] = cloud.get(u, {}).get("sensor_drop_rate")
        if r is not None and len(r.get("epochs", {})) > 1:   # a standby took over
            row["handovers"] = len(r["epochs"]) - 1
        rows.append(row)
    return rows


def _write(run_dir: Path, rows: list[dict[str, Any]], args: argparse.Namespace,
           wall_s: float) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "fleet.json").write_text(json.dumps(
        {"uavs": rows, "aggregate": aggregate(rows), "timing": args.timing,
         "wall_s": wall_s}, indent=2) + "\n")
    with (run_dir / "fleet.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({c: r.get(c) for c in COLUMNS})


def aggregate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    flown = [r for r in rows if r.get("rmse_altitude_m") is not None]
    rmse = [r["rmse_altitude_m"] for r in flown]
    return {"uavs": len(rows), "flown": len(flown),
            "stable": sum(1 for r in flown if r.get("stable")),
            "rmse_altitude_m_median": statistics.median(rmse) if rmse else None,
            "rmse_altitude_m_max": max(rmse) if rmse else None,
            "deadline_misses": sum(r.get("deadline_misses") or 0 for r in flown),
            "late": sum(r.get("late") or 0 for r in flown),
            "safe_mode_ticks": sum(r.get("safe_mode_ticks") or 0 for r in flown),
            "ticks": sum(r.get("ticks") or 0 for r in flown)}


def _f(v: Any, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def print_fleet(rows: list[dict[str, Any]]) -> None:
    if len(rows) > 40:                     # a big fleet: the worst, the aggregate, the files
        rows_shown = sorted(rows, key=lambda r: -(r.get("rmse_altitude_m") or float("inf")))
        print(f"\nthe 20 UAVs of largest RMSE of {len(rows)} (all in fleet.csv):")
        _table(rows_shown[:20])
    else:
        _table(rows)
    a = aggregate(rows)
    print(f"fleet: {a['flown']}/{a['uavs']} flown, {a['stable']} stable; RMSE median "
          f"{_f(a['rmse_altitude_m_median'], '.2f')} m, max {_f(a['rmse_altitude_m_max'], '.2f')}"
          f" m; deadline misses {a['deadline_misses']} of {a['ticks']} ticks (late, not lost "
          f"by the relay: {a['late']}); safe-mode ticks {a['safe_mode_ticks']}")
    from cloudwing.common.metrics import rmse_note

    flown = [r for r in rows if r.get("rmse_altitude_m") is not None]
    if flown and all(rmse_note(r) for r in flown):
        print("  (no UAV's altitude reference changed in these flights: nothing to track yet, "
              "so a flight without loss reads an RMSE of 0)")


def _table(rows: list[dict[str, Any]]) -> None:
    print(f"\n{'UAV':<8} {'seed':>5} {'stable':>6} {'RMSE m':>7} {'ctl drop':>8} "
          f"{'sen drop':>8} {'missed':>6} {'late':>5} {'stalls':>6} {'safe':>5}")
    for r in rows:
        print(f"{r['uav_id']:<8} {r['seed']:>5} {_f(r.get('stable'), ''):>6} "
              f"{_f(r.get('rmse_altitude_m'), '.2f'):>7} "
              f"{_f(r.get('actuator_drop_rate'), '.1%'):>8} "
              f"{_f(r.get('sensor_drop_rate'), '.1%'):>8} "
              f"{_f(r.get('deadline_misses'), 'd'):>6} {_f(r.get('late'), 'd'):>5} "
              f"{_f(r.get('stalls'), 'd'):>6} {_f(r.get('safe_mode_ticks'), 'd'):>5}")
