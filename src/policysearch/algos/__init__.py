"""Algorithm registry.

An algorithm is a frozen config dataclass plus pure functions over a state pytree:
`init(config, task, key) -> state`, `policy(state) -> sampler policy`, and
`step(config, task, state, trajectories) -> (state, metrics)`. The state has a
`key` field (a raw uint32 PRNG key) that the runner splits for sampling.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

from policysearch.algos import trajopt


@dataclasses.dataclass(frozen=True)
class Algorithm:
    name: str
    summary: str
    config_cls: type
    init: Callable[..., Any]
    policy: Callable[[Any], Any]
    step: Callable[..., tuple[Any, dict]]


ALGORITHMS: dict[str, Algorithm] = {
    "lqr": Algorithm(
        name="lqr",
        summary="KL-constrained LQR on fitted local dynamics with a GMM prior, one controller per condition",
        config_cls=trajopt.LQRConfig,
        init=trajopt.init,
        policy=trajopt.policy,
        step=trajopt.step,
    ),
}


class UnknownAlgorithmError(ValueError):
    pass


def get(name: str) -> Algorithm:
    if name not in ALGORITHMS:
        raise UnknownAlgorithmError(f"unknown algorithm {name!r}; valid algorithms: {', '.join(sorted(ALGORITHMS))}")
    return ALGORITHMS[name]
