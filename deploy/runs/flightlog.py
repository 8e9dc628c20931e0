"""A recorded flight read back: the files of a run merged into one per-tick timeline.

Shared by ``cloudwing report`` and ``cloudwing replay``.  Accepts a run directory (all
``*.mcap`` in it) or one MCAP file (a node's, or the all-in-one file of ``cloudwing sim
--mcap``).  A file cut short by a killed process is read up to its last complete chunk.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cloudwing.common.errors import CloudwingError
from cloudwing.common.recorder import (
    CUT_SHORT_META,
    DROPPED_META,
    FIELDS_SUFFIX,
    UNFINISHED_META,
    RecordingError,
    finished,
    iter_file,
    read_metadata,
)
from cloudwing.common.scenario import Scenario
from cloudwing.common.settings import build


@dataclass
class FlightLog:
    files: list[Path]
    scenario: Scenario
    profile: dict[str, Any]
    run: dict[str, str]
    raw: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    signals: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    keys: dict[str, str] = field(default_factory=dict)
    truncated: list[str] = field(default_factory=list)
    incomplete: dict[str, int] = field(default_factory=dict)   # file -> messages dropped
    unfinished: list[str] = field(default_factory=list)   # files of a node that died
    meta: dict[str, dict[str, str]] = field(default_factory=dict)   # every file's metadata
    # the Cloud's own scenario where its file holds another than the UAV's (nodes started
    # by hand with other flags): what `replay --rerun-cloud` must re-run it with
    cloud_scenario: Scenario | None = None

    @property
    def source(self) -> Path:
        """What was read, for a message: the run directory, or the one file."""
        return self.files[0].parent if len(self.files) > 1 else self.files[0]

    @property
    def cloud(self) -> Scenario:
        """The scenario the Cloud flew: its controller, N_B and design (the UAV's unless
        the Cloud's file holds another)."""
        return self.cloud_scenario or self.scenario

    def by_tick(self, topic: str) -> dict[int, dict[str, Any]]:
        return {m["tick"]: m for m in self.signals.get(topic, [])}

    def series(self, topic: str, path: str, ticks: np.ndarray) -> np.ndarray:
        """One field (``a.b`` for nested) of a signal channel per tick; NaN where absent."""
        table = self.by_tick(topic)
        out = np.full(len(ticks), np.nan)
        parts = path.split(".")
        for i, k in enumerate(ticks.tolist()):
            m = table.get(k)
            if m is None:
                continue
            v: Any = m
            for p in parts:
                v = v.get(p) if isinstance(v, dict) else None
            if isinstance(v, bool):
                v = float(v)
            out[i] = np.nan if v is None else v
        return out


def mcap_files(target: str | Path) -> list[Path]:
    p = Path(target)
    if p.is_dir():
        # a hot standby's recording is another Cloud of the same ticks: read it on its own
        # (report RUN/standby.mcap), not merged with the primary's
        files = sorted(f for f in p.glob("*.mcap") if f.name != "standby.mcap")
        if not files:
            raise CloudwingError(f"{p}: no .mcap files in this run directory")
        return files
    if not p.exists():
        raise CloudwingError(f"{p}: no such file or directory")
    return [p]


def _uav_first(meta: dict[str, dict[str, str]],
               by_file: dict[str, dict[str, dict[str, str]]]) -> None:
    """The UAV's scenario and run records, where its file is among them: it is the flight's
    clock, so its duration is the flight's.  Nodes started by hand may have been given
    different ones (a relay left at 60 s, a UAV at 30): said, not silently mixed."""
    uav = by_file.get("uav.mcap")
    if not uav or "scenario" not in uav:
        return
    meta.update({k: v for k, v in uav.items() if k in ("scenario", "run")})
    other = [name for name, m in by_file.items() if name != "uav.mcap"
             and "scenario" in m and m["scenario"] != uav["scenario"]]
    if other:
        print(f"warning: {', '.join(other)} flew another scenario than uav.mcap (different "
              "flags when the nodes were started?); the flight's length and verdict are "
              "the UAV's (a re-run of the Cloud takes the Cloud's own)", file=sys.stderr)


def load(target: str | Path) -> FlightLog:
    files = mcap_files(target)
    raw: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    signals: dict[str, list[dict[str, Any]]] = defaultdict(list)
    keys: dict[str, str] = {}
    meta: dict[str, dict[str, str]] = {}
    truncated: list[str] = []
    unfinished: list[str] = []
    incomplete: dict[str, int] = {}
    by_file: dict[str, dict[str, dict[str, str]]] = {}
    for f in files:
        n = 0
        try:
            for topic, enc, t_ns, data, chmeta in iter_file(f):
                n += 1
                if enc == "json":
                    if topic.endswith(FIELDS_SUFFIX):   # packets decoded again: views only
                        continue
                    signals[topic].append(json.loads(data))
                elif enc != "msgpack":       # well-known schemas (map, 3D, logs): views only
                    continue
                else:
                    raw[topic].append((t_ns, data))
                    if "zenoh_key" in chmeta:
                        keys[topic] = chmeta["zenoh_key"]
        except RecordingError as exc:
            raise CloudwingError(str(exc)) from None
        file_meta = read_metadata(f)
        by_file[f.name] = file_meta
        for k, v in file_meta.items():
            meta.setdefault(k, v)
        if DROPPED_META in file_meta:
            n_dropped = str(file_meta[DROPPED_META].get("messages", ""))
            incomplete[f.name] = int(n_dropped) if n_dropped.isdigit() else 0
            print(f"warning: {f} is incomplete: its recorder dropped "
                  f"{n_dropped or 'some'} messages (the writer could not keep up)",
                  file=sys.stderr)
        if UNFINISHED_META in file_meta:
            unfinished.append(f.name)
            print(f"warning: {f} is unfinished: "
                  f"{file_meta[UNFINISHED_META].get('reason', 'its node died')}",
                  file=sys.stderr)
        if CUT_SHORT_META in file_meta:
            truncated.append(f.name)
            print(f"warning: {f} was cut short: "
                  f"{file_meta[CUT_SHORT_META].get('reason', 'its writer was killed')}",
                  file=sys.stderr)
        elif not finished(f):
            truncated.append(f.name)
            print(f"warning: {f} was cut short (its writer did not finish it: killed?); read "
                  f"{n} messages up to its last complete chunk (`cloudwing recover {f}` "
                  "makes a finished file of it)", file=sys.stderr)
    _uav_first(meta, by_file)
    if "scenario" not in meta:
        raise CloudwingError(f"{files[0]}: not a cloudwing recording (no scenario metadata)")
    sc = build(Scenario, json.loads(meta["scenario"]["json"]), f"{files[0]} (scenario)")
    profile = json.loads(meta.get("profile", {}).get("json", "{}"))
    own = by_file.get("cloud.mcap", {}).get("scenario")
    cloud_sc = build(Scenario, json.loads(own["json"]), "cloud.mcap (scenario)") \
        if own is not None and own != meta["scenario"] else None
    return FlightLog(files=files, scenario=sc, profile=profile, run=meta.get("run", {}),
                     raw=dict(raw), signals=dict(signals), keys=keys, truncated=truncated,
                     incomplete=incomplete, unfinished=unfinished,
                     meta=meta, cloud_scenario=cloud_sc)
