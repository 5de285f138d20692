"""Learning-curve figures from a run's metrics rows."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _floats(rows, key):
    out = []
    for r in rows:
        v = r.get(key, "")
        out.append(float(v) if v not in ("", None) else float("nan"))
    return out


def plot_learning_curve(rows: list[dict], path: Path, title: str, metric_name: str) -> None:
    """Task metric and total cost against samples, per condition and averaged."""
    if not rows:
        return
    samples = _floats(rows, "samples")
    conds = sorted({k.split("/")[0] for k in rows[0] if k.startswith("cond") and k.endswith("/metric")})
    fig, (ax_m, ax_c) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for c in conds:
        ax_m.plot(samples, _floats(rows, f"{c}/metric"), lw=1, alpha=0.6, label=c)
        ax_c.plot(samples, _floats(rows, f"{c}/cost"), lw=1, alpha=0.6, label=c)
    ax_m.plot(samples, _floats(rows, "metric"), "k-o", ms=3, lw=2, label="mean")
    if rows[0].get("policy/train_metric") not in (None, ""):  # a learned policy's own rollouts
        ax_m.plot(samples, _floats(rows, "policy/train_metric"), "b-s", ms=3, lw=2, label="policy, train")
        ax_m.plot(samples, _floats(rows, "policy/test_metric"), "r--s", ms=3, lw=2, label="policy, test")
    ax_c.plot(samples, _floats(rows, "cost"), "k-o", ms=3, lw=2, label="mean")
    for ax, name in ((ax_m, metric_name), (ax_c, "total cost")):
        ax.set_xlabel("samples (rollouts)")
        ax.set_ylabel(name)
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.savefig(path, dpi=120)
    plt.close(fig)
