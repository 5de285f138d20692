import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before NumPy loads OpenBLAS (see policysearch/__init__)

import tempfile  # noqa: E402

# The command line keeps compiled programs on disk; the CLI tests' subprocesses share this
# session's own directory instead of the user's cache.
os.environ["POLICYSEARCH_COMPILATION_CACHE"] = tempfile.mkdtemp(prefix="policysearch-xla-")

import gc  # noqa: E402

import jax  # noqa: E402
import pytest  # noqa: E402

import policysearch  # noqa: F401  (float64 before any JAX array is made)
from policysearch.run import TrainConfig, train


@pytest.fixture(scope="session")
def reacher_run(tmp_path_factory):
    """One 10-iteration LQR run on reacher2d (seed 0), shared by the learning tests."""
    out = tmp_path_factory.mktemp("reacher") / "run"
    train(TrainConfig(task="reacher2d", algo="lqr", iterations=10, seed=0, out=out))
    return out


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Each test file's compiled programs are dropped when the file is done.

    XLA's CPU backend maps every compiled program's code into the process in a few memory
    regions. Kept for the whole suite, they passed Linux's limit of 65,530 mappings per process
    (vm.max_map_count) about 400 tests in, and the process died with a segmentation fault;
    dropping them lets the next file reuse the regions."""
    yield
    jax.clear_caches()
    gc.collect()


def assert_demo_fits(task, demo, limit: float) -> None:
    """A shipped demonstration has the task's shapes, finite gains, actions within +-limit
    (the motors' range), and was made with the task's frame_skip for its model file."""
    import numpy as np

    from policysearch.tasks.demo import model_digest

    T, dX, dU = task.T, task.dX, task.dU
    assert demo.X.shape == (T, dX) and demo.U.shape == (T, dU) and demo.K.shape == (T, dU, dX)
    assert np.all(np.isfinite(demo.K)) and np.all(np.abs(demo.U) <= limit)
    assert demo.meta["frame_skip"] == task.frame_skip and demo.meta["model_sha256"] == model_digest(task.xml)
