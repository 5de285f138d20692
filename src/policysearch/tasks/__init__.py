"""Task registry: `make("reacher2d")`, `make("reacher2d-v0")`, or `make("gym:Hopper-v5")`.

Entries name their class as "module:Class" and are imported on first use, so a
task's dependencies load only when it is made. A task class takes its settings as one
frozen config dataclass (`Reacher2D(config=Reacher2DConfig(...))`); `make(name, options)`
overrides fields of the default config from KEY=VALUE strings (the command line's
`--task-options T=200 wu=0.01`), and `options(name)` lists them.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import math
import re
import typing
from typing import Any, Iterable, Mapping

from policysearch.tasks.base import Condition, ModelError, Task

_REGISTRY: dict[str, str] = {
    "reacher2d-v0": "policysearch.tasks.reacher2d:Reacher2D",
    "pointmass-v0": "policysearch.tasks.pointmass:PointMass",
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


class TaskOptionError(ValueError):
    pass


def _task_class(task_id: str) -> type:
    module, _, cls = _REGISTRY[task_id].partition(":")
    return getattr(importlib.import_module(module), cls)


def default_config(name: str) -> Any | None:
    """The default config dataclass instance of a registered task (None: it takes none)."""
    task_id = resolve(name)
    if task_id.startswith(GYM_PREFIX):
        return None
    param = inspect.signature(_task_class(task_id).__init__).parameters.get("config")
    default = None if param is None else param.default
    return default if dataclasses.is_dataclass(default) else None


def _field_docs(cls: type) -> dict[str, str]:
    """The trailing `# comment` of each field line in a config dataclass's source."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    docs = {}
    for line in source.splitlines():
        m = re.match(r"\s+(\w+)\s*:[^=#]+=[^#]*#\s*(.*)$", line)
        if m:
            docs[m.group(1)] = m.group(2).strip()
    return docs


def options(name: str) -> list[dict[str, str]]:
    """The settings `make(name, ...)` accepts: name, type, default and doc of each."""
    config = default_config(name)
    if config is None:
        return []
    hints, docs = typing.get_type_hints(type(config)), _field_docs(type(config))
    return [
        {"name": f.name, "type": _type_name(hints[f.name]), "default": _format(getattr(config, f.name)),
         "doc": docs.get(f.name, "")}
        for f in dataclasses.fields(config)
    ]


def _type_name(tp) -> str:
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        inner = _type_name(args[0]) if args else "float"
        return f"{inner}, ..." if len(args) == 2 and args[1] is Ellipsis else ", ".join(map(_type_name, args))
    return getattr(tp, "__name__", str(tp))


def _format(value) -> str:
    if isinstance(value, tuple):
        return ",".join(_format(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def _parse_scalar(text: str, tp):
    if tp is bool:
        low = text.strip().lower()
        if low not in ("true", "false", "1", "0", "yes", "no"):
            raise ValueError("expected true or false")
        return low in ("true", "1", "yes")
    if tp is int:
        return int(text)
    if tp is float:
        return float(text)
    if tp is str:
        return text
    raise ValueError(f"options of type {tp} cannot be set")


def _parse(text: str, tp):
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        items = [t for t in text.split(",") if t.strip()]
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_parse_scalar(t, args[0]) for t in items)
        if len(items) != len(args):
            raise ValueError(f"expected {len(args)} comma-separated values")
        return tuple(_parse_scalar(t, a) for t, a in zip(items, args))
    return _parse_scalar(text, tp)


def _check_counts(task_id: str, config) -> None:
    """Range checks every task shares: step counts and condition counts."""
    for field, low in (("T", 2), ("frame_skip", 1), ("train", 1), ("test", 0)):
        value = getattr(config, field, None)
        if value is not None and value < low:
            raise TaskOptionError(f"task option {field}={value} of {task_id} is out of range; allowed: >= {low}")
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        values = value if isinstance(value, tuple) else (value,)
        if any(isinstance(v, float) and math.isnan(v) for v in values):
            raise TaskOptionError(f"task option {f.name}={_format(value)} of {task_id} is NaN")


def configure(name: str, overrides: Mapping[str, Any] | Iterable[str]) -> Any:
    """The task's default config with fields replaced.

    Args:
      name: task id.
      overrides: {field: value} (values as strings are parsed by the field's type) or
        "KEY=VALUE" strings; tuples are written "a,b".

    Raises:
      TaskOptionError: a malformed item, an unknown field or a value of the wrong type or range.
    """
    task_id = resolve(name)
    config = default_config(task_id)
    if not isinstance(overrides, Mapping):
        pairs = {}
        for item in overrides:
            key, sep, value = str(item).partition("=")
            if not sep or not key.strip():
                raise TaskOptionError(f"task option {item!r} is not KEY=VALUE")
            pairs[key.strip()] = value.strip()
        overrides = pairs
    if not overrides:
        return config
    if config is None:
        raise TaskOptionError(f"task {task_id} takes no task options")
    hints = typing.get_type_hints(type(config))
    valid = [f.name for f in dataclasses.fields(config)]
    changes = {}
    for key, value in overrides.items():
        if key not in valid:
            raise TaskOptionError(f"task {task_id} has no option {key!r}; valid options: {', '.join(valid)}")
        if isinstance(value, str):
            try:
                value = _parse(value, hints[key])
            except ValueError as e:
                raise TaskOptionError(
                    f"task option {key}={value!r} of {task_id} is not a valid {_type_name(hints[key])}: {e}"
                ) from None
        changes[key] = value
    config = dataclasses.replace(config, **changes)
    _check_counts(task_id, config)
    return config


def make(name: str, options: Mapping[str, Any] | Iterable[str] = ()) -> Task:
    """The task `name` with its default settings, or with `options` (see `configure`)."""
    task_id = resolve(name)
    if task_id.startswith(GYM_PREFIX):
        from policysearch.tasks import gym_adapter

        if options:
            configure(task_id, options)  # raises: gym tasks take no options
        return gym_adapter.make(task_id[len(GYM_PREFIX):])
    cls = _task_class(task_id)
    if not options:
        return cls()
    config = configure(task_id, options)
    try:
        return cls(config)
    except (TaskOptionError, ModelError):
        raise
    except Exception as e:  # a setting the task cannot be built with
        raise TaskOptionError(f"task {task_id} cannot be built with options {dict(_changed(config))}: {e}") from e


def _changed(config) -> dict:
    default = type(config)()
    return {f.name: getattr(config, f.name) for f in dataclasses.fields(config)
            if getattr(config, f.name) != getattr(default, f.name)}


__all__ = ["Condition", "ModelError", "Task", "TaskOptionError", "UnknownTaskError", "configure", "default_config",
           "make", "names", "options", "register", "resolve"]
