"""Run directories: every file of one flight in one place, self-describing.

``runs/<YYYYmmdd-HHMMSS>/`` by default (``--out DIR`` to choose) holds ``uav.mcap``,
``cloud.mcap``, ``relay.mcap``, each node's ``<node>.summary.json`` and log, and the
``scenario.json`` and ``profile.json`` the flight actually used (also inside every MCAP
file as metadata, so a single file is self-describing too).
"""

from __future__ import annotations

import contextlib
import json
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from cloudwing.common.errors import ConfigError
from cloudwing.common.recorder import COMPRESSION, Recorder
from cloudwing.common.scenario import Scenario, scenario_table
from cloudwing.netem.profile import Profile


def default_run_dir() -> Path:
    return Path("runs") / datetime.now().strftime("%Y%m%d-%H%M%S")


def run_metadata(sc: Scenario, profile: Profile, node: str, timing: str, seed: int,
                 uav_id: str, time_origin_ns: int = 0) -> dict[str, dict[str, str]]:
    """The metadata records of a node's file; ``time_origin_ns``: what its log times count
    from (0: they are the wall clock)."""
    return {"scenario": {"json": json.dumps(scenario_table(sc))},
            "profile": {"json": json.dumps(profile.to_table())},
            "run": {"node": node, "timing": timing, "seed": str(seed), "uav_id": uav_id,
                    "started_ns": str(time.time_ns()), "time_origin_ns": str(time_origin_ns)}}


def write_run_files(run_dir: Path, sc: Scenario, profile: Profile) -> list[Path]:
    """The run's scenario.json and profile.json, unless there; what it made (the folder
    too, if it was not there)."""
    made = [d for d in (*reversed(run_dir.parents), run_dir) if not d.is_dir()]
    run_dir.mkdir(parents=True, exist_ok=True)
    for name, table in (("scenario.json", scenario_table(sc)), ("profile.json",
                                                                profile.to_table())):
        p = run_dir / name
        if not p.exists():
            p.write_text(json.dumps(table, indent=2) + "\n")
            made.append(p)
    return made


ORIGIN_FILE = "time_origin_ns"


def run_time_origin(run_dir: Path, made: list[Path] | None = None) -> int:
    """The real time (ns) the virtual times of a lockstep run count from: the first node
    to record in ``run_dir`` writes it (and adds it to ``made``), the others read it, so
    the nodes' logs line up."""
    p = run_dir / ORIGIN_FILE
    now = time.time_ns()
    try:
        with p.open("x") as fh:            # O_EXCL: exactly one node writes it
            fh.write(f"{now}\n")
        if made is not None:
            made.append(p)
        return now
    except FileExistsError:
        for _ in range(100):               # its writer may still be writing the line
            text = p.read_text().strip()
            if text.isdigit():
                return int(text)
            time.sleep(0.01)
        return now


def compression_of(args: Any, recording: bool) -> str:
    """``--compression``, or the default; refused where nothing is recorded (a flag that
    would be ignored silently)."""
    chosen = getattr(args, "compression", None)
    if chosen is not None and not recording:
        raise ConfigError("command line", "--compression", "names how recordings are "
                          "compressed, and this records nothing (--no-record, or sim "
                          "without --mcap)")
    return chosen or COMPRESSION


def compression_argv(args: Any) -> list[str]:
    """``--compression`` as given, for the nodes a launcher starts (none: theirs)."""
    chosen = getattr(args, "compression", None)
    return [] if chosen is None else ["--compression", chosen]


def recorder_for(args: Any, node: str, sc: Scenario, profile: Profile, timing: str,
                 uav_id: str, stem: str | None = None) -> Any:
    """The node's recorder from ``--out``/``--mcap``/``--no-record``, behind a live view
    with ``--live-view`` (a :class:`common.live.Tee`); ``stem`` names the file (default
    the node: a hot standby's is ``standby.mcap``, beside ``cloud.mcap``)."""
    live_ep = getattr(args, "live_view", None)
    record = not getattr(args, "no_record", False)
    compression = compression_of(args, record)
    if not record and not live_ep:
        return None
    rec = None
    origin = 0 if timing == "realtime" else time.time_ns()
    if record:
        if getattr(args, "mcap", None):
            path = Path(args.mcap)
            run_dir = path.parent
        else:
            run_dir = Path(args.out) if getattr(args, "out", None) else default_run_dir()
            path = run_dir / f"{stem or node}.mcap"
        made = write_run_files(run_dir, sc, profile)
        origin = 0 if timing == "realtime" else run_time_origin(run_dir, made)
        fresh = not path.exists()
        rec = Recorder(path, node, metadata=run_metadata(sc, profile, node, timing,
                                                         sc.network.seed, uav_id, origin),
                       time_origin_ns=origin, lossless=timing != "realtime",
                       compression=compression)
        rec.made = [*made, *([path] if fresh else [])]   # for discard_unflown
    from cloudwing.common.channels import register

    out: Any = rec
    if live_ep:
        from cloudwing.common.live import LiveView, Tee

        out = Tee(rec, LiveView(live_ep, node, origin))
    register(out, node, uav_id)
    return out


def discard_unflown(recs: list[Any]) -> None:
    """A node that stopped before its first tick (no router, no peers): the files and
    folders its recorders made for this run go again, so a failed start leaves no run
    directory behind that ``report`` cannot read.  Only what this process made, and a
    folder only once it is empty (another node's files keep it)."""
    for r in recs:
        made = getattr(getattr(r, "rec", r), "made", None) or []
        for p in reversed(made):            # files first, their folder last
            with contextlib.suppress(OSError):
                p.rmdir() if p.is_dir() else p.unlink()


def fleet_members(target: str | Path) -> list[Path] | None:
    """The per-UAV run directories of a fleet run (``cloudwing fleet``'s ``--out``), or
    None when ``target`` is not one."""
    p = Path(target)
    if not (p.is_dir() and (p / "fleet.json").is_file()):
        return None
    return sorted((d for d in p.iterdir() if d.is_dir() and any(d.glob("*.mcap"))),
                  key=lambda d: (len(d.name), d.name))
