"""Safe checkpoints of state pytrees: arrays in .npz (no pickle), metadata in JSON.

`save(path, state, meta)` writes `path.npz` atomically (a temporary file, then a
rename), so a run killed mid-save keeps its last complete checkpoint. The metadata
travels inside the npz (as a JSON string under `__meta__`, a plain unicode array),
so arrays and metadata can never come from different saves; `path.json` is a copy
for people and tools. `load(path, template)` fills a template pytree of the same
structure (e.g. a fresh `init(...)` state) with the saved arrays, checking every
name, shape and dtype.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import jax
import numpy as np


class CheckpointError(ValueError):
    pass


META_KEY = "__meta__"


def _names(tree) -> list[str]:
    paths, _ = zip(*jax.tree_util.tree_flatten_with_path(tree)[0]) if jax.tree.leaves(tree) else ((), ())
    return [jax.tree_util.keystr(p, simple=True, separator=".") for p in paths]


def save(path: str | Path, state: Any, meta: dict | None = None) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {n: np.asarray(a) for n, a in zip(_names(state), jax.tree.leaves(state))}
    assert META_KEY not in arrays, f"the state may not have a leaf named {META_KEY}"
    arrays[META_KEY] = np.asarray(json.dumps(meta or {}, sort_keys=True))
    tmp = path.with_suffix(".npz.tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    os.replace(tmp, path.with_suffix(".npz"))
    tmp_json = path.with_suffix(".json.tmp")
    tmp_json.write_text(json.dumps(meta or {}, indent=2, sort_keys=True))
    os.replace(tmp_json, path.with_suffix(".json"))


def exists(path: str | Path) -> bool:
    return Path(path).with_suffix(".npz").is_file()


def load(path: str | Path, template: Any) -> tuple[Any, dict]:
    """Returns (state shaped like template, meta)."""
    path = Path(path)
    with np.load(path.with_suffix(".npz"), allow_pickle=False) as data:
        if META_KEY in data:
            meta = json.loads(str(data[META_KEY]))
        else:  # written before the metadata moved into the npz
            meta = json.loads(path.with_suffix(".json").read_text())
        leaves = []
        for name, ref in zip(_names(template), jax.tree.leaves(template)):
            if name not in data:
                raise CheckpointError(f"checkpoint {path} has no array {name!r}")
            a = data[name]
            if a.shape != np.shape(ref) or a.dtype != np.asarray(ref).dtype:
                raise CheckpointError(
                    f"checkpoint {path}: {name} is {a.dtype}{list(a.shape)}, expected "
                    f"{np.asarray(ref).dtype}{list(np.shape(ref))}"
                )
            leaves.append(jax.numpy.asarray(a))
    return jax.tree.unflatten(jax.tree.structure(template), leaves), meta
