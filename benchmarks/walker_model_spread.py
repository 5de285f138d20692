"""Why `gps-known` does not walk: the state spread that linear dynamics predict for the walker's
demonstration controller, against the spread of its own noisy rollouts (docs/design.md,
"Why the known model fails on the walker").

The KL-constrained C-step measures its step and the policy-agreement term under the Gaussian
marginals `lqr.forward` predicts from the controller and the linear dynamics. This prints the
trace of the predicted state covariance at a few steps for dynamics fitted to the samples
(least squares), MuJoCo's derivatives (along the mean, or at the samples, averaged; and as
the NIW prior of a fit), and the spread of held-out rollouts.

    python benchmarks/walker_model_spread.py [--samples 5] [--seed 0]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
from rich.console import Console
from rich.table import Table

from policysearch import dynamics, ilqr, lqr, tasks
from policysearch.gmm import NIWPrior
from policysearch.sampler import LinearGaussianPolicy, LockstepSampler

STEPS = (50, 150, 250, 350, 450, 499)


def model_prior(known, X: np.ndarray, U: np.ndarray, strength: float) -> NIWPrior:
    """The NIW prior of every step whose joint Gaussian over [x_t; u_t; x_t+1] has the samples'
    moments of z = [x; u] and x_t+1 = F z + f + N(0, D) from the known linear model."""
    Z = np.concatenate([X, U], -1)  # [N, T, dZ]
    mu_z = Z.mean(0)
    S = np.einsum("nti,ntj->tij", Z - mu_z, Z - mu_z) / Z.shape[0] + 1e-6 * np.eye(Z.shape[-1])
    F, f, D = known.F, known.f, known.D
    Syz = F @ S
    top = np.concatenate([S, np.swapaxes(Syz, 1, 2)], 2)
    bottom = np.concatenate([Syz, Syz @ np.swapaxes(F, 1, 2) + D], 2)
    mu = np.concatenate([mu_z, np.einsum("txz,tz->tx", F, mu_z) + f], 1)
    T = X.shape[1]
    return NIWPrior(jnp.asarray(mu), jnp.asarray(strength * np.concatenate([top, bottom], 1)),
                    jnp.full(T, strength), jnp.full(T, strength))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, default=5, help="samples per fit (gps's per iteration: 5)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    jax.config.update("jax_enable_x64", True)
    task = tasks.make("walker", [])
    ctrl = task.demo_controller()
    n, held = args.samples, 5
    M, T, dX, dU = len(task.train_conditions), task.T, task.dX, task.dU
    traj = LockstepSampler().sample(task, LinearGaussianPolicy.shared(ctrl, M), task.train_conditions, 20 + held,
                                    jax.random.PRNGKey(args.seed), record=True)
    X, U, phys = traj.X[0], traj.U[0], traj.physics[0]
    plant = ilqr.Plant(task, task.train_conditions[0])
    c = jax.tree.map(np.asarray, ctrl)
    mean = plant.rollout(np.zeros((T, dU)), policy=lambda t, x: c.K[t] @ x + c.k[t])
    at = [ilqr.Trajectory(X[i], U[i], U[i], phys[i], np.zeros(T), False) for i in range(n)]
    known_at = ilqr.known_dynamics(plant, at)
    known_mean = ilqr.known_dynamics(plant, mean)
    rows = {"least squares, 20 samples": dynamics.fit_dynamics(jnp.asarray(X[:20]), jnp.asarray(U[:20])),
            f"least squares, {n} samples": dynamics.fit_dynamics(jnp.asarray(X[:n]), jnp.asarray(U[:n])),
            "derivatives along the mean": known_mean,
            f"derivatives at {n} samples, averaged": known_at}
    for s in (1.0, 10.0, 100.0):
        rows[f"fit to {n} samples, derivatives as prior ({s:g})"] = dynamics.fit_dynamics(
            jnp.asarray(X[:n]), jnp.asarray(U[:n]), model_prior(known_at, X[:n], U[:n], s))

    def spread(dyn) -> np.ndarray:
        _, sig = lqr.forward(ctrl, jax.tree.map(jnp.asarray, dyn))
        return np.trace(np.asarray(sig)[:, :dX, :dX], axis1=1, axis2=2)

    table = Table(title=f"walker, demonstration controller, condition 0: trace of the state covariance (seed {args.seed})")
    table.add_column("dynamics")
    for t in STEPS:
        table.add_column(f"t={t}", justify="right")
    Xh = X[20:]
    table.add_row(f"the rollouts themselves ({held} held out)",
                  *(f"{np.trace(np.cov(Xh[:, t].T)):.3g}" for t in STEPS))
    for name, dyn in rows.items():
        table.add_row(name, *(f"{v:.3g}" for v in spread(dyn)[list(STEPS)]))
    console = Console()
    console.print(table)
    F = known_mean.F[:, :, :dX] + np.einsum("txu,tuy->txy", known_mean.F[:, :, dX:], c.K)
    radius = [np.abs(np.linalg.eigvals(F[t])).max() for t in range(T - 1)]
    console.print(f"closed loop of the derivatives along the mean: spectral radius per step "
                  f"median {np.median(radius):.3f}, max {np.max(radius):.3f}")


if __name__ == "__main__":
    main()
