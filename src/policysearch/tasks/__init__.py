"""Task registry: `make("reacher2d")`, `make("reacher2d-v0")`, or `make("gym:Hopper-v5")`.

Entries name their class as "module:Class" and are imported on first use, so a
task's dependencies load only when it is made.
"""

from __future__ import annotations

import importlib

from policysearch.tasks.base import Condition, ModelError, Task

_REGISTRY: dict[str, str] = {
    "reacher2d-v0": "policysearch.tasks.reacher2d:Reacher2D",
    "octopus-v0": "policysearch.tasks.octopus:Octopus",
    "peg2d-v0": "policysearch.tasks.peg:Peg2D",
    "peg3d-v0": "policysearch.tasks.peg:Peg3D",
    "swimmer-v0": "policysearch.tasks.locomotion:Swimmer",
    "hopper-v0": "policysearch.tasks.locomotion:Hopper",
    "walker-v0": "policysearch.tasks.locomotion:Walker",
}

GYM_PREFIX = "gym:"


class UnknownTaskError(ValueError):
    pass


def register(task_id: str, target: str) -> None:
    """Registers a versioned id ("name-vN") for "module:Class"."""
    name, sep, version = task_id.rpartition("-v")
    if not sep or not name or not version.isdigit():
        raise ValueError(f"task id {task_id!r} must look like NAME-vN")
    _REGISTRY[task_id] = target


def names() -> list[str]:
    """Registered versioned task ids."""
    return sorted(_REGISTRY)


def resolve(name: str) -> str:
    """The versioned id for `name` (a short name resolves to its newest version)."""
    if name in _REGISTRY or name.startswith(GYM_PREFIX):
        return name
    versions = sorted((k for k in _REGISTRY if k.rsplit("-v", 1)[0] == name), key=lambda k: int(k.rsplit("-v", 1)[1]))
    if not versions:
        raise UnknownTaskError(
            f"unknown task {name!r}; valid tasks: {', '.join(names())} or {GYM_PREFIX}<Gymnasium MuJoCo id>"
        )
    return versions[-1]


def make(name: str) -> Task:
    task_id = resolve(name)
    if task_id.startswith(GYM_PREFIX):
        from policysearch.tasks import gym_adapter

        return gym_adapter.make(task_id[len(GYM_PREFIX):])
    module, _, cls = _REGISTRY[task_id].partition(":")
    return getattr(importlib.import_module(module), cls)()


__all__ = ["Condition", "ModelError", "Task", "UnknownTaskError", "make", "names", "register", "resolve"]
