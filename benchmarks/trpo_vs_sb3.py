"""Wall time and return of our trpo against Stable-Baselines3-contrib's TRPO, side by side.

Both train single-path TRPO on Gymnasium's Hopper-v5 for the same number of environment
steps, one after the other in this process, on this machine:

- ours: `policysearch train --task gym:Hopper-v5 --algo trpo --trpo.samples 2
  --trpo.iteration-steps 2048 --trpo.eval-every 25 --trpo.max-kl 0.04 --trpo.cg-iters 25
  --trpo.vf-epochs 20` (benchmarks/trpo_mujoco.py's Hopper settings: the same RL-zoo values
  in our terms, rewards scaled as VecNormalize does);
- sb3-contrib's TRPO with the RL zoo's Hopper hyperparameters: observations and rewards
  normalized (VecNormalize), 2 environments, n_steps 1024, batch 128, GAE 0.95, 20 critic
  updates, 25 CG steps, CG damping 0.1, target KL 0.04, learning rate 1e-3, CPU torch.

The wall time is the training call's, compilation included (ours). The returns: the mean of
the last training episodes (the policy's noise) and of 5 episodes with the mean action.

sb3-contrib and torch are not dependencies of the library: this script needs the `compare`
extra, which `make compare` installs into its own venv (.venv-compare) and runs this in.

    python benchmarks/trpo_vs_sb3.py [--steps 1000000] [--seeds 0] [--write PATH.json]   # about 20 minutes
"""

from __future__ import annotations

import argparse
import io
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

ENV = "Hopper-v5"
SB3_SETTINGS = dict(n_steps=1024, batch_size=128, gamma=0.99, gae_lambda=0.95, n_critic_updates=20,
                    cg_max_steps=25, cg_damping=0.1, target_kl=0.04, learning_rate=1e-3)
SB3_ENVS = 2


def ours(steps: int, seed: int) -> dict:
    """Our trpo to `steps` environment steps in a fresh run directory."""
    import trpo_mujoco

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        rows = trpo_mujoco.run(Path(tmp), ENV, seed, steps, Console(file=io.StringIO()))
        wall = time.perf_counter() - t0
    res = trpo_mujoco.at_budget(rows, steps)
    return {"who": "policysearch trpo", "seed": seed, "steps": res["steps"], "wall_s": wall,
            "sampled": res["sampled"], "mean_action": res["mean_action"]}


def sb3(steps: int, seed: int) -> dict:
    """sb3-contrib's TRPO with the RL zoo's Hopper settings to `steps` environment steps."""
    import torch
    from sb3_contrib import TRPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(2)
    env = VecNormalize(make_vec_env(ENV, n_envs=SB3_ENVS, seed=seed), gamma=SB3_SETTINGS["gamma"])
    model = TRPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **SB3_SETTINGS)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - t0
    sampled = float(np.mean([e["r"] for e in model.ep_info_buffer])) if model.ep_info_buffer else float("nan")
    env.training, env.norm_reward = False, False
    mean_action, _ = evaluate_policy(model, env, n_eval_episodes=5, deterministic=True)
    return {"who": "sb3-contrib TRPO", "seed": seed, "steps": int(model.num_timesteps), "wall_s": wall,
            "sampled": sampled, "mean_action": float(mean_action)}


def compare(steps: int, seeds: list[int]) -> list[dict]:
    rows = []
    for seed in seeds:
        rows.append(ours(steps, seed))
        rows.append(sb3(steps, seed))
    return rows


def table(rows: list[dict]) -> Table:
    t = Table(title=f"TRPO on {ENV}: policysearch against sb3-contrib, side by side")
    for col in ("who", "seed", "steps", "wall s", "steps/s", "sampled return", "mean-action return"):
        t.add_column(col, justify="left" if col == "who" else "right")
    for r in rows:
        t.add_row(r["who"], str(r["seed"]), f"{r['steps']:,}", f"{r['wall_s']:.0f}", f"{r['steps'] / r['wall_s']:,.0f}",
                  f"{r['sampled']:.0f}", f"{r['mean_action']:.0f}")
    return t


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=1_000_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--write", metavar="PATH", help="write the rows as JSON (benchmarks/results.py reads them)")
    args = p.parse_args(argv)
    try:
        import sb3_contrib  # noqa: F401
    except ImportError:
        raise SystemExit("trpo_vs_sb3: sb3-contrib is not installed here; run `make compare` (its own venv with "
                         "the `compare` extra)") from None
    rows = compare(args.steps, args.seeds)
    Console().print(table(rows))
    if args.write:
        Path(args.write).parent.mkdir(parents=True, exist_ok=True)
        Path(args.write).write_text(json.dumps({"env": ENV, "steps": args.steps, "sb3_settings": SB3_SETTINGS,
                                                "sb3_envs": SB3_ENVS, "rows": rows}, indent=1))
        print(f"wrote {args.write}")


if __name__ == "__main__":
    main()
