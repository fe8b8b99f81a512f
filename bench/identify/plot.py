"""The validation plot: per log and channel, measured against the start rig and the fitted rig
simulated with the same commands, NRMSE before -> after in each title, and the first peak of mq
measured vs predicted marked."""
from __future__ import annotations

import numpy as np

from .logdata import CHANNELS
from .procedure import Identification

_UNITS = {"acc_mq": "mq acc (m/s²)", "acc_ms": "ms acc (m/s²)", "acc_mns": "mns acc (m/s²)",
          "force": "damper force (N)", "stroke": "stroke (m)"}


def plot_validation(idn: Identification, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(idn.logs)
    fig, ax = plt.subplots(len(CHANNELS), n, sharex="col", squeeze=False,
                           figsize=(5.5 * n, 2.3 * len(CHANNELS)))
    for j, (lg, row) in enumerate(zip(idn.logs, idn.validation)):
        ti = idn.model_free[lg.path]["impact"]["time_s"]
        sel = lg.t >= ti - 0.02
        for i, k in enumerate(CHANNELS):
            a = ax[i][j]
            a.plot(lg.t[sel], lg.channels[k][sel], color="0.55", lw=1.4, label="measured")
            a.plot(lg.t[sel], idn.sims["start"][j][k][sel], "--", color="tab:orange", lw=0.9,
                   label="start rig")
            a.plot(lg.t[sel], idn.sims["fitted"][j][k][sel], color="tab:blue", lw=0.9,
                   label="fitted rig")
            b, f = row["nrmse_start"][k], row["nrmse_fitted"][k]
            a.set_title(f"{k}: NRMSE {b:.4f} -> {f:.4f}" if b is not None else k, fontsize=8)
            a.set_ylabel(_UNITS[k], fontsize=8)
            a.grid(True, alpha=0.3)
        pm, pp = row["first_peak_measured_mps2"], row["first_peak_predicted_mps2"]
        if pm is not None and pp is not None:
            a = ax[0][j]
            y = lg.channels["acc_mq"][sel]
            sign = 1.0 if np.nanmax(y) >= -np.nanmin(y) else -1.0  # the peak is |acc|
            for v, c in ((pm, "0.3"), (pp, "tab:blue")):
                a.axhline(sign * v, color=c, lw=0.6, ls=":")
            a.text(0.98, 0.95, f"first peak {pm:.2f} measured, {pp:.2f} predicted "
                   f"({100 * row['first_peak_error']:+.2f} %)", transform=a.transAxes,
                   ha="right", va="top", fontsize=7)
        ax[0][j].legend(fontsize=7, loc="lower right")
        ax[-1][j].set_xlabel("time since release (s)\n" + _wrap(
            f"{lg.path} ({lg.controller}, {lg.actuator})", 5.5, 7), fontsize=7)
    # wrapped to the figure's width (one log's column is narrower than six fitted values),
    # a value never parted from its name (a no-break space)
    fig.suptitle(_wrap("bench-identify: " + ", ".join(f"{k}\u00a0{v:.4g}" for k, v in
                                                       idn.fit.values.items()), 5.5 * n, 9),
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _wrap(text: str, inches: float, points: float) -> str:
    """`text` in lines that fit `inches` at `points` (a character ~0.55 em wide)."""
    import textwrap
    return "\n".join(textwrap.wrap(text, max(20, int(inches * 72 / (0.55 * points)))))
