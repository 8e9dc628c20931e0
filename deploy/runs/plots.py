"""The PNG plots of ``cloudwing report``: altitude, pitch, elevator, drops, buffers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cloudwing.common.airframe import load_named_airframe
from cloudwing.deploy.runs.flightlog import FlightLog


def saver(out_dir: Path, files: list[Path]) -> Any:
    """``save(fig, name)``: write a figure as PNG into ``out_dir``, close it, list it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def save(fig: Any, name: str) -> None:
        p = out_dir / name
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files.append(p)
    return save


def plots(log: FlightLog, out_dir: Path, ticks: np.ndarray) -> list[Path]:
    """PNG plots of a recorded flight into ``out_dir``; the files written."""
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    t = ticks * log.scenario.flight.Ts_s
    T = "/uav/truth"
    act = load_named_airframe(log.scenario.flight.airframe).actuators
    limits = (act.position_min_deg, act.position_max_deg)
    files: list[Path] = []
    save = saver(out_dir, files)

    title = f"{log.scenario.name}, {log.cloud.controller}, seed {log.run.get('seed', '?')}"
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t, log.series(T, "h_ref_m", ticks), "k--", lw=1, label="h_ref")
    ax.plot(t, log.series(T, "h_m", ticks), label="h")
    ax.set(xlabel="time [s]", ylabel="altitude [m]", title=f"Altitude: {title}")
    ax.legend()
    ax.grid(alpha=0.3)
    save(fig, "altitude.png")

    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t, np.degrees(log.series("/cloud/references", "theta_ref_rad", ticks)), "k--",
            lw=1, label="theta_ref")
    ax.plot(t, np.degrees(log.series(T, "state.theta_rad", ticks)), label="theta")
    ax.set(xlabel="time [s]", ylabel="pitch [deg]", title="Pitch and its reference")
    ax.legend()
    ax.grid(alpha=0.3)
    save(fig, "pitch.png")

    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t, np.degrees(log.series("/uav/actuators", "u_a.elevator_rad", ticks)), lw=0.8,
            label="commanded (Ba output)")
    ax.plot(t, np.degrees(log.series(T, "state.elevator_rad", ticks)), lw=1,
            label="servo position")
    for s in limits:
        ax.axhline(s, color="r", ls=":", lw=1)
    ax.set(xlabel="time [s]", ylabel="elevator [deg]",
           title=f"Elevator (servo limits {limits[0]:g} to {limits[1]:g} deg)")
    ax.legend()
    ax.grid(alpha=0.3)
    save(fig, "elevator.png")

    fig, ax = plt.subplots(figsize=(9, 2.8))
    for row, (topic, field) in enumerate((("/cloud/estimate", "mu"),
                                          ("/uav/actuators", "ack"))):
        v = log.series(topic, field, ticks)
        lost = t[v == 0]
        ax.vlines(lost, row + 0.6, row + 1.4, lw=0.6)
    ax.set_yticks([1, 2], ["sensor", "control"])
    ax.set(xlabel="time [s]", title="Dropped packets per channel", ylim=(0.4, 2.6))
    save(fig, "drops.png")

    # Ba and Bc agree whenever the ACKs arrive, so one trace over the other hides it:
    # each on its own axis, and their difference (non-zero only when out of step) below
    ba = log.series("/uav/actuators", "ba_index", ticks)
    bc = log.series("/cloud/bc", "bc_index", ticks)
    fig, axes = plt.subplots(3, 1, figsize=(9, 5.6), sharex=True,
                             gridspec_kw={"height_ratios": [2, 2, 1.2]})
    axes[0].step(t, ba, where="post", color="tab:blue")
    axes[1].step(t, bc, where="post", color="tab:orange")
    axes[2].step(t, ba - bc, where="post", color="tab:red")
    for ax, lab in zip(axes, ("Ba index (UAV)", "Bc index (Cloud)", "Ba - Bc"), strict=True):
        ax.set_ylabel(lab, fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_title("Buffer index (0 = fresh packet); Ba - Bc is 0 while they agree")
    axes[2].set_xlabel("time [s]")
    save(fig, "buffer.png")
    return files
