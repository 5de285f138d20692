"""Learning-curve figures from a run's metrics rows and the algorithm's curves."""

from __future__ import annotations

import io
import warnings
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

STYLES = {
    "main": dict(lw=2, marker="o", ms=3),
    "thin": dict(lw=1, alpha=0.6),
    "dashed": dict(lw=2, ls="--", marker="s", ms=3),
}


def _floats(rows, key):
    out = []
    for r in rows:
        v = r.get(key, "")
        out.append(float(v) if v not in ("", None) else float("nan"))
    return out


def plot_learning_curve(rows: list[dict], path: Path, title: str, curves: Sequence, x: str = "samples",
                        x_label: str = "samples (rollouts)") -> None:
    """One panel per distinct `curve.panel`, each curve's column against column `x`.

    Curves whose column is absent from the rows are skipped; a panel whose values are all
    positive is drawn on a log scale. The PNG is written atomically (`rundir.write_bytes`),
    and matplotlib's warnings (an all-NaN curve, a degenerate axis) stay out of stderr.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        png = _figure(rows, title, curves, x, x_label)
    if png is not None:
        from policysearch import rundir

        rundir.write_bytes(path, png)


def _figure(rows, title, curves, x, x_label) -> bytes | None:
    """The learning curve as PNG bytes (None: nothing to plot)."""
    if not rows:
        return
    present = [c for c in curves if c.column in rows[0]]
    panels = list(dict.fromkeys(c.panel for c in present))
    if not panels:
        return
    xs = _floats(rows, x)
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4), constrained_layout=True, squeeze=False)
    for ax, panel in zip(axes[0], panels):
        values, mains = [], 0
        for c in (c for c in present if c.panel == panel):
            ys = _floats(rows, c.column)
            values += [y for y in ys if y == y]
            # a column measured only every few iterations (absent in between) is drawn as a line
            # through its measurements; a measured nan (e.g. every walker rollout fell) stays a gap
            measured = [r.get(c.column, "") not in ("", None) for r in rows]
            cx = [a for a, m in zip(xs, measured) if m]
            ys = [b for b, m in zip(ys, measured) if m]
            style = dict(STYLES.get(c.style, STYLES["main"]))
            if c.style == "main":
                mains += 1
                if mains == 1:  # a panel's first main curve is black; the others take the colour cycle
                    style["color"] = "k"
            ax.plot(cx, ys, label=c.label, **style)
        ax.set_xlabel(x_label)
        ax.set_ylabel(panel)
        if values and min(values) > 0:
            ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=120, format="png")
    plt.close(fig)
    return buf.getvalue()
