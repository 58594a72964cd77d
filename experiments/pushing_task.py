"""The pushing task's setup (Sec. 2.4): its config, cost weights, learners, physics check and engine choice.

`PushConfig` is the embedded default config of `saphari-jax push` and the base of every
sweep; `build` makes the env, basis, cost, learner and initial states of a config;
`physics_check` compares a GPU engine's physics with MuJoCo C float64 before learning;
`choose_backend` is `--backend auto`. The run itself (`experiments.push`), its report and
its videos import this module; it imports none of them.
"""

from __future__ import annotations

import dataclasses
import os
import sys

import numpy as np

from experiments import inputs
from saphari_jax import config
from saphari_jax.config import setting

# MuJoCo Warp shares the GPU with JAX: JAX takes its memory as it needs it, not 75 % of the card up front
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

ROBOTS = {"pusher": "pushing", "arm": "arm"}  # robot -> module under saphari_jax.envs
BACKENDS = ("auto", "mjx", "native", "warp")
MAX_ROLLOUTS = 100_000  # per learner
# cost weights are at most this (the paper's largest is 7e5): far beyond it a rollout's summed cost
# overflows, and every update is then skipped
MAX_WEIGHT = 1e12
# the pusher's physics on a GPU (`PushConfig.gpu_preset`): float32 and 4 line-search iterations in place of
# 8, kept only while `physics_check` finds the box within BOX_TOL of MuJoCo C float64 with the default
# solver. Chosen by `benchmarks/probe_gpu_preset.py`: after 10 s this leaves the box 0.2 mm away, where 2
# iterations (7 mm) or pyramidal cones (7-32 mm) come near the tolerance or fail it.
GPU_PRESET = {"precision": "float32", "iterations": 4, "ls_iterations": 4}
BOX_TOL = 0.01  # m
# what a push run writes into its folder (glob patterns; per-seed figures end in _seed<N>.png)
SWEEP = dict(sweep=True)  # a sweep axis: the value lives in the learner's arrays (no recompile)
K_DEFAULT, SIGMA_DEFAULT = 10, 5  # rollouts per update, and of them reused from the previous update
NOISE_CHOICES = ("psd", "sym_proj", "log_spd")  # saphari_jax.noise.NOISE_MODELS (not imported here: no JAX)
VARIED_ONLY = ("n_draws", "n_eval_draws", "control")  # the fields a scene that does not vary never reads


@dataclasses.dataclass(frozen=True)
class PushConfig:
    """The embedded default config: the paper's settings (Sec. 2.4) where it gives them.

    Every field declares its unit, range and help (`saphari_jax.config.setting`); that one
    declaration is its check, its `--flag` on `push` and `sweep`, and its JSON key.
    """

    seeds: tuple = setting((0, 1, 2, 3, 4), "random seeds: one learner each, with its own demonstration and noise",
                           kind="ints", lo=0, hi=inputs.MAX_SEED)
    # the paper's Fig. 3 is after 150; 1000 are needed to reach it here (README, 'Where the limit lies')
    total_rollouts: int = setting(1000, f"rollouts per learner: {K_DEFAULT} in the first update, "
                                  f"{K_DEFAULT - SIGMA_DEFAULT} new ones in each next, so {K_DEFAULT} plus a multiple "
                                  f"of {K_DEFAULT - SIGMA_DEFAULT}, e.g. 150 or 1000", kind="int", lo=2,
                                  hi=MAX_ROLLOUTS, aliases=("--rollouts",),
                                  words=f"an integer --n-rollouts plus a multiple of --n-rollouts minus --n-reuse, at "
                                  f"most {MAX_ROLLOUTS}")
    n_rollouts: int = setting(K_DEFAULT, "rollouts per update (the paper's K)", kind="int", lo=2, hi=MAX_ROLLOUTS)
    n_reuse: int = setting(SIGMA_DEFAULT, "of those, the best of the previous update reused (the paper's sigma; "
                           "--n-rollouts minus this must divide --n-rollouts)", kind="int", lo=0, hi=MAX_ROLLOUTS)
    xi_x: float = setting(0.04, "exploration noise of the attractor points, a standard deviation (the paper "
                          "uses 0.01; README, 'Where the limit lies')", unit="m", lo=0, hi=1, **SWEEP)
    p_factor: float = setting(0.02, "exploration noise of the stiffness, a standard deviation as a fraction of the "
                              "initial stiffness (0: attractors only)", lo=0, hi=1, **SWEEP)
    decay: float = setting(0.99, "the exploration noise is multiplied by this after every update", lo=0, hi=1,
                           lo_open=True, **SWEEP)
    h_lambda: float = setting(10.0, "how strongly an update favours the cheapest rollouts (h of eq. 17; the paper "
                              "does not give it, PI2 uses 10)", lo=0, hi=1e3, lo_open=True, **SWEEP)
    noise_model: str = setting("psd", "how the stiffness noise is drawn: psd (the paper's, a random positive "
                               "definite matrix), sym_proj (a random symmetric matrix, the result projected "
                               "back to positive definite) or log_spd (K^1/2 expm(S) K^1/2, S random symmetric: "
                               "it can lower stiffness as well as raise it)", choices=NOISE_CHOICES, **SWEEP)
    per_step_noise: bool = setting(False, "draw new noise at every time step (the paper keeps one draw for the "
                                   "whole rollout)", kind="bool")
    ablation: bool = setting(True, "also learn every random seed with the stiffness exploration off (attractors "
                             "only: --p-factor 0), same demonstrations, noise and rollouts, to check that C-PI2 "
                             "needs its stiffness learning", kind="bool")
    n_draws: int = setting(2, "with a varied scene (physics vary_* or perturb_force): scenes drawn per update; "
                           "every rollout of the update, the reused ones re-run, runs in each and is scored by "
                           "the mean of its costs (common random numbers)", kind="int", lo=1, hi=1000)
    n_eval_draws: int = setting(20, "with a varied scene: fresh scenes the initial and final policies are evaluated "
                                "in, noise-free (their expected cost)", kind="int", lo=1, hi=1000)
    control: bool = setting(True, "with a varied scene: also learn every random seed (and its attractor-only twin) "
                            "in the deterministic scene, same keys, the predictable case to compare with",
                            kind="bool")
    n_basis: int = setting(10, "Gaussian basis functions of the movement primitive (the paper's p)", kind="int",
                           lo=3, hi=1000)
    basis_variance: float = setting(0.3, "width of each basis function, a variance in time (the paper's Sigma^T)",
                                    unit="s^2", lo=1e-6, hi=100)
    kappa_init: float = setting(400.0, "initial stiffness (with one demonstration)", unit="N/m", lo=0, hi=1e5)
    n_demos: int = setting(1, "demonstrations per random seed; with several, the initial stiffness comes from "
                           "how much they differ, between 300 and 500 N/m as in the paper", kind="int", lo=1, hi=100)
    kappa_v: float = setting(40.0, "damping of the impedance controller", unit="N s/m", lo=0, hi=1e4)
    demo_t_start: float = setting(0.5, "planned start of the movement: the demonstration starts and eq. (24)'s "
                                  "window opens", unit="s", lo=0, hi=100)
    demo_t_move: float = setting(4.5, "how long the demonstrated reach takes (about 0.1 m/s over 0.44 m)", unit="s",
                                 lo=1e-3, hi=100)
    w_acc: float = setting(1e3, "eq. (22) weight on the acceleration ||xdd||", unit="per m/s^2",
                          lo=0, hi=MAX_WEIGHT, **SWEEP)
    w_gain: float = setting(5.0, "eq. (22) weight on the sum of stiffness eigenvalues", unit="per N/m",
                          lo=0, hi=MAX_WEIGHT, **SWEEP)
    w_ext: float = setting(8e3, "eq. (22) weight on the external force or torque ||T_ext||",
                           unit="per N (pusher) or N m (arm)",
                          lo=0, hi=MAX_WEIGHT, **SWEEP)
    w_vel: float = setting(7e5, "eqs. (22), (24) weight on the velocity error", unit="per m/s",
                          lo=0, hi=MAX_WEIGHT, **SWEEP)
    w_move: float = setting(5e4, "eq. (23) weight on the final speed ||xd||", unit="per m/s",
                          lo=0, hi=MAX_WEIGHT, **SWEEP)
    w_goal: float = setting(5e5, "eq. (23) weight on the final goal distance", unit="per m",
                          lo=0, hi=MAX_WEIGHT, **SWEEP)
    w_obj: float = setting(0.0, "weight of the final box distance from where a pusher resting at the goal "
                           "leaves it; 0 = the paper's cost, which never mentions the box", unit="per m",
                          lo=0, hi=MAX_WEIGHT, **SWEEP)
    v_target: float = setting(0.1, "target speed along x2 (eq. 24)", unit="m/s", lo=0, hi=10, **SWEEP)
    target: str = setting("window", "when eq. (24) asks for the target speed: during the planned movement "
                          "(window) or while the end-effector is short of the goal (short_of_goal)",
                          choices=("window", "short_of_goal"))
    robot: str = setting("pusher", "pusher (a floating end-effector, fast) or arm (a 7-joint arm; the external "
                         "torques come from its joint torques)", choices=tuple(sorted(ROBOTS)))
    backend: str = setting("auto", "the physics engine: native (MuJoCo in C on the CPU's cores), mjx (MuJoCo "
                           "in JAX, for a GPU), warp (MuJoCo Warp on a GPU; needs the [warp] extra) "
                           "or auto (the one predicted fastest for this run's batch on this machine, from "
                           "measured throughput; native on a machine without a GPU)", choices=BACKENDS)
    gpu_preset: bool = setting(True, "on a GPU with mjx, run the pusher in float32 with 4 line-search iterations "
                               "(8 otherwise), kept only while the box lands within 1 cm of where float64 MuJoCo "
                               "in C puts it",
                               kind="bool")
    physics: dict = setting({}, "PushingConfig (pusher) or ArmConfig (arm) overrides", kind="object", flag=False)

    @classmethod
    def from_dict(cls, d: dict) -> "PushConfig":
        """A config from a dict of field values (e.g. JSON); unknown keys are refused, values by `validate`."""
        return config.from_dict(cls, d, "PushConfig fields")

    def to_dict(self) -> dict:
        """The fields as JSON values; a scene that does not vary leaves out the fields only a varied one reads
        (`VARIED_ONLY`), so its config, and a folder's record of it, are what they were without them."""
        d = dataclasses.asdict(self)
        d["seeds"] = list(self.seeds)
        if not self.varies:
            for k in VARIED_ONLY:
                d.pop(k)
        return d

    def validate(self) -> "PushConfig":
        """Checks every field (host only, nothing built); raises `config.InputError` naming the first bad one."""
        config.check(self)
        k = self.n_rollouts
        reuse = [s for s in range(k // 2 + 1) if k % (k - s) == 0]  # K - sigma must divide K
        if self.n_reuse not in reuse:
            config.refuse("n_reuse", self.n_reuse, f"an int sigma <= K/2 with K - sigma dividing K = {k}: one of {reuse}")
        t, new = self.total_rollouts, k - self.n_reuse
        if not (k <= t and (t - k) % new == 0):
            config.refuse("total_rollouts", t, f"an int K + k (K - sigma) >= {k} (K = {k}, sigma = {self.n_reuse}, "
                          f"k = 0, 1, ...), at most {MAX_ROLLOUTS}")
        if self.backend == "native" and self.physics.get("controller", "actuators") != "actuators":
            config.refuse("physics.controller", self.physics["controller"], "'actuators' on backend 'native' (the "
                          "impedance inside MuJoCo; 'projected' needs backend mjx)")
        pcfg = self.physics_config()  # validates the physics overrides
        duration = pcfg.duration
        if self.demo_t_start >= duration:  # no sample in eq. (24)'s window: every window metric empty
            config.refuse("demo_t_start", self.demo_t_start, f"less than the rollout's {duration:g} s: the "
                          "demonstration and eq. (24)'s window start then, inside the rollout")
        # "auto" is checked once resolved (`run`): resolving it here would start JAX before a multi-host
        # sweep's jax.distributed.initialize
        if self.backend == "native" and self.robot == "pusher" and pcfg.precision != "float64":
            config.refuse("physics.precision", pcfg.precision, "float64 on the native backend (MuJoCo C computes in "
                          "float64); float32 runs on --backend mjx")
        if self.backend == "warp" and self.physics.get("precision", "float32") != "float32":
            config.refuse("physics.precision", self.physics["precision"], "'float32' on backend 'warp' (MuJoCo Warp "
                          "computes in float32)")
        if self.varies and self.backend == "mjx":
            config.refuse("backend", self.backend, "native, warp or auto with a varied scene (physics vary_* or "
                          "perturb_force: its drawn models run in MuJoCo C or MuJoCo Warp)")
        if self.backend == "warp" and self.physics.get("controller", "actuators") != "actuators":
            config.refuse("physics.controller", self.physics["controller"], "'actuators' on backend 'warp'")
        return self

    def hyper(self, dtype=None):
        """The learner's `CPI2Hyper` (arrays; a sweep stacks one per learner)."""
        from saphari_jax.cpi2 import hyper

        return hyper(self.xi_x, self.p_factor, self.decay, self.h_lambda, dtype=dtype)

    def env_module(self):
        """The env module of `robot` (pushing or arm); both expose the same API."""
        import importlib

        return importlib.import_module(f"saphari_jax.envs.{ROBOTS[self.robot]}")

    def physics_config(self):
        """The robot's env config (`PushingConfig` or `ArmConfig`) with `physics` applied, validated."""
        mod = self.env_module()
        cls = mod.PushingConfig if self.robot == "pusher" else mod.ArmConfig
        fields = {f.name: f for f in dataclasses.fields(cls)}
        inputs.unknown_keys(self.physics, fields, what="physics key", hint=f" for robot {self.robot!r}")
        physics = dict(self.physics)
        for name, v in physics.items():  # names: the env's own checks compare them with a dict's keys
            if isinstance(fields[name].default, str) and not isinstance(v, str):
                config.refuse(f"physics.{name}", v, f"a string, e.g. {fields[name].default!r}")
        if self.robot == "arm" and "controller" not in physics and self.backend in ("native", "warp"):
            physics.setdefault("controller", "actuators")  # the only arm controller native runs
        try:
            return cls(**physics).validate()
        except ValueError as e:  # the env's "PushingConfig.box_mass = ..." reads "physics.box_mass = ..." here
            raise config.InputError(str(e).replace(f"{cls.__name__}.", "physics.", 1)) from None

    @property
    def varies(self) -> bool:
        """The scene varies from rollout to rollout (`saphari_jax.envs.variability`)."""
        return self.robot == "pusher" and self.physics_config().varies

    @property
    def runs_control(self) -> bool:
        """The deterministic control learners run beside the varied ones."""
        return self.varies and self.control

    def scene_scale(self) -> np.ndarray:
        """(learners,) 1 for a learner in the varied scene, 0 in the deterministic one (`learner_labels`' order)."""
        return np.array([0.0 if lb.get("scene") == "deterministic" else 1.0 for lb in self.learner_labels()])

    @property
    def runs_ablation(self) -> bool:
        """The attractor-only learners run beside the configured ones (`ablation`, stiffness noise on)."""
        return self.ablation and self.p_factor > 0

    def learner_labels(self) -> list[dict]:
        """One label per learner in the batched call: the configured ones, then the attractor-only twins."""
        base = {"noise_model": self.noise_model, "xi_x": self.xi_x}
        out = [{"seed": s, **base, "p_factor": self.p_factor, "learner": "c_pi2"} for s in self.seeds]
        if self.runs_ablation:
            out += [{"seed": s, **base, "p_factor": 0.0, "learner": "attractors_only"} for s in self.seeds]
        if self.varies:
            out = [{**lb, "scene": "varied"} for lb in out]
        if self.runs_control:
            out += [{**lb, "scene": "deterministic"} for lb in out]
        return out

    @property
    def n_tells(self) -> int:
        return self.total_rollouts // (self.n_rollouts - self.n_reuse)

    def batch(self, n_learners: int | None = None) -> int:
        """Rollouts stepped together in one update: learners x (K - sigma new + 1 noise-free); in a varied scene
        learners x (K + 1) x M (the reused rollouts re-run, every rollout in M scenes)."""
        n = len(self.learner_labels()) if n_learners is None else n_learners
        if self.varies:
            return n * (self.n_rollouts + 1) * self.n_draws
        return n * (self.n_rollouts - self.n_reuse + 1)

    def backend_choice(self, n_learners: int | None = None, warp: bool = True):
        """The engine "auto" takes for this run's batch on this machine (`saphari_jax.engine.choice`)."""
        return choose_backend(self.batch(n_learners), warp, mjx=not self.varies)

    def resolved(self, n_learners: int | None = None, warp: bool = True) -> "PushConfig":
        """This config as it runs: backend "auto" replaced (`backend_choice`; `warp` False: never MuJoCo
        Warp), the GPU preset merged into physics where it applies, float32 physics on warp."""
        backend = self.backend_choice(n_learners, warp).backend if self.backend == "auto" else self.backend
        cfg = dataclasses.replace(self, backend=backend)
        if cfg.preset_applies():
            cfg = dataclasses.replace(cfg, physics={**GPU_PRESET, **cfg.physics})
        if cfg.backend == "warp":
            cfg = dataclasses.replace(cfg, physics={**cfg.physics, "precision": "float32"})
        return cfg

    def preset_applies(self) -> bool:
        """`GPU_PRESET` is merged: the pusher on MJX on a GPU, gpu_preset on, no preset key set in physics."""
        return (self.gpu_preset and self.robot == "pusher" and self.backend == "mjx"
                and on_gpu() and not set(GPU_PRESET) & set(self.physics))

    def uses_preset(self) -> bool:
        """A resolved config running the GPU preset (every preset key at its preset value)."""
        return self.gpu_preset and all(self.physics.get(k) == v for k, v in GPU_PRESET.items())

    def without_preset(self) -> "PushConfig":
        """The resolved config with the preset taken out again (float64, the default solver)."""
        return dataclasses.replace(self, gpu_preset=False,
                                   physics={k: v for k, v in self.physics.items() if k not in GPU_PRESET})

    def checks_physics(self) -> bool:
        """A resolved config whose physics is checked against MuJoCo C float64 before learning: the GPU
        preset on MJX, and MuJoCo Warp (float32) always."""
        return self.backend == "warp" or (self.backend == "mjx" and self.uses_preset())


# the fields a sweep may vary (declared with SWEEP): CPI2Hyper and PushingWeights values (arrays), noise_model
SWEEPABLE = tuple(k for k, s in config.settings(PushConfig).items() if s.sweep)


def on_gpu() -> bool:
    """JAX's default device is a GPU: where the GPU preset applies (tests force it on a CPU)."""
    import jax

    return jax.default_backend() == "gpu"


def resolve_backend(backend: str, batch: int = 1) -> str:
    """"auto" -> the engine predicted fastest for `batch` rollouts an update (`choose_backend`);
    other names unchanged."""
    return choose_backend(batch).backend if backend == "auto" else backend


def warp_usable() -> bool:
    """MuJoCo Warp is installed and sees a CUDA device."""
    from saphari_jax.engine import warp

    try:
        return warp.warp_device().startswith("cuda")
    except warp.WarpUnavailable:
        return False


def choose_backend(batch: int, warp: bool = True, mjx: bool = True):
    """`saphari_jax.engine.choice.choose` for this machine: on a GPU, native threads, MJX (with `mjx`) or (with
    `warp`, where it runs) MuJoCo Warp by predicted throughput at `batch`; on a CPU, native."""
    from saphari_jax.engine import choice

    gpu = on_gpu()
    return choice.choose(batch, gpu, warp_ok=gpu and warp and warp_usable(), mjx_ok=mjx)


def stack_host(*xs):
    """One JAX array of the arrays `xs` stacked on a new leading axis: stacked on the host and moved once
    (`jnp.stack` of many learners' leaves compiles a program per leaf shape and count)."""
    import jax.numpy as jnp

    return jnp.asarray(np.stack([np.asarray(x) for x in xs]))


def start_goal(cfg: PushConfig) -> tuple[np.ndarray, np.ndarray]:
    """(x_start, x_goal), each (3,) m, of the configured robot."""
    mod, pcfg = cfg.env_module(), cfg.physics_config()
    return (np.asarray(getattr(pcfg, "x_start", mod.X_START), float),
            np.asarray(getattr(pcfg, "x_goal", mod.X_GOAL), float))


def target_window(cfg: PushConfig) -> tuple[float, float]:
    """s, eq. (24)'s planned movement [t_on, t_off] (`costs.planned_window`)."""
    from saphari_jax.costs import planned_window

    x0, xg = start_goal(cfg)
    return planned_window(x0, xg, (0.0, cfg.v_target, 0.0), cfg.demo_t_start)


def make_weights(cfg: PushConfig, dtype):
    """The cost weights of `cfg` (`costs.PushingWeights`), box goal from the env's geometry."""
    from saphari_jax.costs import pushing_weights

    from saphari_jax.envs.scene import channel_direction

    pcfg = cfg.physics_config()
    x0, xg = start_goal(cfg)
    x_obj_goal = xg + pcfg.box_ahead * channel_direction(x0, xg)  # pushed along the start-goal line
    x_obj_goal[2] = pcfg.box_z
    return pushing_weights(xg, (0.0, cfg.v_target, 0.0), cfg.w_acc, cfg.w_gain, cfg.w_ext, cfg.w_vel,
                           cfg.w_move, cfg.w_goal, dtype=dtype, w_obj=cfg.w_obj, x_obj_goal=x_obj_goal,
                           t_window=target_window(cfg), target=cfg.target)


def build(cfg: PushConfig, with_ablation: bool = False):
    """Env, basis, cost, learner, initial states (S-batched) and cost weights for `cfg`.

    With `with_ablation` (and `cfg.runs_ablation`) the batch holds 2 S learners: the S configured
    ones, then the same S with p_factor 0 (`PushConfig.learner_labels`).
    """
    import jax
    import jax.numpy as jnp

    from saphari_jax.basis import make_basis
    from saphari_jax.costs import pushing_cost
    from saphari_jax.cpi2 import cpi2
    from saphari_jax.cdmp import validate_params
    from saphari_jax.demos import fit_cdmp, synthetic_demos
    pushing = cfg.env_module()
    pcfg = cfg.physics_config()
    pushing.enable_precision(pcfg)
    env = pushing.make_env(pcfg)  # the arm raises here for an unreachable start or goal
    basis = make_basis(cfg.n_basis, pcfg.duration, pcfg.dt, cfg.basis_variance)
    learner = cpi2(basis, cfg.n_rollouts, cfg.n_reuse, noise_model=cfg.noise_model,
                   per_step_noise=cfg.per_step_noise)
    x0 = jnp.asarray(getattr(pcfg, "x_start", pushing.X_START), basis.h.dtype)
    xg = jnp.asarray(getattr(pcfg, "x_goal", pushing.X_GOAL), basis.h.dtype)
    thetas = []
    for s in cfg.seeds:
        demo = synthetic_demos(jax.random.key(10_000 + s), basis.t, x0, xg, n_demos=cfg.n_demos,
                               t_start=cfg.demo_t_start, t_move=cfg.demo_t_move)
        th = fit_cdmp(demo, basis, kappa_init=cfg.kappa_init, kappa_v=cfg.kappa_v)
        validate_params(th, n_basis=cfg.n_basis, m=3)
        thetas.append(th)
    hypers = [cfg.hyper(basis.h.dtype)] * len(thetas)
    if with_ablation and cfg.runs_ablation:  # the same learners with the stiffness exploration off
        thetas = thetas + thetas
        hypers = hypers + [dataclasses.replace(cfg, p_factor=0.0).hyper(basis.h.dtype)] * len(cfg.seeds)
    if with_ablation and cfg.runs_control:  # the same learners again, in the deterministic scene
        thetas, hypers = thetas + thetas, hypers + hypers
    stack = stack_host
    theta_b = jax.tree.map(stack, *thetas)
    states = jax.vmap(learner.init)(theta_b, jax.tree.map(stack, *hypers))
    w = make_weights(cfg, basis.h.dtype)
    w_b = jax.tree.map(lambda a: jnp.broadcast_to(a, (len(thetas),) + a.shape), w)
    # ||T_ext|| of eq. (22): the arm's joint-torque estimate, the pusher's contact force
    cost = pushing_cost(ext_source="torque" if cfg.robot == "arm" else "force")
    return env, basis, cost, learner, states, theta_b, w_b


def physics_check(cfg: PushConfig, theta=None, res=None, n_seeds: int = 4) -> dict:
    """The box after the noise-free initial policies in `cfg`'s physics (MJX or MuJoCo Warp) against MuJoCo C float64.

    The reference runs the same policies on the native backend with the default solver
    (`without_preset`). `theta`, `res`: the initial policies and their traced MJX rollouts
    where the caller has them (else the first `n_seeds` random seeds are built and run).
    Returns {"box_diff_max_m", "tolerance_m", "pass", "seeds"}.
    """
    import jax

    from saphari_jax.engine.learn import policy_cost
    from saphari_jax.engine.native import make_native_eval

    if res is None:
        cfg = dataclasses.replace(cfg, seeds=cfg.seeds[:n_seeds])
        env, basis, cost, _, _, theta, w = build(cfg)
        if cfg.backend == "warp":
            res = make_native_eval(cfg.physics_config(), basis, cost, engine="warp")(theta, w)[1]
        else:
            res = jax.jit(jax.vmap(lambda th, cp: policy_cost(env, basis, cost, th, cp, jax.random.key(0),
                                                              trace=True)))(theta, w)[1]
    else:
        env, basis, cost, _, _, _, w = build(dataclasses.replace(cfg, seeds=cfg.seeds[:1]))
        w = make_weights(cfg, basis.h.dtype)
        w = jax.tree.map(lambda a: np.broadcast_to(a, (np.shape(theta.kappa_v)[0],) + a.shape), w)
    ref_cfg = cfg.without_preset()
    _, ref = make_native_eval(ref_cfg.physics_config(), basis, cost)(theta, w)
    a = np.asarray(res.trace.obs.x_obj[:, -1], np.float64)
    b = np.asarray(ref.trace.obs.x_obj[:, -1], np.float64)
    diff = float(np.max(np.linalg.norm(a - b, axis=-1)))
    return {"box_diff_max_m": diff, "tolerance_m": BOX_TOL, "pass": diff <= BOX_TOL,
            "seeds": list(cfg.seeds), "physics": dict(cfg.physics), "backend": cfg.backend}


def preset_fallback_note(what: str, check: dict) -> str:
    if check.get("backend") == "warp":
        return (f"{what}: MuJoCo Warp (float32) leaves the box {100 * check['box_diff_max_m']:.2f} cm from MuJoCo C "
                f"float64 after the initial policies (tolerance {100 * BOX_TOL:.0f} cm); running without it")
    return (f"{what}: the GPU preset ({GPU_PRESET}) leaves the box {100 * check['box_diff_max_m']:.2f} cm from "
            f"MuJoCo C float64 after the initial policies (tolerance {100 * BOX_TOL:.0f} cm); running float64 "
            "with the default solver instead")


def fallback_config(cfg: PushConfig, n_learners: int | None = None) -> PushConfig:
    """The config a run falls back to when its physics check fails: MJX without the GPU preset, or, for
    MuJoCo Warp, the fastest of the other engines (float64)."""
    if cfg.backend != "warp":
        return cfg.without_preset()
    physics = {k: v for k, v in cfg.physics.items() if k != "precision"}
    base = dataclasses.replace(cfg, backend="auto", physics=physics)
    return base.resolved(n_learners, warp=False).validate()


def fallback_from_warp(what: str, cfg: PushConfig, n_learners: int | None = None, notes: list | None = None
                       ) -> PushConfig:
    """Backend warp where MuJoCo Warp cannot run: one line (printed, or appended to `notes` for the
    caller to print once its inputs are accepted), and the fastest of the other engines."""
    from saphari_jax.engine import warp

    try:
        why = f"MuJoCo Warp sees no CUDA device (it runs on {warp.warp_device()})"
    except warp.WarpUnavailable as e:
        why = str(e)
    new = fallback_config(cfg, n_learners)
    line = f"{what}: backend warp: {why}; running on {new.backend} instead"
    if notes is None:
        print(line, file=sys.stderr)
    else:
        notes.append(line)
    return new


