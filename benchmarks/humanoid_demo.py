"""humanoid-run's demonstration and its stabilized controller, measured: how far the controller
u = U + K (x - X) + noise runs before falling, on flat ground (where it was planned) and on the
training and test terrains (docs/design.md, "The humanoid's demonstration").

    python benchmarks/humanoid_demo.py [--samples 5] [--action-std 0.02]

The results page (`python benchmarks/results.py`) calls `part`.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np
from rich.console import Console
from rich.table import Table

import policysearch  # noqa: F401  (float64)
from policysearch import tasks
from policysearch.sampler import LinearGaussianPolicy, LockstepSampler

NOISE_FREE = 1e-9  # the sampler's Gaussian controller needs a positive variance


def rollouts(task, conditions, action_std: float, samples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Distance before falling [len(conditions) * samples] (the task's metric) and fell [same]."""
    ctrl = task.demo_controller(action_std=action_std)
    policy = LinearGaussianPolicy.shared(ctrl, len(conditions))
    traj = LockstepSampler().sample(task, policy, conditions, samples, jax.random.PRNGKey(seed))
    dist = np.concatenate([task.metric(traj.X[i], traj.U[i], c) for i, c in enumerate(conditions)])
    return dist, task.fell(traj.X.reshape(-1, task.T, task.dX))


def measure(samples: int = 5, action_std: float = 0.02, seed: int = 0) -> list[dict]:
    """One row per (ground, conditions, action noise)."""
    rough = tasks.make("humanoid-run")
    flat = tasks.make("humanoid-run", list(rough.demo_task_options))
    cases = (("flat (as planned)", flat, "train", flat.train_conditions),
             ("terrain", rough, "train", rough.train_conditions), ("terrain", rough, "test", rough.test_conditions))
    rows = []
    for ground, task, split, conds in cases:
        for std, n in ((NOISE_FREE, 1), (action_std, samples)):
            dist, fell = rollouts(task, conds, std, n, seed)
            rows.append({"ground": ground, "conditions": f"{split} ({len(conds)})",
                         "action std": 0.0 if std == NOISE_FREE else std, "rollouts": len(dist),
                         "fell": float(fell.mean()), "median m": float(np.median(dist)),
                         "min m": float(dist.min()), "max m": float(dist.max())})
    return rows


def part(console: Console, samples: int = 5, action_std: float = 0.02) -> list[str]:
    """Measures and returns the results page's section."""
    task = tasks.make("humanoid-run")
    demo = task.demo()
    rows = measure(samples, action_std)
    table = Table(title="humanoid-run: the demonstration's controller")
    for c in rows[0]:
        table.add_column(c, justify="right")
    fmt = lambda v: f"{v:.2f}" if isinstance(v, float) else str(v)  # noqa: E731
    for r in rows:
        table.add_row(*(fmt(v) for v in r.values()))
    console.print(table)
    check = demo.meta["check"]
    nominal = float(demo.X[-1, 0] - demo.X[0, 0])
    lines = [
        "## humanoid-run: the demonstration (no network yet)", "",
        f"`python scripts/make_demo.py --task humanoid-run` plans the run on flat ground (receding-horizon iLQR, "
        f"{demo.meta.get('runtime_s', float('nan')):.0f} s on 2 cores; backtracks {demo.meta.get('backtracks', [])}); "
        f"the nominal runs {nominal:.2f} m in {task.T * task.dt:g} s without falling. "
        f"`python benchmarks/humanoid_demo.py`: its tracking controller u = U + K (x - X) + noise; distance before "
        f"falling (m), the conditions' own initial states (+-{task.config.init_noise:g} noise).", "",
        "![humanoid-run's demonstration](img/humanoid-run-demo.png)", "",
        "| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0]),
        *("| " + " | ".join(fmt(v) for v in r.values()) + " |" for r in rows), "",
        f"- The asset's own check (noisy starts around the first pose on flat ground, action std "
        f"{check['action_std']:g}): {check['fell']:.0%} of {check['rollouts']} rollouts fell.",
        "- The target (the network alone runs 10 m on unseen terrain in at least 80% of rollouts) is **missed**: "
        "no humanoid network is trained: its teacher, the demonstration's controller, falls after 2-5 m "
        "from every initial state but the one it was planned from, and `lqr` from it does not improve "
        "(docs/design.md, \"The humanoid's demonstration\").", "",
    ]
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--samples", type=int, default=5, help="noisy rollouts per condition")
    p.add_argument("--action-std", type=float, default=0.02, help="the controller's action noise")
    args = p.parse_args()
    print("\n".join(part(Console(), args.samples, args.action_std)))


if __name__ == "__main__":
    main()
