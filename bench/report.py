"""Plots of drop runs: mq acceleration around impact, stroke, damper force, valve current."""
from __future__ import annotations

import numpy as np


def plot_runs(runs: list[dict], path: str, title: str | None = None) -> None:
    """`runs`: dicts with label, t, acc_mq (kinematic), stroke, force, current, impact_time_s,
    f_q. The mq panel is zoomed on [impact - 0.05 s, impact + 2/f_q] (the paper's Figs 10-12)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(4, 1, sharex=True, figsize=(9, 10))
    lo = hi = None
    for r in runs:
        t = np.asarray(r["t"], float)
        if t.size == 0:
            continue
        lbl = r["label"]
        ax[0].plot(t, r["acc_mq"], lw=1, label=lbl)
        ax[1].plot(t, np.asarray(r["stroke"]) * 1e3, lw=1, label=lbl)
        ax[2].plot(t, r["force"], lw=1, label=lbl)
        ax[3].plot(t, r["current"], lw=1, label=lbl)
        ti = r.get("impact_time_s")
        if ti is not None:
            for a in ax:
                a.axvline(ti, ls="--", color="r", lw=0.6)
            a_lo, a_hi = ti - 0.05, ti + 2.0 / r["f_q"]
            lo = a_lo if lo is None else min(lo, a_lo)
            hi = a_hi if hi is None else max(hi, a_hi)
    if lo is not None:
        ax[0].set_xlim(lo, hi)
    ax[0].set_ylabel("mq acceleration (m/s²)")
    ax[1].set_ylabel("stroke (mm)")
    ax[2].set_ylabel("damper force (N)")
    ax[3].set_ylabel("valve current (mA)")
    ax[3].set_xlabel("time since release (s)")
    for a in ax:
        a.grid(True, alpha=0.3)
    if ax[0].get_legend_handles_labels()[0]:  # a run refused before release has no trace
        ax[0].legend(loc="upper right", fontsize=8)
    if title:
        ax[0].set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
