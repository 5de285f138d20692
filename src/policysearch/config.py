"""Every configuration dataclass of the library, in one module that imports nothing heavy.

The command line builds `--help` and checks flags from these classes, so they must load
without JAX or MuJoCo (which take seconds to import). Each class is re-exported by the
module it configures (`policysearch.local_lqr.TrajConfig`, `policysearch.algos.lqr_flm.Config`,
...). Every default lives here once; its comment says where it comes from (the papers are
summarized in docs/maths.md).

Range checks run in `__post_init__` and raise `ValueError` with one line naming the field,
the value and what is allowed (the command line prints it as it is).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import re
from pathlib import Path
from typing import Any, ClassVar, Literal

from policysearch.errors import InputError


class ConfigError(InputError):
    """A setting out of range or not one of the allowed values."""


def field_docs(cls: type) -> dict[str, str]:
    """The trailing `# comment` of each field line in a dataclass's source and its dataclass
    bases' (its one-line docs, shown by `--help` and `policysearch tasks NAME`), or, for a
    field line without one, the `#` comment lines right above it; {} when the source is not
    available."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):  # a subclass's comment wins over its base's
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = inspect.getsource(klass)
        except (OSError, TypeError):
            continue
        above: list[str] = []
        for line in source.splitlines():
            comment = re.match(r"\s+#\s?(.*)$", line)
            if comment:
                above.append(comment.group(1).strip())
                continue
            m = re.match(r"\s+(\w+)\s*:[^=#]+=[^#]*(?:#\s*(.*))?$", line)
            if m and (m.group(2) or above):
                docs[m.group(1)] = (m.group(2) or " ".join(above)).strip()
            above = []
    return docs


def _check_types(section: str, obj) -> None:
    """Every int, float and bool field holds a value of its type, and every float is finite
    (NaN and infinities are refused before any range check can misread them)."""
    for f in dataclasses.fields(obj):
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        value = getattr(obj, f.name)
        if kind == "float":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{section}{f.name}={value!r} is not a number; allowed: a finite float")
            if not math.isfinite(value):
                raise ConfigError(f"{section}{f.name}={value!r} is not a finite number; allowed: a finite float")
        elif kind == "int" and (isinstance(value, bool) or not isinstance(value, int)):
            raise ConfigError(f"{section}{f.name}={value!r} is not an integer")
        elif kind == "bool" and not isinstance(value, bool):
            raise ConfigError(f"{section}{f.name}={value!r} is not true or false")


def _check(section: str, obj, checks) -> None:
    for name, ok, allowed in checks:
        if not ok:
            raise ConfigError(f"{section}{name}={getattr(obj, name)!r} is out of range; allowed: {allowed}")


def _choice(section: str, obj, name: str, allowed: tuple[str, ...]) -> None:
    if getattr(obj, name) not in allowed:
        raise ConfigError(f"{section}{name}={getattr(obj, name)!r} is not valid; allowed: {', '.join(allowed)}")


# ----------------------------------------------------------------------------- LQR family


@dataclasses.dataclass(frozen=True)
class InitialControllerConfig:
    """The initial linear-Gaussian controller of a task that supplies none
    (`local_lqr.initial_controller`; docs/maths.md sec. 2, "Initial controllers"). Every
    algorithm on linear-Gaussian controllers starts from it, so that they compare fairly."""

    section: ClassVar[str] = "traj."  # prefix of this config's flags in error messages

    init: Literal["lqr", "pd"] = "lqr"  # initial controller: LQR holding x0, or PD around x0
    init_var: float = 1.0  # initial controller's action variance (reference code: 1.0)
    init_gain: float = 1.0  # PD position gain (init="pd") or LQR state cost (init="lqr")
    init_vel_mult: float = 0.5  # PD velocity gain relative to position gain (init="pd")

    def __post_init__(self):
        _check_types(self.section, self)
        _check(self.section, self, [
            ("init_var", 0 < self.init_var <= 1e6, "in (0, 1e6]"),
            ("init_gain", 1e-8 <= self.init_gain <= 1e6, "in [1e-8, 1e6]"),
            ("init_vel_mult", self.init_vel_mult >= 0, ">= 0"),
        ])
        _choice(self.section, self, "init", ("lqr", "pd"))


@dataclasses.dataclass(frozen=True)
class TrajConfig(InitialControllerConfig):
    """Local models and the KL-constrained LQR update of one controller per condition
    (Levine & Abbeel 2014, sec. 3; docs/maths.md sec. 1-2).

    Defaults are the paper's and, where it is silent, the authors' reference code's.
    """

    section: ClassVar[str] = "traj."  # prefix of this config's flags in error messages

    kl_step: float = 1.0  # epsilon = kl_step * step_mult * T (reference experiments: 1.0)
    min_step_mult: float = 0.01
    max_step_mult: float = 10.0
    prior: Literal["gmm", "none"] = "gmm"  # dynamics prior
    prior_strength: float = 1.0  # multiplies the prior's pseudo-counts m and n0
    max_clusters: int = 20  # GMM clusters at most
    min_samples_per_cluster: int = 40  # transitions per GMM cluster
    buffer_size: int = 20  # recent trajectories per condition kept for the GMM
    gmm_iters: int = 100  # EM iterations at most (fit from scratch)
    # EM iterations at most when warm-starting from the last iteration's mixture (the reference
    # code runs these to convergence too; one step per iteration learns as well and is 6x
    # cheaper, measured in docs/design.md; gmm_warm_iters = gmm_iters restores the reference rule)
    gmm_warm_iters: int = 1
    dynamics_reg: float = 1e-6  # added to Sigma_{xu,xu} before conditioning
    reject_shrink: float = 0.5  # step_mult factor after a rejected iteration
    # A condition whose update has no positive-definite Q_uu at any eta: "reject" it (shrink
    # the step, fall back to the last accepted model, log cond<m>:no_pd_t<t>) or "stop" the run
    # (exit code 3, the last completed iteration saved).
    no_pd: Literal["reject", "stop"] = "reject"
    dual_iters: int = 50  # dual-search (eta) iterations at most (reference code: 50)

    def __post_init__(self):
        super().__post_init__()
        s = self.section
        _check(s, self, [
            ("kl_step", self.kl_step > 0, "> 0"),
            ("max_step_mult", self.max_step_mult > 0, "> 0"),
            ("min_step_mult", 0 < self.min_step_mult <= self.max_step_mult, "in (0, max_step_mult]"),
            ("prior_strength", self.prior_strength > 0, "> 0"),
            ("max_clusters", self.max_clusters >= 2, ">= 2"),
            ("min_samples_per_cluster", self.min_samples_per_cluster >= 1, ">= 1"),
            ("buffer_size", self.buffer_size >= 1, ">= 1"),
            ("gmm_iters", self.gmm_iters >= 0, ">= 0"),
            ("gmm_warm_iters", self.gmm_warm_iters >= 0, ">= 0"),
            ("dynamics_reg", self.dynamics_reg >= 0, ">= 0"),
            ("reject_shrink", 0 < self.reject_shrink < 1, "in (0, 1)"),
            ("dual_iters", self.dual_iters >= 1, ">= 1"),
        ])
        _choice(s, self, "prior", ("gmm", "none"))
        _choice(s, self, "no_pd", ("reject", "stop"))


@dataclasses.dataclass(frozen=True)
class LQRFLMConfig(TrajConfig):
    """`lqr`: KL-constrained LQR with fitted local models, one controller per condition
    (Levine & Abbeel 2014, sec. 3). The paper uses 5 samples with the GMM prior, 20 without."""

    section: ClassVar[str] = "lqr."

    samples: int = 5  # rollouts per condition per iteration (paper: 5 with the GMM, 20 without)

    def __post_init__(self):
        super().__post_init__()
        _check(self.section, self, [("samples", self.samples >= 2, ">= 2")])


# ----------------------------------------------------------------------------- reweighting baselines


@dataclasses.dataclass(frozen=True)
class WeightingConfig(InitialControllerConfig):
    """What every sample-reweighting baseline shares, on controllers or on a network: the
    samples per iteration and what a sample is weighted by (`policysearch.reweight`)."""

    samples: int = 20  # rollouts per condition per iteration (paper 3: 20 and 100)
    # What a sample is weighted by at step t: its whole cost ("episode", the episodic methods
    # the paper compares with) or its cost from t on ("cost_to_go", as PoWER and PI2 do)
    weighting: Literal["episode", "cost_to_go"] = "episode"  # a sample's whole cost, or its cost from t on

    def __post_init__(self):
        super().__post_init__()
        _check(self.section, self, [("samples", self.samples >= 2, ">= 2")])
        _choice(self.section, self, "weighting", ("episode", "cost_to_go"))


@dataclasses.dataclass(frozen=True)
class ReweightConfig(WeightingConfig):
    """The settings the sample-reweighting baselines share (`policysearch.reweight`;
    docs/maths.md sec. 5): each iteration weights the samples of every condition's
    linear-Gaussian controller by their cost and refits the controller, per time step, by
    weighted ridge regression of u_t on x_t. Levine & Abbeel 2014 (sec. 5.1) ran them with
    20 and 100 samples per iteration; they start from the same controller as `lqr`."""

    # The old controller's gains and covariance as a prior worth this many samples against the
    # weights' effective sample size (20 samples cannot determine a gain matrix of dX columns
    # alone; docs/maths.md sec. 5)
    prior_samples: float = 2.0
    min_var: float = 1e-6  # added to the refitted action covariance's diagonal

    def __post_init__(self):
        super().__post_init__()
        _check(self.section, self, [
            ("prior_samples", self.prior_samples > 0, "> 0"),
            ("min_var", self.min_var >= 0, ">= 0"),
        ])


@dataclasses.dataclass(frozen=True)
class CEMConfig(ReweightConfig):
    """`cem`: the cross-entropy method (Rubinstein & Kroese 2004): the best fraction of the
    samples, refitted with equal weights."""

    section: ClassVar[str] = "cem."

    elite_frac: float = 0.2  # fraction of the samples refitted (at least 2 samples)

    def __post_init__(self):
        super().__post_init__()
        _check(self.section, self, [("elite_frac", 0 < self.elite_frac <= 1, "in (0, 1]")])


@dataclasses.dataclass(frozen=True)
class RWRConfig(ReweightConfig):
    """`rwr`: reward-weighted regression (Peters & Schaal 2007; Kober & Peters 2009): weights
    exp(-beta (c - c_min) / (c_max - c_min)) of the sample costs c."""

    section: ClassVar[str] = "rwr."

    beta: float = 10.0  # inverse temperature on the cost range of the batch

    def __post_init__(self):
        super().__post_init__()
        _check(self.section, self, [("beta", self.beta > 0, "> 0")])


@dataclasses.dataclass(frozen=True)
class REPSConfig(ReweightConfig):
    """`reps`: episodic relative entropy policy search (Peters et al. 2010): weights
    exp(-c / eta), eta from the dual of max E[-c] s.t. KL(q || p) <= epsilon between the new
    and the sampled distribution, solved by a bounded optimizer (L-BFGS-B)."""

    section: ClassVar[str] = "reps."

    epsilon: float = 1.0  # the KL bound between successive sample distributions (< log samples to bind)

    def __post_init__(self):
        super().__post_init__()
        _check(self.section, self, [("epsilon", self.epsilon > 0, "> 0")])


@dataclasses.dataclass(frozen=True)
class REPSPseudoConfig(REPSConfig):
    """`reps-pseudo`: REPS with pseudo-samples (Lioutikov et al. 2014; paper 3's "REPS (20 +
    500)"): time-varying linear-Gaussian dynamics fitted to the real samples generate
    `pseudo_samples` more rollouts of the controller, and REPS weights all of them."""

    section: ClassVar[str] = "reps-pseudo."

    pseudo_samples: int = 500  # rollouts of the fitted dynamics per condition per iteration (paper: 500)
    dynamics_reg: float = 1e-6  # added to Sigma_{xu,xu} of the least-squares dynamics fit

    def __post_init__(self):
        super().__post_init__()
        _check(self.section, self, [
            ("pseudo_samples", self.pseudo_samples >= 1, ">= 1"),
            ("dynamics_reg", self.dynamics_reg >= 0, ">= 0"),
        ])


@dataclasses.dataclass(frozen=True)
class PILCOConfig(InitialControllerConfig):
    """`pilco`: PILCO (Deisenroth & Rasmussen 2011) on one time-varying linear controller per
    condition, the model-based baseline of Levine & Abbeel 2014, sec. 5.1: Gaussian-process
    dynamics fitted to every transition seen, the state distribution propagated through them
    by moment matching, and the expected cost minimized by L-BFGS on its exact gradient
    (docs/maths.md sec. 5.3). The paper gave it 5 rollouts per iteration."""

    section: ClassVar[str] = "pilco."

    samples: int = 5  # rollouts per condition per iteration (paper 3: 5, for its computational cost)
    max_points: int = 150  # GP training points per iteration (a subset of the buffer; cost grows as its square)
    recent_frac: float = 0.5  # share of the GP's points drawn from the newest iteration's transitions
    buffer_points: int = 20000  # transitions kept (oldest dropped first)
    gp_iters: int = 100  # L-BFGS steps of the hyperparameter fit (warm-started from the last)
    policy_iters: int = 30  # L-BFGS steps on the expected cost per condition and iteration
    noise_scale: float = 1.0  # the sampled (and predicted) action covariance: this x the initial controller's
    # Minimize sum_t E[l_t] + risk x sd[l_t] (Deisenroth & Rasmussen 2011, sec. 2.3): > 0 shuns
    # what the model is unsure of, < 0 seeks it out; 0 is PILCO's expected cost, which on the
    # tasks' unbounded costs (not PILCO's saturating one) chases the GP's errors
    risk: float = 1.0  # weight of the predicted cost's standard deviation per step (docs/design.md: 0 exploits the model on the swimmer)
    min_state_var: float = 1e-6  # floor of the initial state covariance's diagonal
    # conditions whose controllers are optimized at once, each in a thread of its own (the
    # compiled optimization releases the GIL); 0: one per core. The result does not depend on it.
    threads: int = 0

    def __post_init__(self):
        super().__post_init__()
        _check(self.section, self, [
            ("samples", self.samples >= 1, ">= 1"),
            ("threads", self.threads >= 0, ">= 0"),
            ("max_points", self.max_points >= 2, ">= 2"),
            ("recent_frac", 0 <= self.recent_frac <= 1, "in [0, 1]"),
            ("buffer_points", self.buffer_points >= self.max_points, ">= max_points"),
            ("gp_iters", self.gp_iters >= 0, ">= 0"),
            ("policy_iters", self.policy_iters >= 0, ">= 0"),
            ("noise_scale", self.noise_scale >= 0, ">= 0"),
            ("min_state_var", self.min_state_var > 0, "> 0"),
        ])


@dataclasses.dataclass(frozen=True)
class ILQRConfig:
    """The iLQR/iLQG planner on MuJoCo's own derivatives (`policysearch.ilqr`; docs/maths.md
    sec. 5.2). Where the papers are silent the settings are Tassa, Erez & Todorov 2012's."""

    section: ClassVar[str] = "ilqr."

    regularize: Literal["control", "state"] = "control"  # mu I on Q_uu (Levenberg-Marquardt) or on V_ss (Tassa et al.)
    mu_init: float = 1.0  # the regularization mu at the start
    mu_min: float = 1e-6  # below it mu is set to 0
    mu_max: float = 1e10  # beyond it no step decreases the cost: the planner stops, keeping its best plan
    mu_factor: float = 1.6  # the schedule's base factor (Tassa et al.: 1.6)
    backtracks: int = 10  # line-search steps alpha = 1, 1/2, ... tried
    min_ratio: float = 0.0  # accept a step whose cost falls by this times the predicted fall (and > 0)
    # converged when the predicted fall of the full step is below tol * |cost|, at the current mu and
    # without regularization
    tol: float = 1e-7
    fd_eps: float = 1e-6  # finite-difference step of the derivatives
    centred: bool = True  # central differences in mjd_transitionFD (False: forward, half the cost)
    limits: Literal["none", "squash"] = "none"  # control limits: none, or u = mid + half tanh(v) within ctrlrange
    squash_penalty: float = 0.0  # limits="squash": + this x |v|^2 per step (keeps tanh(v) out of saturation)
    threads: int = 0  # threads computing the derivatives, split over time steps (0: every core)

    def __post_init__(self):
        _check_types(self.section, self)
        _check(self.section, self, [
            ("mu_init", self.mu_init >= 0, ">= 0"),
            ("mu_min", self.mu_min > 0, "> 0"),
            ("mu_max", self.mu_max > self.mu_min, "> mu_min"),
            ("mu_factor", self.mu_factor > 1, "> 1"),
            ("backtracks", self.backtracks >= 1, ">= 1"),
            ("min_ratio", 0 <= self.min_ratio < 1, "in [0, 1)"),
            ("tol", self.tol >= 0, ">= 0"),
            ("fd_eps", self.fd_eps > 0, "> 0"),
            ("squash_penalty", self.squash_penalty >= 0, ">= 0"),
            ("threads", self.threads >= 0, ">= 0"),
        ])
        _choice(self.section, self, "limits", ("none", "squash"))
        _choice(self.section, self, "regularize", ("control", "state"))


# The gait planner's settings. mu_max 1e3: a window's optimization gives up once mu passes 1e3
# and the gait goes on with its best plan. With the default 1e10 the windows kept regularizing
# harder instead, and 43 of the walker demonstration check's 100 noisy rollouts fell; with 1e3, 1 did.
GAIT_PLANNER = ILQRConfig(mu_init=1e-3, mu_max=1e3, fd_eps=1e-6, centred=False, limits="squash", squash_penalty=1e-3)


@dataclasses.dataclass(frozen=True)
class GaitConfig:
    """Receding-horizon planning of a gait and the tracking gains that stabilize it (the
    walker's demonstration, scripts/make_demo.py, and its push-recovery plans;
    `ilqr.plan_gait`)."""

    horizon: int = 100  # planning window in control steps
    commit: int = 5  # control steps executed per window
    iters: int = 4  # iLQR iterations per window (the first window gets 3x)
    tail: int = 100  # steps planned beyond the episode for the gains (they do not fade at its end)
    planner: ILQRConfig = GAIT_PLANNER  # the iLQR's settings (forward differences, squashed actions)
    track_state: float = 0.1  # gains: + track_state |x - X_t|^2 (all of x but the untracked coordinates)
    track_action: float = 5.0  # gains: + track_action |u - U_t|^2 (smaller, smoother gains)
    outlier_factor: float = 0.0  # gains: a step whose Jacobian's norm passes this x the median takes its neighbour's (0: off)
    retries: int = 0  # a window that falls (the task's `unhealthy`) is replanned from `backtrack` steps earlier, this many times
    backtrack: int = 45  # control steps a retry goes back

    def __post_init__(self):
        _check("gait.", self, [
            ("horizon", self.horizon >= 1, ">= 1"),
            ("commit", 1 <= self.commit <= self.horizon, "in [1, horizon]"),
            ("iters", self.iters >= 1, ">= 1"),
            ("tail", self.tail >= 0, ">= 0"),
            ("retries", self.retries >= 0, ">= 0"),
            ("backtrack", self.backtrack >= 0, ">= 0"),
        ])


@dataclasses.dataclass(frozen=True)
class ILQGConfig(InitialControllerConfig, ILQRConfig):
    """`ilqg`: iLQG with the known model (MuJoCo's finite-difference derivatives), a planner
    and the reference line of Levine & Abbeel 2014, sec. 5.1: one iteration is a backward
    pass and a line search; it starts from one sample of `lqr`'s initial controller."""

    section: ClassVar[str] = "ilqg."

    ctrl_var: float = 1e-6  # action variance of the controller `eval` and `render` run

    def __post_init__(self):
        InitialControllerConfig.__post_init__(self)
        ILQRConfig.__post_init__(self)
        _check(self.section, self, [("ctrl_var", self.ctrl_var > 0, "> 0")])


# ----------------------------------------------------------------------------- networks


ACTIVATION_NAMES = ("softplus", "relu", "tanh")
# Network sizes beyond these are typing errors rather than experiments (a width of 1e8 grew by
# 2 GB every 5 s before any error); MAX_ITERATIONS bounds --iterations as MAX_SEED bounds seeds.
MAX_WIDTH = 65_536
MAX_DEPTH = 64
MAX_ITERATIONS = 10_000_000


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """A neural-network Gaussian policy and its supervised fit (`policysearch.policy`)."""

    # Defaults measured in docs/design.md: the paper's single soft-rectifier layer fits the
    # controllers too loosely, and ReLU networks extrapolate linearly and ran away in closed loop.
    width: int = 64  # hidden units per layer (the paper does not give its width)
    depth: int = 2  # hidden layers (paper: one)
    activation: Literal["softplus", "relu", "tanh"] = "tanh"  # paper: soft rectifier log(1 + e^z)
    steps: int = 2000  # Adam steps per supervised fit
    batch_size: int = 128  # points per Adam step (reference code: 25)
    lr: float = 3e-3  # Adam learning rate (reference code: 1e-3)
    # How the regression weighs the action error at a point: by the controller's precision there
    # ("precision": the KL's weighting, the paper's) or the same at every point ("uniform": the
    # precisions' mean; measured on the walker in docs/design.md). The noise is set from the
    # precisions either way.
    weighting: Literal["precision", "uniform"] = "precision"
    # The fit returns the mean of its last average * steps Adam iterates (Polyak-Ruppert tail
    # averaging; 0: the last iterate), which steadies a network from one fit to the next.
    average: float = 0.0
    # State-noise augmentation of the S-step (guided policy search only; docs/design.md,
    # "Augmenting the fit with perturbed states"): each sampled state is copied `augment` times,
    # each copy x + augment_std * s_t * eps (eps ~ N(0, I), s_t the per-dimension spread of the
    # condition's samples at step t, observed dimensions only) and labelled by the controller's
    # mean action there, K_t x + k_t.
    # It shows the network the controller's feedback around its samples, not only its actions on
    # them. On the walker it made the network fall more (the controllers' gains have spikes).
    augment: int = 0  # perturbed copies of each sampled state (0: none, the paper's fit)
    augment_std: float = 0.5  # their noise, in units of the samples' spread at each step

    def __post_init__(self):
        _check_types("policy.", self)
        _check("policy.", self, [
            ("width", 1 <= self.width <= MAX_WIDTH, f"in [1, {MAX_WIDTH}]"),
            ("depth", 0 <= self.depth <= MAX_DEPTH, f"in [0, {MAX_DEPTH}]"),
            ("steps", 0 <= self.steps <= 10_000_000, "in [0, 10000000]"),
            ("batch_size", 1 <= self.batch_size <= 1_000_000, "in [1, 1000000]"),
            ("lr", self.lr > 0, "> 0"),
            ("average", 0 <= self.average <= 1, "in [0, 1] (the fraction of the fit's steps averaged)"),
            ("augment", 0 <= self.augment <= 64, "in [0, 64] (perturbed copies of each sampled state)"),
            ("augment_std", 0 <= self.augment_std < float("inf"), ">= 0 and finite"),
        ])
        _choice("policy.", self, "activation", ACTIVATION_NAMES)
        _choice("policy.", self, "weighting", ("precision", "uniform"))


@dataclasses.dataclass(frozen=True)
class MDGPSConfig:
    """`mdgps`: mirror-descent guided policy search (docs/maths.md sec. 3): the C-step's
    settings (`traj`, the LQR family's) and the policy's."""

    samples: int = 5  # rollouts of each controller per iteration
    traj: TrajConfig = TrajConfig()  # dynamics, GMM prior, KL step, initial controllers
    policy: PolicyConfig = PolicyConfig()
    init_policy_std: float = 1.0  # policy noise before its first fit
    eval_rollouts: int = 1  # rollouts of the policy's mean per condition in `evaluate` (0: none)
    # Step adaptation from the controllers' predicted and actual costs ("classic", as lqr), or
    # from the policy's linearizations ("policy", the reference code's rule for sampling the policy).
    step_rule: Literal["classic", "policy"] = "classic"
    # What is rolled out from iteration 2 on: the controllers ("controllers", docs/maths.md sec. 3)
    # or the network with its noise ("policy", the reference code's on-policy MDGPS): the S-step
    # then labels the states the network itself visits, which keeps it from drifting off the
    # controllers' states in closed loop (docs/design.md, "Sampling the network").
    sample: Literal["controllers", "policy"] = "policy"
    # The S-step fits the samples of the last policy_buffer iterations, this one's included,
    # all toward the current controllers (1: this iteration's only, the paper's). The walker's
    # network needs more rollouts than one iteration has (docs/design.md, "Walker").
    policy_buffer: int = 1

    def __post_init__(self):
        _check_types("mdgps.", self)
        _check("mdgps.", self, [
            ("samples", self.samples >= 2, ">= 2"),
            ("init_policy_std", self.init_policy_std > 0, "> 0"),
            ("eval_rollouts", self.eval_rollouts >= 0, ">= 0"),
            ("policy_buffer", self.policy_buffer >= 1, ">= 1 (iterations, this one included)"),
        ])
        _choice("mdgps.", self, "step_rule", ("classic", "policy"))
        _choice("mdgps.", self, "sample", ("controllers", "policy"))


@dataclasses.dataclass(frozen=True)
class GPSConfig:
    """`gps`: guided policy search with unknown dynamics, Levine & Abbeel 2014's Algorithm 1
    (docs/maths.md sec. 4): per-condition controllers updated by the KL-constrained LQR with the
    policy-agreement term lambda_{i,t} KL(p_i || pi_theta), the network fitted to minimize
    sum lambda_{i,t} KL(pi_theta || p_i) on the same samples, and lambda += nu KL after each
    iteration (a penalty method)."""

    samples: int = 5  # rollouts of each controller per iteration (paper: 5 with the GMM prior)
    traj: TrajConfig = TrajConfig()  # dynamics, GMM prior, KL step, initial controllers
    policy: PolicyConfig = PolicyConfig()
    init_policy_std: float = 1.0  # policy noise before its first fit
    eval_rollouts: int = 1  # rollouts of the policy's mean per condition in `evaluate` (0: none)
    nu: float = 10.0  # multiplier step: lambda_{i,t} += nu * KL_{i,t} after each iteration (paper: 10; the results page uses 0.01 on every task, docs/design.md)
    init_lambda: float = 0.01  # lambda_{i,t} before the first increment (reference code's initial policy weight)
    max_lambda: float = 1e6  # lambda is capped here (a penalty method's multipliers grow without bound)
    # Penalty on the policy's entropy, as a fraction of the KL's curvature: sigma^2 =
    # (1 - entropy_penalty) / mean precision (paper sec. 4: speeds convergence; 0: none)
    entropy_penalty: float = 0.0
    # The S-step fits the samples of the last policy_buffer iterations, this one's included,
    # all toward the current controllers (1: this iteration's only, the paper's). The walker's
    # network needs more rollouts than one iteration has (docs/design.md, "Walker").
    policy_buffer: int = 1

    def __post_init__(self):
        _check_types("gps.", self)
        _check("gps.", self, [
            ("samples", self.samples >= 2, ">= 2"),
            ("init_policy_std", self.init_policy_std > 0, "> 0"),
            ("eval_rollouts", self.eval_rollouts >= 0, ">= 0"),
            ("nu", self.nu >= 0, ">= 0"),
            ("init_lambda", self.init_lambda > 0, "> 0 (the policy fit is weighted by lambda)"),
            ("max_lambda", self.max_lambda >= self.init_lambda, ">= init_lambda"),
            ("entropy_penalty", 0 <= self.entropy_penalty < 1, "in [0, 1)"),
            ("policy_buffer", self.policy_buffer >= 1, ">= 1 (iterations, this one included)"),
        ])


@dataclasses.dataclass(frozen=True)
class GPSKnownConfig(GPSConfig):
    """`gps-known`: guided policy search with the simulator as a known model (Levine & Koltun
    2013, 2014; docs/maths.md sec. 3.6): each condition's initial controller (the walker's
    demonstration), optionally optimized by iLQR first (`plan_iterations`; 0, the default,
    keeps it as it is); then `gps`'s iterations, with the local dynamics taken from MuJoCo's
    derivatives along each controller's mean instead of a fit."""

    traj: TrajConfig = TrajConfig(prior="none")  # KL step, initial controllers (no dynamics fit: no prior)
    planner: ILQRConfig = ILQRConfig()  # the initial trajectory optimization and the derivatives
    # iLQR iterations from each initial controller before the first samples; 0: the task's initial
    # controller unchanged, e.g. the walker's stabilized demonstration (docs/design.md)
    plan_iterations: int = 0
    dyn_noise: float = 1e-6  # isotropic noise of the known dynamics (the LQR's marginals need one)
    # where the model is linearized each iteration: along each controller's noise-free rollout
    # ("mean"), or at every sample's states, averaged, with the residuals' covariance as the
    # noise ("samples"; docs/maths.md sec. 3.6)
    linearize: Literal["mean", "samples"] = "mean"

    def __post_init__(self):
        super().__post_init__()
        _check("gps_known.", self, [
            ("plan_iterations", self.plan_iterations >= 0, ">= 0"),
            ("dyn_noise", self.dyn_noise > 0, "> 0"),
        ])


@dataclasses.dataclass(frozen=True)
class ReweightNetConfig(WeightingConfig):
    """The reweighting baselines on a neural-network policy (`algos/reweight_net.py`;
    docs/maths.md sec. 5.1), paper 3's Figure 2: each iteration rolls out the network with its
    noise, weights the samples by their cost as `cem`/`rwr` do, and refits it by weighted
    maximum likelihood: the weighted regression of the actions taken on the observations,
    then the weighted residual variance as its noise. The first iteration samples `lqr`'s
    initial controllers, as `mdgps` does (for the walker, paper 3 initialized CEM and RWR from
    samples of the demonstration's controller)."""

    policy: PolicyConfig = PolicyConfig()
    min_std: float = 1e-3  # floor of the refitted noise's standard deviation
    eval_rollouts: int = 1  # rollouts of the network's mean per condition in `evaluate` (0: none)

    def __post_init__(self):
        super().__post_init__()
        _check(self.section, self, [
            ("min_std", self.min_std > 0, "> 0"),
            ("eval_rollouts", self.eval_rollouts >= 0, ">= 0"),
        ])
        if self.policy.augment:
            raise ConfigError(f"{self.section}policy.augment={self.policy.augment} is not valid here; allowed: 0 (these "
                              "baselines refit the actions taken, and no controller labels a perturbed state)")


@dataclasses.dataclass(frozen=True)
class CEMNetConfig(ReweightNetConfig):
    """`cem-net`: the cross-entropy method on a network policy (the elite fraction refitted)."""

    section: ClassVar[str] = "cem-net."

    elite_frac: float = 0.2  # fraction of each condition's samples refitted (at least 2)

    def __post_init__(self):
        super().__post_init__()
        _check(self.section, self, [("elite_frac", 0 < self.elite_frac <= 1, "in (0, 1]")])


@dataclasses.dataclass(frozen=True)
class RWRNetConfig(ReweightNetConfig):
    """`rwr-net`: reward-weighted regression of a network policy."""

    section: ClassVar[str] = "rwr-net."

    beta: float = 10.0  # inverse temperature on the cost range of each condition's batch

    def __post_init__(self):
        super().__post_init__()
        _check(self.section, self, [("beta", self.beta > 0, "> 0")])


@dataclasses.dataclass(frozen=True)
class TRPOConfig:
    """`trpo`: trust-region policy optimization (Schulman et al. 2015; docs/maths.md sec. 4)
    with a Gaussian MLP policy, single-path rollouts with a learned value function and GAE,
    or the paper's vine: branch rollouts of K actions from a rollout set of saved states."""

    rollouts: Literal["single", "vine"] = "single"
    samples: int = 8  # trajectories sampled together (in lockstep); vine: the trunks the rollout set is drawn from
    # steps per iteration (0: one round of `samples` whole episodes). Rounds of trajectories run
    # until the iteration holds exactly this many: a later round runs as many in lockstep as reach
    # it at the mean length so far (at least `samples`), and the rollouts still running when it is
    # reached are cut there and bootstrapped with the value function
    iteration_steps: int = 0
    width: int = 64  # hidden units per layer, policy and value function
    depth: int = 2  # hidden layers
    activation: Literal["softplus", "relu", "tanh"] = "tanh"
    init_log_std: float = 0.0  # the policy's initial log standard deviation
    # the policy's last layer is initialized this many times smaller (its bias at 0), so that the
    # first policy's mean action is near 0 everywhere (1: the network library's own initialization)
    init_out_scale: float = 0.01
    # "default": the network library's initialization (the last layer scaled by init_out_scale);
    # "orthogonal": Stable-Baselines3's, orthogonal weights with gain sqrt 2 on the hidden layers,
    # init_out_scale on the policy's last and 1 on the value function's, biases 0
    init_weights: Literal["default", "orthogonal"] = "default"
    max_kl: float = 0.01  # delta: the bound on the mean KL(pi_old || pi_new) per step
    cg_iters: int = 10  # conjugate-gradient iterations
    cg_damping: float = 0.1  # added to the Fisher matrix's diagonal
    backtracks: int = 10  # line-search candidates: the full step times backtrack_ratio^j, j < backtracks
    backtrack_ratio: float = 0.5  # the line search's shrink factor (rllab and sb3-contrib: 0.8)
    gamma: float = 0.99  # discount
    gae_lambda: float = 0.95  # single path: GAE's lambda
    vf_epochs: int = 10  # single path: passes of Adam over the batch for the value function
    vf_batch: int = 128  # ... its minibatch size
    vf_lr: float = 1e-3  # ... its learning rate
    normalize_obs: bool = True  # whiten observations with the statistics of every batch so far
    # divide rewards by the running std of the discounted return (the value function learns the
    # scaled returns; the reported returns are the task's own)
    normalize_reward: bool = True
    vine_states: int = 128  # vine: states in the rollout set per iteration (measured: docs/design.md, "trpo")
    vine_actions: int = 2  # vine: K actions tried at each, one branch each (common random numbers)
    vine_horizon: int = 10  # vine: steps of a branch, then the value function (at most the task's T - 1)
    eval_rollouts: int = 1  # mean-action rollouts per condition in `evaluate` (0: none)
    eval_every: int = 10  # evaluate at iteration 1 and every eval_every-th (it costs as much as sampling)

    def __post_init__(self):
        _check_types("trpo.", self)
        _check("trpo.", self, [
            ("samples", 1 <= self.samples <= 4096, "in [1, 4096]"),
            ("iteration_steps", 0 <= self.iteration_steps <= 10_000_000, "in [0, 10000000]"),
            ("width", 1 <= self.width <= MAX_WIDTH, f"in [1, {MAX_WIDTH}]"),
            ("depth", 0 <= self.depth <= MAX_DEPTH, f"in [0, {MAX_DEPTH}]"),
            ("init_log_std", -20 <= self.init_log_std <= 5, "in [-20, 5] (the log of a standard deviation)"),
            ("init_out_scale", 0 < self.init_out_scale <= 100, "in (0, 100]"),
            ("max_kl", self.max_kl > 0, "> 0"),
            ("cg_iters", self.cg_iters >= 1, ">= 1"),
            ("cg_damping", self.cg_damping >= 0, ">= 0"),
            ("backtracks", self.backtracks >= 1, ">= 1"),
            ("backtrack_ratio", 0 < self.backtrack_ratio < 1, "in (0, 1)"),
            ("gamma", 0 < self.gamma <= 1, "in (0, 1]"),
            ("gae_lambda", 0 <= self.gae_lambda <= 1, "in [0, 1]"),
            ("vf_epochs", self.vf_epochs >= 0, ">= 0"),
            ("vf_batch", self.vf_batch >= 1, ">= 1"),
            ("vf_lr", self.vf_lr > 0, "> 0"),
            ("vine_states", self.vine_states >= 1, ">= 1"),
            ("vine_actions", self.vine_actions >= 2, ">= 2 (the surrogate compares actions at a state)"),
            ("vine_horizon", self.vine_horizon >= 1, ">= 1"),
            ("eval_rollouts", self.eval_rollouts >= 0, ">= 0"),
            ("eval_every", self.eval_every >= 1, ">= 1"),
        ])
        _choice("trpo.", self, "activation", ACTIVATION_NAMES)
        _choice("trpo.", self, "rollouts", ("single", "vine"))
        _choice("trpo.", self, "init_weights", ("default", "orthogonal"))

    def network(self) -> PolicyConfig:
        """The MLP's structure as a PolicyConfig (its fit settings are unused by trpo)."""
        return PolicyConfig(width=self.width, depth=self.depth, activation=self.activation)


# ----------------------------------------------------------------------------- sampling and runs


MAX_THREADS = 256  # a thread per rollout at most is useful; far beyond the cores, threads only cost memory


@dataclasses.dataclass(frozen=True)
class SamplerConfig:
    """How rollouts are run."""

    backend: Literal["lockstep"] = "lockstep"  # the only backend today; Ray and MJX are planned
    threads: int = 1  # MuJoCo stepping threads for the lockstep backend (1: no pool)

    def __post_init__(self):
        _check_types("sampler.", self)
        _check("sampler.", self, [("threads", 1 <= self.threads <= MAX_THREADS, f"in [1, {MAX_THREADS}]")])
        _choice("sampler.", self, "backend", ("lockstep",))


MAX_SEED = 2**63 - 1  # seeds are 64-bit signed integers (jax.random.PRNGKey)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Train a controller on a task; the run's files go to --out.

    `algo_config` is the chosen algorithm's config (None: its defaults). On the command line
    it is the section named after the algorithm (`--lqr.kl-step 2`, `--mdgps.policy.width 32`),
    and only the chosen algorithm's section exists.
    """

    task: str = "reacher2d"  # task id (see `policysearch tasks`), module:Class, or file.py:Class
    task_options: tuple[str, ...] = ()  # task settings as KEY=VALUE, e.g. T=80 wu=0.01 (`policysearch tasks NAME` lists them)
    algo: str = "lqr"  # algorithm (see `policysearch algos`)
    iterations: int = 10  # iterations to run in total (a resumed run continues up to this)
    seed: int = 0  # seeds sampling noise and every random choice of the algorithm
    out: Path | None = None  # run directory (None: runs/TASK-ALGO, e.g. runs/reacher2d-lqr)
    resume: bool = True  # continue from out/checkpoint when it exists
    sampler: SamplerConfig = SamplerConfig()
    algo_config: Any = None

    def __post_init__(self):
        _check_types("", self)
        from policysearch import algos

        _check("", self, [
            ("iterations", 1 <= self.iterations <= MAX_ITERATIONS, f"in [1, {MAX_ITERATIONS}]"),
            ("seed", 0 <= self.seed <= MAX_SEED, "an integer in [0, 2**63 - 1]"),
        ])
        entry = algos.entry(self.algo)
        if self.out is None:  # each task and algorithm its own default directory
            slug = re.sub(r"[^A-Za-z0-9._-]+", "-", f"{self.task}-{self.algo}").strip("-.")  # not hidden
            object.__setattr__(self, "out", Path("runs") / slug)
        if self.algo_config is None:
            object.__setattr__(self, "algo_config", entry.config_cls())
        elif type(self.algo_config) is not entry.config_cls:
            raise ConfigError(
                f"algo_config is a {type(self.algo_config).__name__}; --algo {self.algo} takes a "
                f"{entry.config_cls.__name__}"
            )


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Measure a run's saved policy: its metric and the task's extras per condition, with mean
    actions (no exploration noise) unless --noise. The network where the algorithm has one,
    the controllers otherwise."""

    run: Path  # run directory (config.json and checkpoint.npz); or DIR, first: policysearch eval DIR
    task: str | None = None  # the run's task, needed when it imports code (module:Class, file.py:Class)
    conditions: Literal["train", "test", "all"] = "all"  # which conditions ("all": those the policy acts on)
    episodes: int = 1  # rollouts per condition
    noise: bool = False  # sample the policy's exploration noise instead of its mean action
    json: bool = False  # print JSON instead of a table
    seed: int = 0  # seeds the rollouts' noise (with --noise)

    def __post_init__(self):
        _check_types("", self)
        _check("", self, [
            ("episodes", 1 <= self.episodes <= 10_000, "1 .. 10000"),
            ("seed", 0 <= self.seed <= MAX_SEED, "an integer in [0, 2**63 - 1]"),
        ])
        _choice("", self, "conditions", ("train", "test", "all"))


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """Render one rollout per condition of a run's policy (or of the initial one) to a video,
    with mean actions (no exploration noise, as `eval`) unless --noise."""

    out: Path  # video file, .mp4 or .gif
    # task id; None: the run's task (which must be named when it imports code: module:Class,
    # file.py:Class), else reacher2d
    task: str | None = None
    task_options: tuple[str, ...] = ()  # task settings as KEY=VALUE (without --run; a run brings its own)
    run: Path | None = None  # run directory whose last checkpoint to render; None: the initial controllers
    noise: bool = False  # sample the policy's exploration noise instead of its mean action
    seed: int = 0  # seeds the rollouts' noise (with --noise)
    width: int = 320  # pixels per condition
    height: int = 240
    conditions: Literal["train", "test"] = "train"  # which conditions ("test" needs a network policy)
    max_conditions: int = 0  # show only the first this many conditions (0: all)
    max_steps: int = 0  # show only the first this many control steps (0: the whole episode)

    def __post_init__(self):
        _check_types("", self)
        _check("", self, [("seed", 0 <= self.seed <= MAX_SEED, "an integer in [0, 2**63 - 1]"),
                          ("max_conditions", 0 <= self.max_conditions <= 10_000, "in [0, 10000] (0: all)"),
                          ("max_steps", 0 <= self.max_steps <= 10_000_000, "in [0, 10000000] (0: all)")])
        _choice("", self, "conditions", ("train", "test"))
        if Path(self.out).suffix not in (".mp4", ".gif"):
            raise ConfigError(f"out={str(self.out)!r} has an unsupported format; allowed: .mp4, .gif")
        if not (16 <= self.width <= 4096 and 16 <= self.height <= 4096):
            raise ConfigError(f"width x height = {self.width} x {self.height} is out of range; allowed: 16 .. 4096")


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Run a sweep: a SPEC (TOML) of tasks x algorithm variants x seeds, each job an ordinary
    train run grown to the SPEC's budget (finished ones are read, unfinished ones resume),
    then a results page of figures and tables (`policysearch.bench` documents the SPEC)."""

    spec: Path  # the SPEC file (.toml)
    out: Path = Path("runs/bench")  # run directories go to OUT/NAME/TASK/VARIANT/sSEED
    address: str | None = None  # a Ray cluster ("auto", "ray://HOST:PORT"); None: Ray on this machine
    serial: bool = False  # run the jobs one after another in this process, without Ray
    write: Path | None = None  # the results page (None: OUT/NAME/results.md; figures beside it in img/)
    # copy each finished job's config.json and metrics.csv to KEEP/NAME/TASK/VARIANT/sSEED, and read a job
    # from there when its run directory has no checkpoint (same settings, budget reached)
    keep: Path | None = None
    tasks: tuple[str, ...] = ()  # run and show only these of the SPEC's tasks (none given: all of them)
    variants: tuple[str, ...] = ()  # run and show only these of the SPEC's variant labels (none given: all)
    seeds: tuple[int, ...] = ()  # run and show only these of the SPEC's seeds (none given: all of them)

    def __post_init__(self):
        _check_types("", self)
