"""Safe checkpoints of state pytrees: arrays in .npz (no pickle), metadata in JSON.

`save(path, state, meta)` writes `path.npz` atomically (a temporary file, fsync, then a
rename: `rundir.write_bytes`), so a run killed mid-save keeps its last complete checkpoint. The metadata
travels inside the npz (as a JSON string under `__meta__`, a plain unicode array),
so arrays and metadata can never come from different saves; `path.json` is a copy
for people and tools. `load(path, template)` fills a template pytree of the same
structure (e.g. a fresh `init(...)` state) with the saved arrays, checking every
name, shape and dtype.

Every way a checkpoint can be unusable (no file, a file that is not an npz archive
or is truncated, arrays of another structure, shape or dtype, a state with a leaf
named like the metadata) raises `CheckpointError` with one line that names the file.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import jax
import numpy as np

from policysearch.errors import InputError


class CheckpointError(InputError):
    """A checkpoint cannot be written or read back into the given structure."""


META_KEY = "__meta__"

# Names listed in one error message at most (a different algorithm's state has dozens).
_LIST_AT_MOST = 5


def leaf_names(tree) -> list[str]:
    """The dotted path of every leaf of a pytree (the checkpoint's array names)."""
    paths, _ = zip(*jax.tree_util.tree_flatten_with_path(tree)[0]) if jax.tree.leaves(tree) else ((), ())
    return [jax.tree_util.keystr(p, simple=True, separator=".") for p in paths]


def _listing(names) -> str:
    names = sorted(names)
    shown = ", ".join(names[:_LIST_AT_MOST])
    return shown + (f", ... ({len(names)} in all)" if len(names) > _LIST_AT_MOST else "")


def _flat_arrays(state: Any) -> dict[str, np.ndarray]:
    names = leaf_names(state)
    if META_KEY in names:
        raise CheckpointError(f"the state has a leaf named {META_KEY!r}, which checkpoints reserve for the metadata")
    if len(set(names)) != len(names):
        twice = {n for n in names if names.count(n) > 1}
        raise CheckpointError(f"the state's leaves {_listing(twice)} have the same name; checkpoints need unique names")
    return {n: np.asarray(a) for n, a in zip(names, jax.tree.leaves(state))}


def save(path: str | Path, state: Any, meta: dict | None = None) -> None:
    """Writes `path.npz` (arrays and metadata) and its metadata copy `path.json`.

    Raises CheckpointError (before writing anything) when a leaf is named `__meta__`, two
    leaves have the same name, or the metadata is not JSON; rundir.RunDirError when a file
    cannot be written (the old checkpoint is then left as it was).
    """
    from policysearch import rundir

    path = Path(path)
    arrays = _flat_arrays(state)
    try:
        meta_json = json.dumps(meta or {}, sort_keys=True)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint metadata for {path.with_suffix('.npz')} is not JSON: {e}") from None
    arrays[META_KEY] = np.asarray(meta_json)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise rundir.RunDirError(f"cannot create {rundir.describe(e)}") from None
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    rundir.write_bytes(path.with_suffix(".npz"), buf.getvalue())
    rundir.write_text(path.with_suffix(".json"), json.dumps(meta or {}, indent=2, sort_keys=True))


def exists(path: str | Path) -> bool:
    return Path(path).with_suffix(".npz").is_file()


# What NumPy and zipfile raise on a file that is not an npz archive, is truncated, or holds
# pickled (object) arrays, which allow_pickle=False refuses.
_UNREADABLE = (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError, NotImplementedError)


def _read_meta(data, path: Path) -> dict:
    if META_KEY in data.files:
        text, where = str(data[META_KEY]), str(path.with_suffix(".npz"))
    else:  # written before the metadata moved into the npz
        json_path = path.with_suffix(".json")
        if not json_path.is_file():
            raise CheckpointError(f"checkpoint {path.with_suffix('.npz')} has no metadata (no {META_KEY} and no {json_path})")
        text, where = json_path.read_text(), str(json_path)
    try:
        meta = json.loads(text)
    except ValueError as e:
        raise CheckpointError(f"checkpoint metadata in {where} is not valid JSON: {e}") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"checkpoint metadata in {where} is a {type(meta).__name__}, not a JSON object")
    return meta


def load(path: str | Path, template: Any) -> tuple[Any, dict]:
    """Returns (state shaped like template, meta).

    Raises CheckpointError when there is no `path.npz`, when it is not a readable npz archive
    (garbage, truncated, pickled arrays), when its arrays do not have exactly the template's
    leaf names (a checkpoint of another algorithm or version), or when an array's shape or
    dtype differs from the template's.
    """
    path = Path(path)
    npz = path.with_suffix(".npz")
    if not npz.is_file():
        raise CheckpointError(f"no checkpoint at {npz}")
    names, refs = leaf_names(template), jax.tree.leaves(template)
    opened = False  # the archive itself was read: a failure after it is in one of its arrays
    try:
        data = np.load(npz, allow_pickle=False)
        opened = isinstance(data, np.lib.npyio.NpzFile)
        if not opened:  # a lone .npy array under the npz name
            raise CheckpointError(f"checkpoint {npz} holds a single .npy array, not an npz archive")
        with data:
            stored = set(data.files) - {META_KEY}
            missing, extra = set(names) - stored, stored - set(names)
            if missing or extra:
                parts = [f"has no array {_listing(missing)}" if missing else "",
                         f"has arrays the state does not ({_listing(extra)})" if extra else ""]
                raise CheckpointError(
                    f"checkpoint {npz} was written for another state structure: it "
                    + " and ".join(p for p in parts if p)
                    + " (another algorithm or version?)"
                )
            meta = _read_meta(data, path)
            leaves = []
            for name, ref in zip(names, refs):
                a = data[name]
                want_dtype, want_shape = np.asarray(ref).dtype, np.shape(ref)
                if a.shape != want_shape or a.dtype != want_dtype:
                    raise CheckpointError(
                        f"checkpoint {npz}: {name} is {a.dtype}{list(a.shape)}, expected {want_dtype}{list(want_shape)}"
                    )
                leaves.append(jax.numpy.asarray(a))
    except CheckpointError:
        raise
    except _UNREADABLE as e:
        reason = " ".join(str(e).split())
        if "pickle" in reason and opened:  # an object array: its bytes are a pickle, never loaded
            raise CheckpointError(f"checkpoint {npz} holds a pickled (object) array, which policysearch never loads; "
                                  "a checkpoint holds numeric arrays only (another tool's file?)") from None
        if "pickle" in reason:  # NumPy's guess for bytes it does not recognize; never load those
            reason = "it is neither a zip archive nor a .npy array"
        raise CheckpointError(
            f"checkpoint {npz} is not a readable npz archive (corrupt or truncated?): {type(e).__name__}: {reason}"
        ) from None
    return jax.tree.unflatten(jax.tree.structure(template), leaves), meta
