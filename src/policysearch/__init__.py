"""policysearch: policy search for robot control in MuJoCo.

Guided policy search under unknown dynamics (KL-constrained LQR on local linear
models fitted with a GMM prior), guided policy search with neural networks, and
trust-region policy optimization, on MuJoCo tasks.

Importing the package enables JAX's 64-bit mode: the LQR's Riccati recursion and
the dynamics fits need float64. Networks that want float32 ask for it explicitly.

It also defaults OPENBLAS_NUM_THREADS to 1 (when policysearch is imported before
NumPy): JAX's CPU LAPACK calls (Cholesky, triangular solves) go through
OpenBLAS, whose threads contend with XLA's on small batched matrices; on a
2-core machine a batch of 20 triangular solves of size 59 took 336 ms with
OpenBLAS threading and 2 ms without (docs/design.md).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering without a screen
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
