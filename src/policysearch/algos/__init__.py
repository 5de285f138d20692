"""The algorithm layer: one interface that the runner, the CLI, checkpoints and plots use
without knowing any algorithm.

An algorithm is a module that defines

- `Config`: its frozen config dataclass (defined in `policysearch.config`, so that the
  command line can read it without importing JAX); on the command line it is the section
  named after the algorithm (`--lqr.kl-step`);
- `NEEDS`: what it needs of a task, a subset of `CAPABILITIES`;
- `init(config, task, key) -> state`: a pytree (NamedTuple) with the counters `iteration`,
  `samples`, `env_steps` and a raw PRNG `key`; the state is the checkpoint;
- `policy(config, state, task)`: the sampler policy the default `collect` rolls out;
- `collect(config, task, state, sampler, key) -> batch` (optional): the iteration's data.
  The default is `config.samples` rollouts of `policy(...)` from every training condition;
  an algorithm with branch rollouts, per-sample parameters or model-based rollouts defines
  its own, and the runner does not change;
- `step(config, task, state, batch) -> (state, metrics)`: a flat dict of floats and an
  `events` string;
- `columns(config, task) -> list[str]`: its metrics.csv columns, after the runner's
  `iteration, samples, env_steps, wall_s`;
- `headline(config, task) -> list[(label, column)]`: the columns shown in the progress line
  and the summary table;
- `curves(config, task) -> list[Curve]`: what the learning-curve figure plots;
- `Error`: its error type, a subclass of `AlgorithmError` (the runner stops the run on it,
  with the last completed iteration saved, and exits with code 3);
- optionally `evaluate(config, task, state, sampler) -> metrics` (rollouts that are not
  training samples, e.g. a network alone on the test conditions) and `eval_policy(config,
  state, task, noise=False)` (what `policysearch render` shows and `policysearch eval`
  measures; default: `policy`; with noise=False the mean action, and a policy whose noise
  comes from the sampler gets zero noise); `EVAL_SPLITS`, the condition splits that policy
  acts on (default: ("train",), as one controller per training condition);
- optionally `X_AXIS = (column, label)`: the learning curve's x axis (default: samples);
- optionally `check(config, task)`: settings that do not fit the task (e.g. a branch longer
  than the horizon), raised as a one-line InputError before anything else is done with them;
- optionally `memory_bytes(config, task) -> int`: an estimate of an iteration's peak memory
  from the sizes alone, which the runner compares with the memory available before it
  allocates anything (a run that cannot fit is refused with the estimate in the message).

Registering an algorithm is one line in `REGISTRY`. The registry imports nothing heavy:
an algorithm's module loads when the algorithm is first used.
"""

from __future__ import annotations

import dataclasses
import importlib
from types import ModuleType
from typing import Any, Callable, NamedTuple

from policysearch import config as _config
from policysearch.errors import InputError, PolicySearchError

CAPABILITIES = ("cost", "reward", "model")
"""What a task can offer: a differentiable cost l(x, u, t), per-step rewards, a MuJoCo model
the algorithm may query (derivatives, saved states)."""


class AlgorithmError(PolicySearchError, RuntimeError):
    """An algorithm cannot go on (e.g. no positive-definite update with `no_pd="stop"`)."""


class UnknownAlgorithmError(InputError):
    pass


class Curve(NamedTuple):
    """One line of the learning-curve figure: `column` against the x column, in `panel`."""

    column: str
    label: str
    panel: str  # the y axis label; curves with the same panel share an axis
    style: str = "main"  # "main" (thick), "thin" (per condition), "dashed" (test conditions)


def controller_curves(task) -> list[Curve]:
    """The learning curve of algorithms with one controller per condition: the task's metric
    and the total cost, per condition (thin) and their means."""
    per_cond = [Curve(f"cond{m}/{k}", f"c{m}", panel, "thin")
                for k, panel in (("metric", task.metric_name), ("cost", "total cost"))
                for m in range(len(task.train_conditions))]
    return per_cond + [Curve("metric", "mean", task.metric_name), Curve("cost", "mean", "total cost")]


def condition_columns(task, head: list[str], per_condition: tuple[str, ...]) -> list[str]:
    """metrics.csv columns: `head`, the task's extras, `time/update_s`, then cond<m>/<name>."""
    extras = [f"extra/{k}" for k in task.extra_metric_names]
    conds = [f"cond{m}/{k}" for m in range(len(task.train_conditions)) for k in per_condition]
    return [*head, *extras, "time/update_s", *conds]


@dataclasses.dataclass(frozen=True)
class Entry:
    """A registered algorithm: name, one-line summary, config class and module path."""

    name: str
    summary: str
    config_cls: type
    module: str

    @property
    def section(self) -> str:
        """The CLI section and config.json key of the algorithm's settings."""
        return self.name.replace("-", "_")


REGISTRY: dict[str, Entry] = {
    e.name: e
    for e in (
        Entry("lqr", "KL-constrained LQR on fitted local dynamics with a GMM prior, one controller per condition",
              _config.LQRFLMConfig, "policysearch.algos.lqr_flm"),
        Entry("mdgps", "mirror-descent guided policy search: a neural-network policy guided by KL-constrained LQR "
              "controllers", _config.MDGPSConfig, "policysearch.algos.mdgps"),
        Entry("gps", "guided policy search (Levine & Abbeel 2014, Algorithm 1): a neural-network policy and "
              "controllers kept in agreement by multipliers on their KL", _config.GPSConfig, "policysearch.algos.gps"),
        Entry("gps-known", "guided policy search with the known model (Levine & Koltun 2013/2014): from the "
              "demonstration (optionally improved by iLQR), gps with MuJoCo's derivatives as the dynamics",
              _config.GPSKnownConfig, "policysearch.algos.gps_known"),
        Entry("trpo", "trust-region policy optimization of a neural-network policy from rewards, single-path "
              "(GAE) or vine (branch rollouts)", _config.TRPOConfig, "policysearch.algos.trpo"),
        Entry("cem", "baseline: the cross-entropy method on linear-Gaussian controllers (the elite fraction refitted)",
              _config.CEMConfig, "policysearch.algos.reweight"),
        Entry("rwr", "baseline: reward-weighted regression of linear-Gaussian controllers", _config.RWRConfig,
              "policysearch.algos.reweight"),
        Entry("reps", "baseline: episodic relative entropy policy search on linear-Gaussian controllers "
              "(a KL bound between successive sample distributions)", _config.REPSConfig, "policysearch.algos.reweight"),
        Entry("reps-pseudo", "baseline: REPS (20 + 500), with pseudo-samples from linear dynamics fitted to the real ones",
              _config.REPSPseudoConfig, "policysearch.algos.reweight"),
        Entry("cem-net", "baseline: the cross-entropy method on a neural-network policy", _config.CEMNetConfig,
              "policysearch.algos.reweight_net"),
        Entry("rwr-net", "baseline: reward-weighted regression of a neural-network policy", _config.RWRNetConfig,
              "policysearch.algos.reweight_net"),
        Entry("pilco", "baseline: PILCO on linear controllers (Gaussian-process dynamics, moment matching, "
              "the exact gradient of the predicted cost)", _config.PILCOConfig, "policysearch.algos.pilco"),
        Entry("ilqg", "reference planner: iLQG with the known model (MuJoCo's finite-difference derivatives), no samples",
              _config.ILQGConfig, "policysearch.algos.ilqg"),
    )
}


def names() -> list[str]:
    return list(REGISTRY)


def entry(name: str) -> Entry:
    if name not in REGISTRY:
        raise UnknownAlgorithmError(f"unknown algorithm {name!r}; valid algorithms: {', '.join(REGISTRY)}")
    return REGISTRY[name]


class Algorithm:
    """A loaded algorithm: the module's functions, with the defaults filled in."""

    def __init__(self, e: Entry, module: ModuleType):
        self.name, self.summary, self.config_cls, self.module = e.name, e.summary, e.config_cls, module
        self.needs: frozenset[str] = frozenset(module.NEEDS)
        unknown = self.needs - set(CAPABILITIES)
        if unknown:
            raise TypeError(f"algorithm {e.name}: NEEDS has {sorted(unknown)}; allowed: {CAPABILITIES}")
        if not (isinstance(module.Error, type) and issubclass(module.Error, AlgorithmError)):
            raise TypeError(f"algorithm {e.name}: Error must subclass AlgorithmError")
        self.Error = module.Error
        self.init: Callable[..., Any] = module.init
        self.step: Callable[..., tuple[Any, dict]] = module.step
        self.policy: Callable[..., Any] = module.policy
        self.columns: Callable[..., list[str]] = module.columns
        self.headline: Callable[..., list[tuple[str, str]]] = module.headline
        self.curves: Callable[..., list[Curve]] = module.curves
        self.collect: Callable[..., Any] = getattr(module, "collect", self._collect_rollouts)
        self.evaluate: Callable[..., dict] | None = getattr(module, "evaluate", None)
        self._eval_policy: Callable[..., Any] = getattr(module, "eval_policy", module.policy)
        self.eval_splits: tuple[str, ...] = tuple(getattr(module, "EVAL_SPLITS", ("train",)))
        self.memory_bytes: Callable[..., int] | None = getattr(module, "memory_bytes", None)
        self.check: Callable[..., None] = getattr(module, "check", lambda config, task: None)
        # the learning curve's x axis: (metrics column, label)
        self.x_axis: tuple[str, str] = tuple(getattr(module, "X_AXIS", ("samples", "samples (rollouts)")))

    def eval_policy(self, config, state, task, noise: bool = False):
        """The policy `render` shows and `eval` measures (its mean action unless noise)."""
        import inspect

        if "noise" in inspect.signature(self._eval_policy).parameters:
            return self._eval_policy(config, state, task, noise=noise)
        return self._eval_policy(config, state, task)

    def _collect_rollouts(self, config, task, state, sampler, key):
        """The default: config.samples rollouts of the algorithm's policy per training condition."""
        return sampler.sample(task, self.policy(config, state, task), task.train_conditions, config.samples, key)


_LOADED: dict[str, Algorithm] = {}


def get(name: str) -> Algorithm:
    """The algorithm `name`, its module imported on first use."""
    e = entry(name)
    if name not in _LOADED:
        _LOADED[name] = Algorithm(e, importlib.import_module(e.module))
    return _LOADED[name]
