"""Errors against the truth over time, one panel per component (matplotlib, `hybridd[plot]`).

Each panel: the position error (mm) of every pose, the RMS error its
covariance predicted beside it, and the stretches where the laser did not
constrain the object shaded: what an outage did, and whether the
covariance saw it coming. Written to a PNG with matplotlib's Agg backend
(no display needed).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

from hybridd.evaluation.against_truth import ComponentErrors

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # after the backend is chosen


def plot_errors(errors: list[ComponentErrors], path: Path) -> None:
    shown = [e for e in errors if len(e.t_ns)]
    t0 = min(int(e.t_ns[0]) for e in shown)
    fig, axes = plt.subplots(len(shown), 1, sharex=True, squeeze=False,
                             figsize=(11, 2.6 * len(shown)))  # fmt: skip
    for ax, e in zip(axes[:, 0], shown, strict=True):
        t_s = (e.t_ns - t0) * 1e-9
        ax.plot(t_s, e.pos_mm, lw=0.6, color="tab:blue", label="position error")
        ax.plot(t_s, e.predicted_pos_mm, lw=0.6, color="tab:orange", ls="--",
                label="predicted RMS (covariance)")  # fmt: skip
        off = np.asarray(e.group != "laser")
        if off.any():
            top = float(np.percentile(e.pos_mm, 99.5)) * 1.2 or 1.0
            ax.fill_between(t_s, 0, top, where=off, color="0.85", step="mid",
                            label="laser not constraining")  # fmt: skip
            ax.set_ylim(0, top)
        ax.set_ylabel("mm")
        ax.set_title(f"{e.object}/{e.component} against {e.body}", fontsize=9, loc="left")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("s since the first pose")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
