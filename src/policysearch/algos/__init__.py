"""Algorithm registry.

An algorithm is a frozen config dataclass plus pure functions over a state pytree:
`init(config, task, key) -> state`, `policy(state) -> sampler policy`, and
`step(config, task, state, trajectories) -> (state, metrics)`. The state has a
`key` field (a raw uint32 PRNG key) that the runner splits for sampling.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

from policysearch.algos import gps, trajopt


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """An algorithm's entry points.

    Optional: `evaluate(config, task, state, sampler) -> metrics` runs after every step
    (rollouts that do not count as training samples, e.g. of a learned policy on the test
    conditions); `columns(task)` names the metrics.csv columns it adds; `eval_policy(config,
    state, task)` is the sampler policy `policysearch render` shows (default: `policy`).
    """

    name: str
    summary: str
    config_cls: type
    init: Callable[..., Any]
    policy: Callable[[Any], Any]
    step: Callable[..., tuple[Any, dict]]
    evaluate: Callable[..., dict] | None = None
    columns: Callable[[Any], list[str]] = lambda task: []
    eval_policy: Callable[..., Any] | None = None


ALGORITHMS: dict[str, Algorithm] = {
    "lqr": Algorithm(
        name="lqr",
        summary="KL-constrained LQR on fitted local dynamics with a GMM prior, one controller per condition",
        config_cls=trajopt.LQRConfig,
        init=trajopt.init,
        policy=trajopt.policy,
        step=trajopt.step,
    ),
    "mdgps": Algorithm(
        name="mdgps",
        summary="mirror-descent guided policy search: a neural-network policy guided by KL-constrained LQR controllers",
        config_cls=gps.MDGPSConfig,
        init=gps.init,
        policy=gps.policy,
        step=gps.step,
        evaluate=gps.evaluate,
        columns=gps.columns,
        eval_policy=lambda config, state, task: gps.network_policy(config, state, task, noise_scale=0.0),
    ),
}


class UnknownAlgorithmError(ValueError):
    pass


def get(name: str) -> Algorithm:
    if name not in ALGORITHMS:
        raise UnknownAlgorithmError(f"unknown algorithm {name!r}; valid algorithms: {', '.join(sorted(ALGORITHMS))}")
    return ALGORITHMS[name]
