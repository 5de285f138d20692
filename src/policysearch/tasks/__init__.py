"""Task registry: `make("reacher2d")` or `make("reacher2d-v0")`."""

from __future__ import annotations

from typing import Callable

from policysearch.tasks.base import Condition, ModelError, Task
from policysearch.tasks.reacher2d import Reacher2D

_REGISTRY: dict[str, Callable[[], Task]] = {
    "reacher2d-v0": Reacher2D,
}


class UnknownTaskError(ValueError):
    pass


def names() -> list[str]:
    """Registered versioned task ids."""
    return sorted(_REGISTRY)


def resolve(name: str) -> str:
    """The versioned id for `name` (a short name resolves to its newest version)."""
    if name in _REGISTRY:
        return name
    versions = sorted((k for k in _REGISTRY if k.rsplit("-v", 1)[0] == name), key=lambda k: int(k.rsplit("-v", 1)[1]))
    if not versions:
        raise UnknownTaskError(f"unknown task {name!r}; valid tasks: {', '.join(names())}")
    return versions[-1]


def make(name: str) -> Task:
    return _REGISTRY[resolve(name)]()


__all__ = ["Condition", "ModelError", "Task", "UnknownTaskError", "make", "names", "resolve"]
