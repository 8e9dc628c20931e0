"""The campaigns' PNG figures, drawn from their summaries (and, for trajectories, rows).

One function per figure, each taking the summary :func:`deploy.experiments.paper.summarise`
made and the path to write; matplotlib is imported only here, with the Agg backend.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cloudwing.deploy.experiments.engine import THRESHOLD_FRACTION
from cloudwing.deploy.experiments.paper import PAPER, VARIANT_CAMPAIGNS, VariantCampaign, rate_of

Rows = list[dict[str, Any]]


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path


def _unstable_fraction(ax: Any, table: Rows, label: str) -> None:
    """A by-rate table's unstable fraction against the rate, with its 95 % intervals."""
    f = [r["unstable_fraction"] for r in table]
    err = [[fi - r["ci_low"] for fi, r in zip(f, table, strict=True)],
           [r["ci_high"] - fi for fi, r in zip(f, table, strict=True)]]
    ax.errorbar([r["rate"] for r in table], f, yerr=err, marker="o", ms=3, capsize=2,
                label=label)


def fig2(summary: dict[str, Any], path: Path) -> Path:
    """Unstable fraction (with 95 % intervals) and median RMSE against the dropout rate."""
    fig, ax = _plt().subplots(1, 2, figsize=(12, 4.5))
    for c in summary["controllers"]:
        t = summary["tables"][c]
        _unstable_fraction(ax[0], t, c)
        ax[1].plot([r["rate"] for r in t], [r["rmse_median_stable_m"] or np.nan for r in t],
                   marker="o", ms=3, label=c)
    ax[0].axhline(THRESHOLD_FRACTION, color="k", ls=":", lw=1)
    ax[0].set(xlabel="dropout rate (both channels)", ylabel="unstable fraction of seeds",
              title=f"Fig. 2: stability vs dropout ({summary['seeds']} seeds, 95 % CI)")
    ax[1].set(xlabel="dropout rate (both channels)", ylabel="altitude RMSE [m]",
              title="median RMSE of the stable flights")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    return _save(fig, path)


CLASS_COLOURS = {"pitch": "tab:red", "roll": "tab:blue", "airspeed": "tab:orange",
                 "altitude": "tab:green", "final_window": "tab:purple",
                 "non_finite": "black", "stopped": "tab:gray", "unknown": "tab:gray"}


def fig2_failures(summary: dict[str, Any], path: Path) -> Path:
    """What failed first in the unstable flights: one panel per controller, a stacked bar
    per rate (issue #12)."""
    ctrls = summary["controllers"]
    fig, axes = _plt().subplots(1, len(ctrls), figsize=(3.2 * len(ctrls), 3.6), sharey=True,
                                squeeze=False)
    rates = summary["rates"]
    for ax, c in zip(axes[0], ctrls, strict=True):
        any_ = _stacked_failures(ax, summary.get("failures", {}).get(c, {}), rates)
        ax.set(title=c, xlabel="dropout rate", xlim=(min(rates) - 0.05, max(rates) + 0.05))
        ax.grid(alpha=0.3, axis="y")
        if any_:
            ax.legend(fontsize=7, loc="upper left")
    axes[0][0].set_ylabel(f"unstable seeds (of {summary['seeds']})")
    fig.suptitle("Fig. 2: what failed first in each unstable flight", fontsize=10)
    return _save(fig, path)


def fig3(summary: dict[str, Any], rows: Rows, path: Path) -> Path:
    """One panel per rate: every controller's altitude and the reference."""
    rates = summary["rates"]
    dt = summary["trajectory_step_s"]
    fig, axes = _plt().subplots(len(rates), 1, figsize=(10, 3.6 * len(rates)), squeeze=False)
    for ax, rate in zip(axes[:, 0], rates, strict=True):
        ref = None
        for r in rows:
            if rate_of(r) != rate:
                continue
            t = np.arange(len(r["h_m"])) * dt
            ax.plot(t, r["h_m"], lw=1, label=f"{r['controller']} (RMSE "
                    f"{r['rmse_altitude_m']:.2f} m{'' if r['stable'] else ', unstable'})")
            ref = (t, r["h_ref_m"])
        if ref is not None:
            ax.plot(*ref, "k--", lw=1, label="reference")
        ax.set(xlabel="time [s]", ylabel="altitude [m]", title=f"{rate:.0%} dropout")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, path)


def _fig4_mean_trajectories(ax: Any, summary: dict[str, Any], rows: Rows) -> None:
    dt = summary["trajectory_step_s"]
    c0 = summary["controllers"][0]
    for rate in summary["rates"]:
        hs = [r["h_m"] for r in rows if r["group"] == c0 and rate_of(r) == rate and r["stable"]]
        n = min((len(h) for h in hs), default=0)
        if n:
            ax.plot(np.arange(n) * dt, np.mean([h[:n] for h in hs], axis=0), lw=1,
                    label=f"{rate:.0%} ({len(hs)} stable runs)")
    ref = next((r["h_ref_m"] for r in rows if r["group"] == c0), None)
    if ref is not None:
        ax.plot(np.arange(len(ref)) * dt, ref, "k--", lw=1, label="reference")
    ax.set(xlabel="time [s]", ylabel="altitude [m]",
           title=f"Fig. 4: mean trajectory of the stable Monte Carlo runs ({c0})")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)


def fig4(summary: dict[str, Any], rows: Rows, path: Path) -> Path:
    """Mean stable trajectory per rate; RMSE and instabilities per rate and controller."""
    fig = _plt().figure(figsize=(12, 8))
    _fig4_mean_trajectories(fig.add_subplot(2, 1, 1), summary, rows)
    bl, br = fig.add_subplot(2, 2, 3), fig.add_subplot(2, 2, 4)
    ctrls, rates, runs = summary["controllers"], summary["rates"], summary["runs"]
    width = 0.8 / len(ctrls)
    for i, c in enumerate(ctrls):
        t = summary["tables"][c]
        x = np.arange(len(t)) + i * width
        bl.bar(x, [r["rmse_mean_stable_m"] or 0 for r in t], width,
               yerr=[r["rmse_std_stable_m"] or 0 for r in t], label=c, capsize=2)
        br.bar(x, [r["unstable"] for r in t], width, label=f"{c} (cloudwing)")
    if runs == PAPER.fig4_runs:
        br.plot(np.arange(len(rates)), [np.nan if p is None else p for p in summary["paper"]],
                "r*", ms=12, label="paper")
    for a in (bl, br):
        a.set_xticks(np.arange(len(rates)) + width * (len(ctrls) - 1) / 2,
                     [f"{r:.0%}" for r in rates])
        a.legend(fontsize=8)
        a.grid(alpha=0.3, axis="y")
    bl.set(ylabel="altitude RMSE [m] (stable runs)", title="RMSE, mean +- std")
    br.set(ylabel=f"unstable runs of {runs}", title="instabilities")
    return _save(fig, path)


STYLES = {"mpc": "-", "lqg-hold": "--"}     # the controller by line style, the variant by colour


def variants(summary: dict[str, Any], camp: VariantCampaign, path: Path) -> Path:
    """Small multiples: one panel per kind of variant (few lines each, so every line is
    told apart by colour and style); the unstable fraction against the rate, or for the
    burst variants (one rate each) against the mean burst length."""
    panels: list[tuple[str, list[Any]]] = []
    for kind in dict.fromkeys(v.kind for v in camp.variants):
        vs = [v for v in camp.find(kind) if v.key in summary["tables"]]
        if len(vs) > 4 and kind != "burst":           # too many lines: one panel per controller
            for c in dict.fromkeys(v.controller for v in vs):
                panels.append((kind, [v for v in vs if v.controller == c]))
        elif vs:
            panels.append((kind, vs))
    ncol = min(3, len(panels))
    nrow = (len(panels) + ncol - 1) // ncol
    fig, axes = _plt().subplots(nrow, ncol, figsize=(5.2 * ncol, 3.6 * nrow), squeeze=False)
    flat = list(axes.ravel())
    for ax, (kind, vs) in zip(flat, panels, strict=False):
        if kind == "burst":
            lines: dict[tuple[str, float], list[tuple[float, float]]] = {}
            for v in vs:
                t = summary["tables"].get(v.key, [])
                if t and v.burst is not None:
                    lines.setdefault((v.controller, v.burst.loss), []).append(
                        (v.burst.mean_ticks, t[0]["unstable_fraction"]))
            for i, ((ctrl, loss), pts) in enumerate(sorted(lines.items())):
                x, y = zip(*sorted(pts), strict=True)
                ax.plot(x, y, marker="o", ms=4, ls=STYLES.get(ctrl, ":"), color=f"C{i}",
                        label=f"{ctrl}, mean loss {loss:.0%}")
            ax.set(xlabel="mean burst length [ticks]")
        else:
            for i, v in enumerate(vs):        # lines that coincide stay visible: each is
                t = summary["tables"].get(v.key, [])    # thinner, with its own marker
                ax.plot([r["rate"] for r in t], [r["unstable_fraction"] for r in t],
                        marker="osD^v"[i % 5], ms=6 - i, lw=2.6 - 0.5 * i,
                        ls=STYLES.get(v.controller, ":"), color=f"C{i % 10}",
                        label=f"{v.controller}: {v.label}")
            ax.set(xlabel="dropout rate")
        ctrls = sorted({v.controller for v in vs})
        what = vs[0].what if len({v.what for v in vs}) == 1 else kind.replace("_", " ")
        ax.set(title=what + (f" ({ctrls[0]})" if len(ctrls) == 1 and len(panels) > 1 else ""),
               ylabel="unstable fraction", ylim=(-0.03, 1.03))
        ax.title.set_fontsize(9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for extra in flat[len(panels):]:
        extra.axis("off")
    fig.suptitle(f"{summary['title']} ({summary['seeds']} seeds per point)", fontsize=11)
    return _save(fig, path)


def _stacked_failures(ax: Any, by: dict[str, dict[str, int]], rates: list[float]) -> bool:
    """Stacked bars of failure classes per rate; True if any."""
    bottom = np.zeros(len(rates))
    for cls, colour in CLASS_COLOURS.items():
        n = np.array([by.get(f"{r:.2f}", {}).get(cls, 0) for r in rates], float)
        if n.any():
            ax.bar(rates, n, width=0.035, bottom=bottom, color=colour, label=cls)
            bottom += n
    return bool(bottom.any())


def readings(summary: dict[str, Any], path: Path) -> Path:
    """One panel per reading: the unstable fraction of Fig. 2's two controllers against
    the rate; a last panel: Fig. 4's unstable runs per reading beside the paper's."""
    rs = summary["readings"]
    ncol = 4
    nrow = (len(rs) + 1 + ncol - 1) // ncol
    fig, axes = _plt().subplots(nrow, ncol, figsize=(4.2 * ncol, 3.4 * nrow), squeeze=False)
    flat = list(axes.ravel())
    for ax, r in zip(flat, rs, strict=False):
        for c in summary["controllers"]:
            _unstable_fraction(ax, summary["tables"][f"{r['key']}/{c}"], c)
        ax.axhline(THRESHOLD_FRACTION, color="k", ls=":", lw=1)
        ax.set(title=r["label"], xlabel="dropout rate", ylim=(-0.03, 1.03))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    for row_axes in axes:
        row_axes[0].set_ylabel(f"unstable fraction ({summary['seeds']} seeds)")
    ax = flat[len(rs)]
    mc = summary["mc_rates"]
    width = 0.8 / (len(rs) + 1)
    for i, r in enumerate(rs):
        t = summary["tables"][f"{r['key']}/mc"]
        ax.bar(np.arange(len(mc)) + i * width, [row["unstable"] for row in t], width,
               label=r["label"])
    ax.bar(np.arange(len(mc)) + len(rs) * width, [n for _, n in PAPER.fig4_unstable], width,
           color="k", label="paper")
    ax.set_xticks(np.arange(len(mc)) + width * len(rs) / 2, [f"{x:.0%}" for x in mc])
    ax.set(title=f"Fig. 4: unstable of {summary['runs']} Monte Carlo runs (mpc)",
           xlabel="dropout rate")
    ax.legend(fontsize=6, ncol=2)
    ax.grid(alpha=0.3, axis="y")
    for extra in flat[len(rs) + 1:]:
        extra.axis("off")
    fig.suptitle("The paper's Fig. 2 and Fig. 4 under each reading", fontsize=11)
    return _save(fig, path)


def readings_failures(summary: dict[str, Any], path: Path) -> Path:
    """What failed first: a row per controller, a column per reading, stacked bars."""
    rs, ctrls, rates = summary["readings"], summary["controllers"], summary["rates"]
    fig, axes = _plt().subplots(len(ctrls), len(rs), figsize=(2.6 * len(rs), 2.8 * len(ctrls)),
                                sharey=True, squeeze=False)
    for i, c in enumerate(ctrls):
        for j, r in enumerate(rs):
            ax = axes[i][j]
            if _stacked_failures(ax, summary["failures"].get(f"{r['key']}/{c}", {}), rates):
                ax.legend(fontsize=6, loc="upper left")
            ax.set(title=f"{c}, {r['label']}", xlim=(min(rates) - 0.05, max(rates) + 0.05))
            ax.title.set_fontsize(8)
            ax.grid(alpha=0.3, axis="y")
        axes[i][0].set_ylabel(f"unstable of {summary['seeds']}")
    fig.suptitle("What failed first in each unstable flight, per reading", fontsize=10)
    return _save(fig, path)


def plot(name: str, summary: dict[str, Any], rows: Rows, out: Path) -> list[Path]:
    """The figures of campaign ``name``, written into ``out``."""
    path = out / f"{name}.png"
    if name == "fig2":
        return [fig2(summary, path), fig2_failures(summary, out / "fig2_failures.png")]
    if name == "fig3":
        return [fig3(summary, rows, path)]
    if name == "fig4":
        return [fig4(summary, rows, path)]
    if name == "readings":
        return [readings(summary, path), readings_failures(summary, out / "readings_failures.png")]
    from cloudwing.common.scenario import load_scenario

    camp = VARIANT_CAMPAIGNS[name](load_scenario(summary["scenario"]))
    return [variants(summary, camp, path)]
