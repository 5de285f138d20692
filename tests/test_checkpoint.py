"""Tests of the npz + JSON checkpoints (policysearch.checkpoint) on small synthetic pytrees."""

import json
from typing import NamedTuple

import policysearch  # noqa: F401  (float64 before any JAX array is made)

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from policysearch import checkpoint
from policysearch.checkpoint import CheckpointError


class Inner(NamedTuple):
    flag: jax.Array  # [3] bool
    x: jax.Array  # [2, 2] float64


class State(NamedTuple):
    iteration: jax.Array  # [] int
    key: jax.Array  # [2] uint32
    w: jax.Array  # [4] float64
    inner: Inner


def make_state(seed: int = 0) -> State:
    rng = np.random.default_rng(seed)
    return State(
        iteration=jnp.asarray(7 + seed),
        key=jnp.asarray(jax.random.PRNGKey(seed), jnp.uint32),
        w=jnp.asarray(rng.normal(size=4)),
        inner=Inner(flag=jnp.asarray([True, False, seed % 2 == 0]), x=jnp.asarray(rng.normal(size=(2, 2)))),
    )


def one_line(err: pytest.ExceptionInfo, path) -> str:
    message = str(err.value)
    assert "\n" not in message and str(path) in message, message
    return message


def test_round_trip_is_exact_with_dtypes_and_metadata(tmp_path):
    state = make_state(1)
    meta = {"iteration": 8, "wall_s": 1.25, "task": "pointmass-v0"}
    checkpoint.save(tmp_path / "ckpt", state, meta)
    assert checkpoint.exists(tmp_path / "ckpt")
    loaded, meta_loaded = checkpoint.load(tmp_path / "ckpt", make_state(0))
    assert type(loaded) is State and type(loaded.inner) is Inner and meta_loaded == meta
    for name, a, b in zip(checkpoint.leaf_names(state), jax.tree.leaves(state), jax.tree.leaves(loaded)):
        assert np.asarray(a).dtype == np.asarray(b).dtype, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert loaded.key.dtype == jnp.uint32 and loaded.inner.flag.dtype == jnp.bool_
    assert loaded.w.dtype == jnp.float64 and jnp.issubdtype(loaded.iteration.dtype, jnp.integer)


def test_metadata_travels_inside_the_npz(tmp_path):
    meta = {"iteration": 3, "note": "inside"}
    checkpoint.save(tmp_path / "ckpt", make_state(), meta)
    with np.load(tmp_path / "ckpt.npz", allow_pickle=False) as z:
        assert json.loads(str(z[checkpoint.META_KEY])) == meta
        assert "inner.x" in z.files and z["inner.x"].shape == (2, 2)
    # A stale or missing JSON copy (a kill between the two writes) changes nothing.
    (tmp_path / "ckpt.json").write_text(json.dumps({"iteration": 1}))
    assert checkpoint.load(tmp_path / "ckpt", make_state())[1] == meta
    (tmp_path / "ckpt.json").unlink()
    assert checkpoint.load(tmp_path / "ckpt", make_state())[1] == meta


def test_missing_array_is_reported(tmp_path):
    state = make_state()
    arrays = {n: np.asarray(a) for n, a in zip(checkpoint.leaf_names(state), jax.tree.leaves(state))}
    del arrays["inner.x"]
    arrays[checkpoint.META_KEY] = np.asarray("{}")
    np.savez(tmp_path / "ckpt.npz", **arrays)
    with pytest.raises(CheckpointError) as err:
        checkpoint.load(tmp_path / "ckpt", state)
    assert "inner.x" in one_line(err, tmp_path / "ckpt.npz")


def test_other_structure_is_reported(tmp_path):
    """A checkpoint of another state (another algorithm): names on both sides differ."""

    class Other(NamedTuple):
        iteration: jax.Array
        theta: jax.Array

    checkpoint.save(tmp_path / "ckpt", Other(jnp.asarray(1), jnp.zeros(3)))
    with pytest.raises(CheckpointError) as err:
        checkpoint.load(tmp_path / "ckpt", make_state())
    message = one_line(err, tmp_path / "ckpt.npz")
    assert "another state structure" in message and "theta" in message and "inner.x" in message


def test_wrong_shape_is_reported(tmp_path):
    state = make_state()
    checkpoint.save(tmp_path / "ckpt", state._replace(w=jnp.zeros(5)))
    with pytest.raises(CheckpointError) as err:
        checkpoint.load(tmp_path / "ckpt", state)
    message = one_line(err, tmp_path / "ckpt.npz")
    assert "w is float64[5], expected float64[4]" in message


def test_wrong_dtype_is_reported(tmp_path):
    state = make_state()
    checkpoint.save(tmp_path / "ckpt", state._replace(key=state.key.astype(jnp.int32)))
    with pytest.raises(CheckpointError) as err:
        checkpoint.load(tmp_path / "ckpt", state)
    assert "key is int32[2], expected uint32[2]" in one_line(err, tmp_path / "ckpt.npz")


def test_reserved_leaf_name_is_refused_before_writing(tmp_path):
    bad = {checkpoint.META_KEY: jnp.zeros(2), "w": jnp.ones(2)}
    with pytest.raises(CheckpointError, match=checkpoint.META_KEY):
        checkpoint.save(tmp_path / "ckpt", bad)
    assert not checkpoint.exists(tmp_path / "ckpt") and not list(tmp_path.iterdir())


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty"])
def test_corrupt_file_is_one_line_naming_the_path(tmp_path, damage):
    state = make_state()
    checkpoint.save(tmp_path / "ckpt", state, {"iteration": 7})
    npz = tmp_path / "ckpt.npz"
    raw = npz.read_bytes()
    npz.write_bytes({"truncated": raw[: len(raw) // 2], "garbage": b"\x80\x04not a checkpoint" * 64, "empty": b""}[damage])
    with pytest.raises(CheckpointError) as err:
        checkpoint.load(tmp_path / "ckpt", state)
    assert "not a readable npz archive" in one_line(err, npz)
    assert err.value.__cause__ is None and err.value.__suppress_context__


def test_missing_file_is_reported(tmp_path):
    with pytest.raises(CheckpointError) as err:
        checkpoint.load(tmp_path / "nothing", make_state())
    one_line(err, tmp_path / "nothing.npz")


def test_an_object_array_is_refused_as_a_pickle_not_as_a_broken_archive(tmp_path):
    state = make_state()
    arrays = {n: np.asarray(a) for n, a in zip(checkpoint.leaf_names(state), jax.tree.leaves(state))}
    arrays["w"] = np.array([{"run": "me"}, 1, 2, 3], dtype=object)  # its bytes are a pickle
    arrays[checkpoint.META_KEY] = np.asarray("{}")
    np.savez(tmp_path / "ckpt.npz", **arrays)
    with pytest.raises(CheckpointError) as err:
        checkpoint.load(tmp_path / "ckpt", state)
    message = one_line(err, tmp_path / "ckpt.npz")
    assert "holds a pickled (object) array, which policysearch never loads" in message
    assert "not a readable npz archive" not in message
