"""policysearch: policy search for robot control in MuJoCo.

Guided policy search under unknown dynamics (KL-constrained LQR on local linear
models fitted with a GMM prior), guided policy search with neural networks, and
trust-region policy optimization, on MuJoCo tasks.

Importing the package enables JAX's 64-bit mode: the LQR's Riccati recursion and
the dynamics fits need float64. Networks that want float32 ask for it explicitly.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering without a screen

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
