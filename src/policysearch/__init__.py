"""policysearch: policy search for robot control in MuJoCo.

Guided policy search under unknown dynamics (KL-constrained LQR on local linear
models fitted with a GMM prior), guided policy search with neural-network policies (the
paper's Algorithm 1 and its mirror-descent form), known-dynamics guided policy search from a
demonstration, trust-region policy optimization (single path and vine) and paper 3's
baselines (REPS, RWR, CEM, PILCO, iLQG), on MuJoCo tasks (see the README).

Importing the package enables JAX's 64-bit mode: the LQR's Riccati recursion and
the dynamics fits need float64. Networks that want float32 ask for it explicitly.

It also defaults OPENBLAS_NUM_THREADS to 1 (when policysearch is imported before
NumPy): JAX's CPU LAPACK calls (Cholesky, triangular solves) go through
OpenBLAS, whose threads contend with XLA's on small batched matrices; on a
2-core machine a batch of 20 triangular solves of size 59 took 336 ms with
OpenBLAS threading and 2 ms without (docs/design.md).
"""

import os
from pathlib import Path

GL_DEFAULTED = "MUJOCO_GL" not in os.environ
"""Whether MUJOCO_GL was set here (not by the user): commands that never render may switch it off."""
os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering without a screen
GL_VALUES = ("egl", "osmesa", "glx", "glfw", "disable")
"""The MUJOCO_GL values MuJoCo accepts on Linux (with its synonyms of enable and disable)."""
_GL_ACCEPTED = GL_VALUES + ("", "enable", "enabled", "on", "true", "1", "disabled", "off", "false", "0", "wgl", "cgl")
GL_INVALID = None if os.environ["MUJOCO_GL"].lower().strip() in _GL_ACCEPTED else os.environ["MUJOCO_GL"]
"""The user's MUJOCO_GL when MuJoCo would refuse it (None otherwise). MuJoCo raises on import
for such a value, so it is switched to "disable" here: commands that do not render work,
and rendering says what is wrong (`policysearch.render`)."""
if GL_INVALID is not None:
    os.environ["MUJOCO_GL"] = "disable"
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys  # noqa: E402

# float64 without importing JAX here (it takes over a second, and the command line's
# listings and --help never need it): JAX reads JAX_ENABLE_X64 when it is first imported.
if "jax" in sys.modules:
    sys.modules["jax"].config.update("jax_enable_x64", True)
else:
    os.environ["JAX_ENABLE_X64"] = "1"

__version__ = "0.1.0"

CACHE_ENV = "POLICYSEARCH_COMPILATION_CACHE"
"""Directory of the persistent XLA compilation cache, or "off"."""


def cache_dir(env: str, name: str) -> Path | None:
    """A cache directory: $env when set (None when it is "off"), else
    $XDG_CACHE_HOME/policysearch/name (~/.cache/policysearch/name)."""
    value = os.environ.get(env)
    if value is not None and value.strip().lower() == "off":
        return None
    if value:
        return Path(value).expanduser()
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "policysearch" / name


def enable_compilation_cache(path: str | os.PathLike | None = None, max_bytes: int = 2**30) -> Path | None:
    """Keeps compiled XLA programs on disk so that later runs skip most compilation.

    A reacher2d run's first iterations spend about 10 s compiling; with the cache warm a
    3-iteration run took 5 s instead of 16 s (docs/design.md). The command line calls this;
    library users may. The directory is `path`, else $POLICYSEARCH_COMPILATION_CACHE, else
    $XDG_CACHE_HOME/policysearch/xla (~/.cache/...); the variable set to "off" disables it.
    Every program is cached, however fast it compiled (most of ours take well under JAX's
    default threshold of 1 s), and the least recently used entries go beyond max_bytes.

    Returns:
      The cache directory, or None when disabled.
    """
    path = cache_dir(CACHE_ENV, "xla") if path is None else Path(path).expanduser()
    if path is None:
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    jax.config.update("jax_compilation_cache_max_size", max_bytes)
    return path
