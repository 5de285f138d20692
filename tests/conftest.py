import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before NumPy loads OpenBLAS (see policysearch/__init__)

import tempfile  # noqa: E402

# The command line keeps compiled programs on disk; the CLI tests' subprocesses share this
# session's own directory instead of the user's cache.
os.environ["POLICYSEARCH_COMPILATION_CACHE"] = tempfile.mkdtemp(prefix="policysearch-xla-")

import pytest

import policysearch  # noqa: F401  (float64 before any JAX array is made)
from policysearch.run import TrainConfig, train


@pytest.fixture(scope="session")
def reacher_run(tmp_path_factory):
    """One 10-iteration LQR run on reacher2d (seed 0), shared by the learning tests."""
    out = tmp_path_factory.mktemp("reacher") / "run"
    train(TrainConfig(task="reacher2d", algo="lqr", iterations=10, seed=0, out=out))
    return out
