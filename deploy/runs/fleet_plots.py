"""The PNG plots of a fleet run (``cloudwing fleet``): every UAV's altitude error over
time, deadline misses per UAV, and which Cloud commanded which UAV when."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def fleet_plots(run_dir: Path, rows: list[dict[str, Any]], trajectories: dict[str, Path],
                epochs: dict[str, dict[str, dict[str, int]]], Ts_s: float,
                served_by: dict[str, dict[int, str]] | None = None) -> list[Path]:
    """``trajectories``: uav id -> its .npz (common.tick_record); ``epochs``: uav id -> its
    summary's ``epochs``; ``served_by``: uav id -> epoch -> the Cloud (its name)."""
    from cloudwing.deploy.runs.plots import saver

    files: list[Path] = []
    save = saver(run_dir, files)      # before pyplot: it selects the Agg backend
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    for u, path in trajectories.items():
        if path.exists():
            d = np.load(path)
            ax.plot(d["t_s"], d["h_m"] - d["h_ref_m"], lw=0.6, alpha=0.7, label=u)
    ax.set(xlabel="time [s]", ylabel="h - h_ref [m]",
           title=f"Altitude error of every UAV ({len(trajectories)})")
    if len(trajectories) <= 12:
        ax.legend(fontsize=7, ncol=4)
    save(fig, "fleet_altitude_error.png")

    fig, ax = plt.subplots(figsize=(9, 3.5))
    ids = [r["uav_id"] for r in rows]
    ax.bar(range(len(ids)), [r.get("late") or r.get("deadline_misses") or 0 for r in rows])
    ax.set(xlabel="UAV", ylabel="ticks", title="Late control per UAV (deadline misses the "
           "relay did not cause; lockstep: deadline misses)")
    if len(ids) <= 40:
        ax.set_xticks(range(len(ids)), ids, rotation=90, fontsize=7)
    save(fig, "fleet_deadline_misses.png")

    fig, ax = plt.subplots(figsize=(9, max(2.5, 0.25 * len(ids) + 1)))
    names: list[str] = []
    for i, u in enumerate(ids):
        for e, span in sorted(epochs.get(u, {}).items(), key=lambda kv: int(kv[0])):
            label = (served_by or {}).get(u, {}).get(int(e), f"epoch {e}")
            if label not in names:
                names.append(label)
            c = plt.cm.tab10(names.index(label) % 10)
            ax.barh(i, (span["last_tick"] - span["first_tick"] + 1) * Ts_s,
                    left=span["first_tick"] * Ts_s, color=c)
    ax.set_yticks(range(len(ids)), ids, fontsize=7)
    ax.set(xlabel="time [s]", title="Which Cloud commanded which UAV when")
    handles = [plt.Rectangle((0, 0), 1, 1, color=plt.cm.tab10(i % 10)) for i in
               range(len(names))]
    ax.legend(handles, names, fontsize=7, loc="upper right")
    save(fig, "fleet_served_by.png")
    return files
