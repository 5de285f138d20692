"""Task registry: `make("reacher2d")`, `make("path/to/cartpole.py:CartPole")`, `make("gym:Hopper-v5")`.

A task is named by
- an id, "reacher2d-v0", or its short name "reacher2d" (the newest version): the
  built-in tasks, ids added with `register`, and ids that installed packages publish
  in the `policysearch.tasks` entry-point group (`names()` lists them all);
- "module:Class": a `Task` subclass in an importable module (installed, or its
  folder on PYTHONPATH);
- "path/to/file.py:Class": a `Task` subclass in a Python file, which needs no
  installing and no registration;
- "gym:<Gymnasium MuJoCo id>": a reward-only task (see gym_adapter).

Every form works wherever a task is named: `resolve`, `make`, `options`,
`default_config`, `configure`, and the command line's `--task` and `policysearch
tasks NAME`. Classes are imported on first use, so a task's dependencies load only
when it is made; listing the installed packages' ids reads their metadata only.

A task class takes its settings as one config dataclass (`Reacher2D(config=
Reacher2DConfig(...))`), found from the class (see `config_class`); `make(name,
options)` overrides fields of the default config from KEY=VALUE strings (the
command line's `--task-options T=200 wu=0.01`), and `options(name)` lists them.
docs/writing-a-task.md walks through writing a task of one's own.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import importlib.util
import inspect
import math
import os
import re
import sys
import types
import typing
from typing import Any, Iterable, Mapping

from policysearch.config import field_docs
from policysearch.errors import InputError
from policysearch.tasks.base import (Condition, ModelError, Physics, Task, TaskOptionError, check_ranges, l1_l2,
                                     load_model, load_spec)

_BUILTIN: dict[str, str] = {
    "reacher2d-v0": "policysearch.tasks.reacher2d:Reacher2D",
    "pointmass-v0": "policysearch.tasks.pointmass:PointMass",
    "octopus-v0": "policysearch.tasks.octopus:OctopusV0",
    "octopus-v1": "policysearch.tasks.octopus:Octopus",
    "peg2d-v0": "policysearch.tasks.peg:Peg2DCircle",
    "peg2d-v1": "policysearch.tasks.peg:Peg2DV1",
    "peg2d-v2": "policysearch.tasks.peg:Peg2D",
    "peg3d-v0": "policysearch.tasks.peg:Peg3D",
    "swimmer-v0": "policysearch.tasks.locomotion:Swimmer",
    "hopper-v0": "policysearch.tasks.locomotion:Hopper",
    "walker-v0": "policysearch.tasks.locomotion:Walker",
    "walker-v1": "policysearch.tasks.locomotion:WalkerV1",
    "humanoid-run-v0": "policysearch.tasks.humanoid:HumanoidRun",
}
_REGISTRY: dict[str, str | type] = {}  # ids added by register(): "module:Class", "/abs/file.py:Class" or a class

GYM_PREFIX = "gym:"
ENTRY_POINT_GROUP = "policysearch.tasks"
"""Installed packages publish tasks here: `[project.entry-points."policysearch.tasks"]`,
`cartpole-v0 = "mypackage.cartpole:CartPole"`."""

FORMS = f"NAME, NAME-vN, module:Class, path/to/file.py:Class or {GYM_PREFIX}<Gymnasium MuJoCo id>"
_ID = re.compile(r"[A-Za-z0-9_.]+(?:-[A-Za-z0-9_.]+)*-v\d+")
_DOTTED = re.compile(r"[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*")
_REQUIRED = ("T", "frame_skip", "state_labels", "obs_idx", "pos_idx", "vel_idx", "train_conditions",
             "test_conditions")  # what a task's __init__ must set (see Task)


class UnknownTaskError(InputError):
    """A task name that names no task, or a task class that cannot be imported or used (a ValueError)."""


# ----------------------------------------------------------------------------- names


def _is_id(task_id: str) -> bool:
    return bool(_ID.fullmatch(task_id))


@functools.cache
def _entry_points() -> dict[str, str]:
    """{id: "module:Class"} that installed packages publish in ENTRY_POINT_GROUP.

    Reads the packages' metadata only; their code is imported when a task is made.
    Entries with a malformed id or value, or an id taken already, are skipped with a warning.
    """
    import logging
    from importlib.metadata import entry_points

    log = logging.getLogger(__name__)
    found: dict[str, str] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        dist = getattr(getattr(ep, "dist", None), "name", None)
        where = f"entry point {ep.name} = {ep.value!r}" + (f" of package {dist}" if dist else "")
        module, _, attr = ep.value.partition(":")
        module, attr = module.strip(), attr.split("[")[0].strip()  # drop "[extras]"
        if not _is_id(ep.name):
            log.warning("ignoring %s in %s: a task id must look like NAME-vN", where, ENTRY_POINT_GROUP)
        elif not (_DOTTED.fullmatch(module) and _DOTTED.fullmatch(attr)):
            log.warning("ignoring %s in %s: it must name module:Class", where, ENTRY_POINT_GROUP)
        elif ep.name in _BUILTIN or ep.name in found:
            log.warning("ignoring %s in %s: task id %s is taken already", where, ENTRY_POINT_GROUP, ep.name)
        else:
            found[ep.name] = f"{module}:{attr}"
    return found


def _targets() -> dict[str, str | type]:
    """Every task id with what it names; register() wins over entry points."""
    return {**_entry_points(), **_REGISTRY, **_BUILTIN}


def register(task_id: str, target: str | type) -> None:
    """Adds a versioned id ("name-vN") for a task class, listed by `names()`.

    Args:
      task_id: "name-vN"; a built-in id cannot be replaced, an id registered before is.
        Keep it equal to the class's `name` and `version` (the task's `id`).
      target: the Task subclass itself, or "module:Class" (imported when the task is
        first made), or "path/to/file.py:Class" (the path is made absolute now).

    Raises:
      UnknownTaskError: a malformed id or target, a built-in id, a class that is not a
        Task subclass, or a file that does not exist.
    """
    if not isinstance(task_id, str) or not _is_id(task_id):
        raise UnknownTaskError(f"task id {task_id!r} must look like NAME-vN (letters, digits, _ . -), e.g. cartpole-v0")
    if task_id in _BUILTIN:
        raise UnknownTaskError(f"task id {task_id} is a built-in task; register another name or version")
    if isinstance(target, type):
        _check_task_class(target, f"{target.__module__}:{target.__qualname__}")
    elif isinstance(target, str):
        target = _reference(target, check_module=False)
    else:
        raise UnknownTaskError(
            f"register({task_id!r}, ...) takes a Task subclass or 'module:Class', got {type(target).__name__}"
        )
    _REGISTRY[task_id] = target


def names() -> list[str]:
    """Task ids: the built-in ones, those added by `register`, and installed packages' entry points."""
    return sorted(_targets())


def unversioned(task_id: str) -> str:
    """The name of a task id without its version: "peg2d-v1" -> "peg2d" (the part before the
    last "-v"; a string without one is returned as it is)."""
    return task_id.rsplit("-v", 1)[0]


def resolve(name: str) -> str:
    """The stable form of a task name, which a run's config.json stores and a resume compares.

    An id stays as it is, and a short name becomes its newest version's id;
    "module:Class" stays as it is; "path/to/file.py:Class" becomes
    "/absolute/path/to/file.py:Class" (symbolic links kept), so that the stored name
    loads and compares equal from any working directory.

    Checks that the file exists, or that the module can be found, without importing it;
    whether it has the class is checked when the task is made.

    Raises:
      UnknownTaskError: one line naming what was wrong and what is allowed.
    """
    if not isinstance(name, str):
        raise UnknownTaskError(f"a task is named by a string ({FORMS}), got {type(name).__name__}")
    if name.startswith(GYM_PREFIX):
        return name
    targets = _targets()
    if name in targets:
        return name
    if ":" in name:
        return _reference(name, check_module=True)
    versions = sorted((k for k in targets if unversioned(k) == name), key=lambda k: int(k.rsplit("-v", 1)[1]))
    if not versions:
        raise UnknownTaskError(
            f"unknown task {name!r}; valid tasks: {', '.join(names())}, or module:Class, path/to/file.py:Class, "
            f"{GYM_PREFIX}<Gymnasium MuJoCo id>"
        )
    return versions[-1]


def imports_code(name: str) -> bool:
    """Whether making the task imports code that its name points to: "module:Class",
    "file.py:Class", or Gymnasium's "gym:module:Env" form (not the registered tasks, the
    installed packages' entry points, or a plain Gymnasium id)."""
    if name.startswith(GYM_PREFIX):
        return ":" in name[len(GYM_PREFIX):]
    return ":" in name and name not in _targets()


# ----------------------------------------------------------------------------- module:Class, file.py:Class


def _is_file(where: str) -> bool:
    return where.endswith(".py") or "/" in where or os.sep in where


def _reference(ref: str, check_module: bool) -> str:
    """The stable form of "module:Class" or "path/to/file.py:Class" (see resolve)."""
    where, _, attr = ref.rpartition(":")
    if not where or not _DOTTED.fullmatch(attr):
        raise UnknownTaskError(f"task {ref!r} is not a task name; allowed: {FORMS}")
    if _is_file(where):
        path = os.path.abspath(os.path.expanduser(where))
        if not os.path.isfile(path):
            raise UnknownTaskError(f"task file not found: {path} (from task {ref!r}; a file is given as path/to/file.py:Class)")
        if not path.endswith(".py"):
            raise UnknownTaskError(f"task file {path} (from task {ref!r}) is not a Python file; it must end in .py")
        return f"{path}:{attr}"
    if not _DOTTED.fullmatch(where):
        raise UnknownTaskError(f"task {ref!r}: {where!r} is not a module name; allowed: {FORMS}")
    if check_module:
        _module_origin(where, ref)
    return f"{where}:{attr}"


def _module_not_found(module: str, ref: str) -> UnknownTaskError:
    attr = ref.rpartition(":")[2]
    return UnknownTaskError(
        f"module {module!r} of task {ref!r} not found; it must be importable (installed, or its folder on "
        f"PYTHONPATH), or name the file instead: path/to/{module.rpartition('.')[2]}.py:{attr}"
    )


def _module_origin(module: str, ref: str) -> str | None:
    """The file of an importable module, without importing it (parent packages are imported)."""
    if module in sys.modules:
        return getattr(sys.modules[module], "__file__", None)
    try:
        spec = importlib.util.find_spec(module)
    except ModuleNotFoundError:  # a parent package is missing
        spec = None
    except Exception as e:  # a parent package raised on import
        raise _import_failed(f"module {module!r}", ref, e, None) from e
    if spec is None:
        raise _module_not_found(module, ref)
    return spec.origin


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _import_failed(what: str, ref: str, e: BaseException, origin: str | None) -> UnknownTaskError:
    """One line for an exception raised while importing a task's module, with the line it came from."""
    import traceback

    if isinstance(e, SyntaxError):
        message = _one_line(e.msg)
        at = f" at {e.filename}:{e.lineno}" if e.lineno else ""
    else:
        message = _one_line(e)
        frames = [f for f in traceback.extract_tb(e.__traceback__) if origin and f.filename == origin]
        at = f" at {frames[-1].filename}:{frames[-1].lineno}" if frames else ""
    return UnknownTaskError(f"importing {what} for task {ref!r} raised {type(e).__name__}: {message}{at}")


def _import_file(path: str, ref: str) -> types.ModuleType:
    """Imports a task file once, as a module of its own named after its path (not put on sys.path)."""
    import hashlib

    stem = re.sub(r"\W", "_", os.path.splitext(os.path.basename(path))[0])
    name = f"_policysearch_task_{stem}_{hashlib.sha1(path.encode()).hexdigest()[:8]}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and typing.get_type_hints look the module up there
    try:
        spec.loader.exec_module(module)
    except Exception as e:
        del sys.modules[name]
        raise _import_failed(f"file {path}", ref, e, path) from e
    return module


def _import_module(module: str, ref: str) -> types.ModuleType:
    if module in sys.modules:
        return sys.modules[module]
    origin = _module_origin(module, ref)
    try:
        return importlib.import_module(module)
    except Exception as e:
        raise _import_failed(f"module {module!r}", ref, e, origin) from e


def _describe(obj) -> str:
    if isinstance(obj, type):
        return f"the class {obj.__qualname__}"
    if isinstance(obj, types.ModuleType):
        return f"the module {obj.__name__}"
    if callable(obj):
        return f"a {type(obj).__name__} ({getattr(obj, '__qualname__', obj)!r})"
    return f"a {type(obj).__name__} value"


def _task_classes_in(module: types.ModuleType) -> list[str]:
    return sorted(k for k, v in vars(module).items() if isinstance(v, type) and issubclass(v, Task)
                  and not inspect.isabstract(v))


def _check_task_class(obj, ref: str) -> None:
    if not (isinstance(obj, type) and issubclass(obj, Task)):
        raise UnknownTaskError(f"task {ref!r} names {_describe(obj)}, which is not a subclass of policysearch.tasks.Task")
    if inspect.isabstract(obj):
        missing = ", ".join(sorted(obj.__abstractmethods__))
        raise UnknownTaskError(f"task class {ref} does not implement {missing} (abstract methods of Task)")
    missing = [a for a in ("name", "version", "metric_name") if not hasattr(obj, a)]
    if missing:
        raise UnknownTaskError(f"task class {ref} does not set the class attributes {', '.join(missing)} "
                               f"(every task sets name, version and metric_name)")


def _import_class(target: str, task_id: str) -> type:
    """The class that "module:Class" or "/abs/file.py:Class" names, checked to be a usable Task.

    A built-in task's import errors are bugs of policysearch: they propagate as they are.
    """
    ref = task_id if task_id == target else f"{task_id} = {target}"
    where, _, attr = target.rpartition(":")
    if task_id in _BUILTIN:
        return getattr(importlib.import_module(where), attr)
    if _is_file(where):
        module, what = _import_file(where, ref), f"file {where}"
    else:
        module, what = _import_module(where, ref), f"module {where!r}"
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            found = _task_classes_in(module)
            raise UnknownTaskError(f"{what} has no class {attr!r} (task {ref!r}); its Task subclasses: "
                                   f"{', '.join(found) if found else 'none'}")
        obj = getattr(obj, part)
    _check_task_class(obj, ref)
    return obj


def _task_class(task_id: str) -> type:
    """The class of a resolved task name."""
    target = _targets().get(task_id, task_id)
    return target if isinstance(target, type) else _import_class(target, task_id)


# ----------------------------------------------------------------------------- settings


def _config_param(cls: type) -> inspect.Parameter | None:
    try:
        return inspect.signature(cls.__init__).parameters.get("config")
    except (TypeError, ValueError):
        return None


def _dataclass_in(tp) -> type | None:
    """tp if it is a dataclass type; the dataclass X of `X | None` / Optional[X]."""
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return tp
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return _dataclass_in(args[0])
    return None


def _annotation(func, param: inspect.Parameter):
    ann = param.annotation
    if ann is param.empty:
        return None
    if isinstance(ann, str):  # `from __future__ import annotations`
        try:
            return eval(ann, getattr(func, "__globals__", {}))  # noqa: S307 (what typing.get_type_hints does)
        except Exception:
            return None
    return ann


def config_class(cls: type) -> tuple[type | None, Any | None]:
    """A task class's config dataclass and its default instance where __init__ gives one.

    Looked up, in order, as
    1. the class attribute `config_cls = MyConfig`;
    2. the default of __init__'s `config` parameter, when it is a dataclass instance
       (`def __init__(self, config: MyConfig = MyConfig())`);
    3. the annotation of that parameter, `config: MyConfig`, `config: MyConfig | None = None`
       or `Optional[MyConfig]` (a string annotation is evaluated in the class's module).
    (None, None) for a task without settings. A default instance of another type than
    config_cls is ignored (the default settings are then config_cls()).
    """
    declared = getattr(cls, "config_cls", None)
    if declared is not None and _dataclass_in(declared) is not declared:
        raise UnknownTaskError(f"task class {cls.__qualname__}: config_cls = {declared!r} is not a dataclass")
    param = _config_param(cls)
    default = None if param is None or param.default is param.empty else param.default
    if dataclasses.is_dataclass(default) and not isinstance(default, type):
        if declared is None or isinstance(default, declared):
            return type(default), default
    if declared is not None:
        return declared, None
    return (None if param is None else _dataclass_in(_annotation(cls.__init__, param))), None


def default_config(name: str) -> Any | None:
    """The default config dataclass instance of a task (None: it takes none).

    Raises:
      UnknownTaskError: the task cannot be found or imported (see resolve).
      TaskOptionError: the config dataclass cannot be made with its defaults.
    """
    task_id = resolve(name)
    if task_id.startswith(GYM_PREFIX):
        return None
    config_cls, default = config_class(_task_class(task_id))
    if config_cls is None or default is not None:
        return default
    try:
        return config_cls()
    except Exception as e:
        missing = [f.name for f in dataclasses.fields(config_cls)
                   if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        why = f"its fields {', '.join(missing)} have no defaults" if missing else _one_line(f"{type(e).__name__}: {e}")
        raise TaskOptionError(f"task {task_id}: its config {config_cls.__name__}() cannot be made ({why}); "
                              f"every field of a task's config needs a default") from e


def options(name: str) -> list[dict[str, str]]:
    """The settings `make(name, ...)` accepts: name, type, default and doc of each."""
    config = default_config(name)
    if config is None:
        return []
    hints, docs = typing.get_type_hints(type(config)), field_docs(type(config))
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
    try:
        hints = typing.get_type_hints(type(config))
    except Exception:  # an annotation that cannot be resolved: every tuple is taken for a range
        hints = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        # Ranges (a pair, healthy_z = (0.7, inf)) may be open; a number on its own, and the numbers
        # of a list (tuple[float, ...]: train_targets), must be finite.
        listed = typing.get_args(hints.get(f.name))[-1:] == (Ellipsis,)
        bad = (any(isinstance(v, float) and (math.isnan(v) or (listed and math.isinf(v))) for v in value)
               if isinstance(value, tuple) else isinstance(value, float) and not math.isfinite(value))
        if bad:
            raise TaskOptionError(f"task option {f.name}={_format(value)} of {task_id} is not finite; "
                                  "allowed: finite numbers (NaN nowhere)")


def _of_type(value, tp) -> bool:
    """Whether a value given as itself (not as text) has a task option's type."""
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (tuple, list)):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_of_type(v, args[0]) for v in value)
        return len(value) == len(args) and all(_of_type(v, a) for v, a in zip(value, args))
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp in (bool, str):
        return isinstance(value, tp)
    return True  # a type the command line cannot set: the task's own checks apply


def configure(name: str, overrides: Mapping[str, Any] | Iterable[str]) -> Any:
    """The task's default config with fields replaced.

    Args:
      name: task name (see resolve).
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
            key, value = key.strip(), value.strip()
            if pairs.get(key, value) != value:
                raise TaskOptionError(f"task option {key} is given twice, as {pairs[key]!r} and {value!r}; "
                                      "give it once")
            pairs[key] = value
        overrides = pairs
    if not overrides:
        return config
    if config is None:
        hint = "" if task_id.startswith(GYM_PREFIX) else (
            " (its class has no config dataclass: see config_class)")
        raise TaskOptionError(f"task {task_id} takes no task options{hint}")
    hints = typing.get_type_hints(type(config))
    valid = [f.name for f in dataclasses.fields(config)]
    changes = {}
    for key, value in overrides.items():
        if key not in valid:
            raise TaskOptionError(f"task {task_id} has no option {key!r}; valid options: {', '.join(valid)}")
        if isinstance(value, str) and hints[key] is not str:
            try:
                value = _parse(value, hints[key])
            except ValueError as e:
                raise TaskOptionError(
                    f"task option {key}={value!r} of {task_id} is not a valid {_type_name(hints[key])}: {e}"
                ) from None
        elif not _of_type(value, hints[key]):
            raise TaskOptionError(f"task option {key}={value!r} of {task_id} is not a {_type_name(hints[key])}")
        if isinstance(value, list):
            value = tuple(value)
        changes[key] = value
    try:
        config = dataclasses.replace(config, **changes)
    except TaskOptionError as e:  # the config's own range checks (tasks.check_ranges)
        raise TaskOptionError(f"{e} (task {task_id})") from None
    _check_counts(task_id, config)
    return config


def make(name: str, options: Mapping[str, Any] | Iterable[str] = ()) -> Task:
    """The task `name` with its default settings, or with `options` (see `configure`).

    A task with a config dataclass is built as `cls(config=config)`, one without as `cls()`.

    Raises:
      UnknownTaskError: the name names no task, its module or file cannot be imported,
        or its class is not a usable Task subclass, or it fails to build.
      TaskOptionError: a bad option, or settings the task cannot be built with.
      ModelError: the task's MuJoCo model is missing or malformed.
    """
    options = dict(options) if isinstance(options, Mapping) else tuple(options)
    task_id = resolve(name)
    if task_id.startswith(GYM_PREFIX):
        from policysearch.tasks import gym_adapter

        if options:
            configure(task_id, options)  # raises: gym tasks take no options
        return gym_adapter.make(task_id[len(GYM_PREFIX):])
    cls = _task_class(task_id)
    config = configure(task_id, options)
    try:
        if config is None:
            task = cls()
        elif _config_param(cls) is not None:
            task = cls(config=config)
        else:  # config_cls without a parameter named config
            task = cls(config)
    except (TaskOptionError, ModelError, UnknownTaskError):
        raise
    except Exception as e:
        if task_id in _BUILTIN and not options:
            raise  # a bug of policysearch: keep its traceback
        where = _user_frame(e, cls)
        if options:  # a setting the task cannot be built with
            raise TaskOptionError(f"task {task_id} cannot be built with options {_changed(config)}: "
                                  f"{type(e).__name__}: {_one_line(e)}{where}") from e
        raise UnknownTaskError(f"task {task_id} could not be built: {type(e).__name__}: {_one_line(e)}{where}") from e
    missing = [a for a in _REQUIRED if not hasattr(task, a)]
    if missing:
        raise UnknownTaskError(f"task {task_id}: its __init__ does not set {', '.join(missing)} "
                               f"(a task sets {', '.join(_REQUIRED)})")
    _check_built(task, task_id, config, options)
    return task


def _check_built(task, task_id: str, config, options) -> None:
    """A built MuJoCo task against its first training condition and that condition's model:
    some conditions, its qpos/qvel as long as the model's (where the task keeps the default
    `reset`, which copies them), a state as wide as `state_labels`, `obs_idx` indices into that
    state, `pos_idx` and `vel_idx` one index per actuator. What would fail mid-run
    (a broadcast error in the sampler) is one line here instead. Only the first model is
    built (others may differ: `make_model` may give each condition its own).

    Raises:
      TaskOptionError: with options (one of them is the likely cause), else UnknownTaskError.
      ModelError: the model is missing or malformed (`load_model`'s own error).
    """
    if not isinstance(task, Task):  # gym:<id>: the environment checks itself
        return

    def fail(what: str):
        if options:
            given = _changed(config) or (dict(options) if isinstance(options, Mapping) else list(options))
            raise TaskOptionError(f"task {task_id} cannot be built with options {given}: {what}")
        raise UnknownTaskError(f"task {task_id}: {what}")

    def guarded(what: str, f):
        try:
            return f()
        except ModelError:
            raise
        except Exception as e:
            if task_id in _BUILTIN and not options:
                raise  # a bug of policysearch: keep its traceback
            fail(f"{what}: {type(e).__name__}: {_one_line(e)}{_user_frame(e, type(task))}")

    if not task.train_conditions:
        fail("it has no training conditions (train_conditions is empty)")
    first = task.train_conditions[0]
    model = guarded("its model could not be made", lambda: task.model(first))
    if type(task).reset is Task.reset:
        for name, size, want in (("qpos", "nq", model.nq), ("qvel", "nv", model.nv)):
            got = guarded(f"condition {first.name}'s {name}", lambda: len(getattr(first, name)))
            if got != want:
                fail(f"condition {first.name}'s {name} has {got} values; the model's {size} is {want}")
    x = guarded("its initial state could not be computed", lambda: task.initial_state(first))
    if getattr(x, "shape", None) != (task.dX,):
        fail(f"state() gives a state of shape {getattr(x, 'shape', type(x).__name__)}, but state_labels names "
             f"{task.dX} values (one per state coordinate)")
    import numpy as np

    bad = [label for label, v in zip(task.state_labels, np.asarray(x, dtype=np.float64)) if not np.isfinite(v)]
    if bad:
        fail(f"state() gives non-finite values at condition {first.name}'s initial state: {', '.join(bad)}")
    if task.T * (task.dX + model.nu) <= 10_000_000:  # (a T past memory is refused by the run's own check)
        X = np.broadcast_to(np.asarray(x, dtype=np.float64), (1, task.T, task.dX)).copy()  # the start, held
        U = np.zeros((1, task.T, model.nu))
        value = guarded("its metric failed on a rollout that holds the initial state",
                        lambda: np.asarray(task.metric(X, U, first)))
        if value.shape != (1,):
            fail(f"metric() gives shape {value.shape} for 1 rollout (X [1, T, dX], U [1, T, dU]); it must give "
                 f"one value per rollout, shape (1,)")
        guarded("its metric_extras failed on a rollout that holds the initial state",
                lambda: task.metric_extras(X, U, first))
    # pos_idx and vel_idx serve the default initial controller: a task with its own is not held to them
    default_init = type(task).initial_controller is Task.initial_controller
    for name, want in (("obs_idx", None), *((("pos_idx", model.nu), ("vel_idx", model.nu)) if default_init else ())):
        idx = guarded(name, lambda: np.asarray(getattr(task, name)))
        if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer) or (want is None and idx.size == 0):
            fail(f"{name} must be a non-empty 1-D array of integer indices into the state; got {idx.tolist()!r}")
        if want is not None and idx.size != want:
            fail(f"{name} has {idx.size} indices, but the task has {want} actions (one joint index per action)")
        if idx.size and (idx.min() < -task.dX or idx.max() >= task.dX):
            fail(f"{name} {idx.tolist()} indexes past the state's {task.dX} coordinates (0 to {task.dX - 1})")


def check_cost(task) -> None:
    """Traces the task's cost once, as the algorithms do (x [dX], u [dU], the time step t [] and
    the goal [dG], all traced): a cost JAX cannot trace (NumPy on a traced value, a Python `if`
    on t or on the goal) or one that is not a scalar is one line before any rollout instead of a
    traceback after the first sampling. (Its gradient is not taken: the sampling baselines only
    evaluate the cost.)

    Raises:
      UnknownTaskError: naming what failed and the cost's own line.
    """
    import jax
    import jax.numpy as jnp

    goal = jax.ShapeDtypeStruct(task.condition_goal(task.train_conditions[0]).shape, jnp.float64)
    x = jax.ShapeDtypeStruct((task.dX,), jnp.float64)
    u = jax.ShapeDtypeStruct((task.dU,), jnp.float64)
    t = jax.ShapeDtypeStruct((), jnp.int64)
    try:
        out = jax.eval_shape(task.cost, x, u, t, goal)
        if out.shape != ():
            raise UnknownTaskError(f"task {task.id}: its cost gives shape {out.shape} for one state and action; "
                                   f"cost_terms must return scalars (sum or index the per-coordinate values)")
    except UnknownTaskError:
        raise
    except Exception as e:
        raise UnknownTaskError(
            f"task {task.id}: its cost cannot be traced by JAX ({type(e).__name__}: {_first_sentence(e)})"
            f"{_user_frame(e, type(task))}; write cost_terms with jax.numpy (jnp), and jnp.where instead of a "
            f"Python if on x, u or t") from None


def _first_sentence(e: BaseException, limit: int = 200) -> str:
    """An exception's message up to its first full stop (JAX's run to several paragraphs)."""
    text = _one_line(e).split(" The error occurred while tracing")[0]  # JAX's own where, not the user's
    end = text.find(". ", 20)
    text = text if end < 0 else text[:end + 1]
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _user_frame(e: BaseException, cls: type) -> str:
    """The " at file:line" of the innermost traceback frame in the task class's own file."""
    import traceback

    try:
        origin = inspect.getfile(cls)
    except (TypeError, OSError):
        return ""
    frames = [f for f in traceback.extract_tb(e.__traceback__) if f.filename == origin]
    return f" at {frames[-1].filename}:{frames[-1].lineno}" if frames else ""


def _changed(config) -> dict:
    try:
        default = type(config)()
    except Exception:
        return {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}
    return {f.name: getattr(config, f.name) for f in dataclasses.fields(config)
            if getattr(config, f.name) != getattr(default, f.name)}


__all__ = ["ENTRY_POINT_GROUP", "Condition", "ModelError", "Physics", "Task", "TaskOptionError", "UnknownTaskError",
           "check_ranges", "config_class", "configure", "default_config", "imports_code", "l1_l2", "load_model",
           "load_spec", "make", "names",
           "options", "register", "resolve", "unversioned"]
