"""Native CPU backend: CDMP rollouts in MuJoCo C via `mujoco.rollout`, scored and learned in JAX.

A CDMP's x_d(t), K(t) and kappa_v(t) are functions of time only (eqs. 12-13), so a
rollout is an open-loop impedance schedule that MuJoCo's actuators can follow at every
physics step. Per rollout batch:

1. the schedules and their actuator controls are computed in JAX from the policy
   parameters (`Schedule`);
2. the task's simulator (named by its config class: `envs.pushing_native.NativePushing`,
   `envs.arm.native.NativeArm`; `make_simulator`) steps them with `mujoco.rollout` over
   `nthread` threads and returns per-control-step observations;
3. the rollouts are scored by the engine's own scoring (`rollout.score`), and learning
   runs the engine's own loop (`learn.make_host_update`), so MJX and native differ only in
   who steps the physics.

Physics is float64 (MuJoCo C); costs follow JAX's default dtype. Policies whose x_d or K
depend on the state (a DS modulation policy) cannot run here and are refused with
`NativeBackendError`: they need the MJX backend (`saphari_jax.engine.rollout.batched_rollout`).
The 7-DoF arm needs its "actuators" controller (the impedance run by MuJoCo's actuators).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from saphari_jax.basis import Basis
from saphari_jax.cdmp import CDMPParams, cdmp_policy
from saphari_jax.cpi2 import CPI2
from saphari_jax.engine import learn
from saphari_jax.engine.rollout import score
from saphari_jax.types import Action, Cost, NativeBackendError, Obs, Policy, RolloutResult

ASYM_TOL = 1e-9  # relative |K - K^T| above which K is refused: the actuators realise symmetric K


class Schedule(NamedTuple):
    """A rollout's open-loop impedance schedule (leaves with a leading N)."""

    x_d: jax.Array  # (N, 3) m
    k: jax.Array  # (N, 3, 3) N/m
    kappa_v: jax.Array  # (N,) N s/m
    ctrl: jax.Array  # (N, nu) native controls per control step (held over the substeps)
    feedback: jax.Array  # () bool: x_d, K or kappa_v changed with the observation
    asym: jax.Array  # () max |K - K^T| / max(1, |K|)


def _schedule_fn(policy: Policy, n_steps: int, controls: Callable, x0, dtype) -> Callable:
    """(params, key) -> Schedule, evaluating `policy` on two different fake observations.

    controls: (x_d (3,), k (3, 3), kappa_v ()) -> the simulator's ctrl of one control step.
    """

    def fake(scale):
        v = jnp.full((3,), scale, dtype)
        return Obs(x=x0 + v, xd=v, xdd=v, f_ext=10.0 * v, t=jnp.zeros((), dtype))

    def one(params, key):
        pstate = policy.init(params, key)

        def body(carry, i):
            pa, pb = carry
            obs_a, obs_b = fake(0.0), fake(0.1)
            a, pa = policy.act(params, pa, i, obs_a._replace(t=i * 0.0))
            b, pb = policy.act(params, pb, i, obs_b._replace(t=i * 0.0))
            diff = (jnp.any(a.x_d != b.x_d) | jnp.any(a.k != b.k)
                    | jnp.any(jnp.asarray(a.kappa_v) != jnp.asarray(b.kappa_v)))
            return (pa, pb), (a.x_d, a.k, jnp.asarray(a.kappa_v, dtype), diff)

        _, (x_d, k, kv, diff) = jax.lax.scan(body, (pstate, pstate), jnp.arange(n_steps))
        ctrl = jax.vmap(controls)(x_d, k, kv)
        scale = jnp.maximum(1.0, jnp.max(jnp.abs(k)))
        asym = jnp.max(jnp.abs(k - jnp.swapaxes(k, -1, -2))) / scale
        return Schedule(x_d, k, kv, ctrl, jnp.any(diff), asym)

    return one


def _check(feedback, asym) -> None:
    if np.any(np.asarray(feedback)):
        raise NativeBackendError(
            "this policy's x_d, K or kappa_v depend on the observed state (state feedback every "
            "step, e.g. DS modulation): the native backend replays open-loop impedance schedules "
            "only; run it on the MJX backend (saphari_jax.engine.rollout.batched_rollout / learn.make_update)")
    if np.any(np.asarray(asym) > ASYM_TOL):
        raise NativeBackendError(
            f"stiffness K(t) is not symmetric (max relative |K - K^T| = {float(np.max(asym)):.3g}); "
            "the native actuators realise symmetric K only; use the MJX backend")


def _score_fn(cost: Cost, dt: float, bound: float, trace: bool, obs_type=Obs) -> Callable:
    """(cost_params, obs, sched) -> one rollout's `RolloutResult`, scored by `rollout.score`.

    `obs` holds x, xd (N+1, 3), f_ext (N, 3) and any extra per-step field of `obs_type`.
    """

    def one(cost_params, obs: dict, sched: Schedule) -> RolloutResult:
        x, xd, f_ext = obs["x"], obs["xd"], obs["f_ext"]
        extra = {k: v for k, v in obs.items() if k not in ("x", "xd", "f_ext")}
        n = f_ext.shape[0]
        t = (jnp.arange(1, n + 1)).astype(x.dtype) * dt
        obs = obs_type(x=x[1:], xd=xd[1:], xdd=(xd[1:] - xd[:-1]) / dt, f_ext=f_ext, t=t, **extra)
        command = (jnp.einsum("nij,nj->ni", sched.k, sched.x_d - x[:-1])
                   - sched.kappa_v[:, None] * xd[:-1])  # Eq. (11), as the policy saw obs_i
        action = Action(x_d=sched.x_d, k=sched.k, command=command, kappa_v=sched.kappa_v)
        return score(cost, cost_params, obs, action, bound, trace)

    return one


def _dtype():
    return jax.dtypes.canonicalize_dtype(jnp.float64)


ENGINES = ("native", "warp")  # who steps the schedules: MuJoCo C on CPU threads, or MuJoCo Warp


def make_simulator(config, nthread: Optional[int] = None, engine: str = "native"):
    """The simulator of a task config, named by the config class: `native_simulator` (MuJoCo C)
    or `warp_simulator` (MuJoCo Warp), each "module:class".

    The class is built as `cls(config, nthread)` and has `controls`, `simulate`,
    `observations`, `obs_type`, `x0`, `nthread` and `n_steps`
    (`saphari_jax.envs.pushing_native.NativePushing`, `saphari_jax.envs.arm.native.NativeArm`,
    `saphari_jax.envs.pushing_warp.WarpPushing`). A simulator with `on_device = True` takes
    and returns JAX arrays (the schedules never leave the device).

    Raises:
      NativeBackendError: a setting the task's simulator cannot run (the arm's "projected" controller).
      TypeError: a config without a simulator for `engine`.
    """
    import importlib

    if engine not in ENGINES:
        raise ValueError(f"make_simulator: engine = {engine!r}; allowed: {' or '.join(map(repr, ENGINES))}")
    name = getattr(type(config), f"{engine}_simulator", None)
    if not isinstance(name, str) or ":" not in name:
        raise TypeError(f"{engine} backend: {type(config).__name__} names no {engine} simulator")
    module, cls = name.split(":")
    return getattr(importlib.import_module(module), cls)(config, nthread)


def _n_steps_check(name: str, config, basis: Basis) -> None:
    if config.n_steps != basis.h.shape[0]:
        raise ValueError(f"{name}: config.n_steps={config.n_steps} != basis N={basis.h.shape[0]}")


def _observe(sim, sched: Schedule, lead: tuple, dtype) -> dict:
    """Simulates the schedules (leading axes `lead`) and returns the observations, reshaped back."""
    if getattr(sim, "on_device", False):
        flat = lambda a: jnp.reshape(a, (-1,) + a.shape[len(lead):])  # noqa: E731
    else:
        flat = lambda a: np.asarray(a).reshape((-1,) + a.shape[len(lead):])  # noqa: E731
    states, sens = sim.simulate(flat(sched.ctrl))
    obs = sim.observations(states, sens, jax.tree.map(flat, sched))
    return {k: jnp.asarray(v.reshape(lead + v.shape[1:]), dtype) for k, v in obs.items()}


def native_batched_rollout(config, basis: Basis, cost: Cost, policy: Optional[Policy] = None,
                           trace: bool = False, nthread: Optional[int] = None, engine: str = "native"
                           ) -> Callable[[Any, Any, jax.Array], RolloutResult]:
    """Native counterpart of `batched_rollout(make_env(config), cdmp_policy(basis), cost)`.

    Args:
      config: the task, a `PushingConfig` or an `ArmConfig` with controller "actuators"
        (its n_steps must equal the basis' N).
      basis: the CDMP basis.
      cost: the task cost.
      policy: defaults to `cdmp_policy(basis)`; any other policy must be open-loop in
        (x_d, K, kappa_v) (checked every call; else `NativeBackendError`).
      trace: also return per-step traces.
      nthread: worker threads of `mujoco.rollout` (default: all cores).
      engine: "native" (MuJoCo C) or "warp" (MuJoCo Warp, `make_simulator`).

    Returns:
      A host-side (not jittable) `f(policy_params, cost_params, keys) -> RolloutResult`
      with the same leaves and shapes as the MJX engine's; `policy_params`, `keys` carry a
      leading K axis, `cost_params` is shared.
    """
    _n_steps_check("native_batched_rollout", config, basis)
    sim = make_simulator(config, nthread, engine)
    check = policy is not None
    policy = policy if policy is not None else cdmp_policy(basis)
    dtype = _dtype()
    sched_one = _schedule_fn(policy, config.n_steps, sim.controls, jnp.asarray(sim.x0, dtype), dtype)
    sched_b = jax.jit(jax.vmap(sched_one))
    res_b = jax.jit(jax.vmap(_score_fn(cost, config.dt, config.bound, trace, sim.obs_type),
                             in_axes=(None, 0, 0)))

    def f(policy_params, cost_params, keys) -> RolloutResult:
        s = sched_b(policy_params, keys)
        _check(s.feedback if check else False, s.asym)
        return res_b(cost_params, _observe(sim, s, s.kappa_v.shape[:-1], dtype), s)

    f.sim = sim
    return f


def _eval_parts(where: str, config, basis: Basis, cost: Cost, sim, nthread, engine):
    """(simulator, dtype, one rollout's schedule, one rollout's traced scoring) of a noise-free evaluation."""
    _n_steps_check(where, config, basis)
    sim = sim if sim is not None else make_simulator(config, nthread, engine)
    dtype = _dtype()
    sched_one = _schedule_fn(cdmp_policy(basis), config.n_steps, sim.controls, jnp.asarray(sim.x0, dtype), dtype)
    return sim, dtype, sched_one, _score_fn(cost, config.dt, config.bound, True, sim.obs_type)


def make_native_eval(config, basis: Basis, cost: Cost, nthread: Optional[int] = None, sim=None,
                     engine: str = "native") -> Callable:
    """Native counterpart of `jit(vmap(lambda th, cp: learn.policy_cost(env, basis, cost, th, cp, key0, trace=True)))`.

    Returns a host-side `evaluate(theta, cost_params) -> (total cost (S,), RolloutResult)`
    for S noise-free CDMPs `theta` and S cost parameter sets, with traces. `sim`: reuse a
    simulator of the same config (e.g. `make_native_update(...).sim`) instead of building one.
    """
    sim, dtype, sched_one, result_one = _eval_parts("make_native_eval", config, basis, cost, sim, nthread, engine)

    @jax.jit
    def schedules(theta):
        params = CDMPParams(theta.theta_x[:, None], theta.theta_p[:, None], theta.kappa_v)
        keys = jax.random.split(jax.random.key(0), theta.kappa_v.shape[0])  # unused by CDMPs
        return jax.vmap(sched_one)(params, keys)

    @jax.jit
    def results(cost_params, obs, sched):
        res = jax.vmap(result_one)(cost_params, obs, sched)
        return learn.total_cost(res), res

    def evaluate(theta: CDMPParams, cost_params):
        sched = schedules(theta)
        _check(False, sched.asym)
        return results(cost_params, _observe(sim, sched, sched.kappa_v.shape[:-1], dtype), sched)

    evaluate.sim = sim
    return evaluate


def make_native_update(learner: CPI2, config, basis: Basis, cost: Cost, evaluate: bool = True,
                       batched: bool = False, nthread: Optional[int] = None, engine: str = "native") -> Callable:
    """Native counterpart of `learn.make_update(learner, make_env(config), basis, cost, evaluate)`.

    `config`: a `PushingConfig` or an `ArmConfig` with controller "actuators". Returns a
    host-side `update(state, cost_params, key) -> (state, UpdateInfo)` with the same key use,
    shapes and results as the MJX update (up to physics rounding). With `batched=True`,
    `state`, `cost_params` and `key` carry a leading S axis (S learners, as
    `jax.vmap(make_update(...))` takes them) and all S (K - sigma + evaluate) rollouts run in
    one `mujoco.rollout` call across the threads (`engine` "warp": one MuJoCo Warp batch).
    """
    _n_steps_check("make_native_update", config, basis)
    sim = make_simulator(config, nthread, engine)
    dtype = _dtype()
    sched_one = _schedule_fn(cdmp_policy(basis), config.n_steps, sim.controls, jnp.asarray(sim.x0, dtype), dtype)
    score_one = _score_fn(cost, config.dt, config.bound, False, sim.obs_type)

    def simulate(sched: Schedule) -> dict:
        _check(False, sched.asym)
        return _observe(sim, sched, sched.kappa_v.shape[:-1], dtype)  # lead (S, n_roll) or (n_roll,)

    update = learn.make_host_update(
        learner, jax.vmap(sched_one), simulate,
        lambda cp, obs, sched: jax.vmap(score_one, in_axes=(None, 0, 0))(cp, obs, sched),
        evaluate=evaluate, batched=batched)
    update.sim = sim
    return update


class Variation(NamedTuple):
    """How learning meets a scene that varies from rollout to rollout (`envs.variability`).

    Common random numbers: every rollout of an update, the reused ones re-run among them,
    sees the same `n_draws` drawn scenes, and its costs are their mean.
    """

    n_draws: int  # M, scenes drawn per update
    window: tuple  # s, eq. (24)'s [t_on, t_off] (the perturbing pulse starts inside it)
    x_start: object  # (3,) m, the push's start ...
    x_goal: object  # (3,) m, ... and goal (its direction)
    scale: object  # (S,) per learner: 1 draws the ranges, 0 the nominal scene (a deterministic control)


DRAW_SALT = 0x5CE  # folded into an update's key for its scene draws (the learner's own keys stay as they are)
REUSE_SALT = 0x5EED  # ... and for the re-run reused rollouts' keys (unused by a CDMP, never one of ask's)


def draws_fn(config, var: Variation, dtype) -> Callable:
    """(key, scale) -> `variability.Draws` of M scenes (traceable)."""
    from saphari_jax.envs import variability

    def f(key, scale):
        return variability.draw(key, config, var.n_draws, var.window, var.x_start, var.x_goal, scale, dtype)

    return f


def _mean_over_draws(res: RolloutResult, axis: int, varied=True) -> RolloutResult:
    """A rollout's result averaged over its drawn scenes (`axis`): costs and metrics their mean, diverged if
    any draw diverged. `varied` False (a deterministic control's M copies of one scene): the first copy, so
    the result is the plain run's to the last bit whatever M."""
    mean = lambda a: jnp.where(varied, jnp.mean(a, axis=axis), jnp.take(a, 0, axis=axis))  # noqa: E731
    return RolloutResult(q=mean(res.q), ctrl=mean(res.ctrl), phi=mean(res.phi),
                         metrics={k: mean(v) for k, v in res.metrics.items()},
                         diverged=jnp.any(res.diverged, axis=axis), trace=None)


def _observe_drawn(sim, sched: Schedule, draws, dtype, scale=None) -> dict:
    """Simulates schedules (S, R, ...) in drawn scenes (S, M, ...); observations (S, R, M, ...).

    `scale` (S,): learners with 0 (a deterministic control) see M copies of the nominal scene,
    simulated once and repeated; the others' S R M rollouts are simulated.
    """
    s, r = sched.kappa_v.shape[:2]
    m = draws.friction.shape[1]
    varied = np.ones(s, bool) if scale is None else np.asarray(scale) != 0
    groups = [(np.flatnonzero(varied), m), (np.flatnonzero(~varied), 1)]
    flats, parts = [], []
    for idx, mm in groups:
        if idx.size == 0:
            continue
        rows = lambda a, mm=mm, idx=idx: np.broadcast_to(  # noqa: E731
            np.asarray(a)[idx][:, :, None], (idx.size, r, mm) + a.shape[2:]).reshape((-1,) + a.shape[2:])
        scenes = lambda a, mm=mm, idx=idx: np.broadcast_to(  # noqa: E731
            np.asarray(a)[idx][:, None, :mm], (idx.size, r, mm) + a.shape[2:]).reshape((-1,) + a.shape[2:])
        flats.append((jax.tree.map(rows, sched), jax.tree.map(scenes, draws)))
        parts.append((idx, mm))
    cat = lambda *a: np.concatenate(a)  # noqa: E731
    flat = jax.tree.map(cat, *[f for f, _ in flats])
    d = jax.tree.map(cat, *[g for _, g in flats])
    states, sens = sim.simulate(flat.ctrl, d)
    obs = {k: np.asarray(v) for k, v in sim.observations(states, sens, flat, d).items()}
    out = {k: np.empty((s, r, m) + v.shape[1:], v.dtype) for k, v in obs.items()}
    start = 0
    for idx, mm in parts:
        n = idx.size * r * mm
        for k, v in obs.items():
            out[k][idx] = v[start:start + n].reshape((idx.size, r, mm) + v.shape[1:])  # mm = 1 repeats over M
        start += n
    return {k: jnp.asarray(v, dtype) for k, v in out.items()}


def make_varied_update(learner: CPI2, config, basis: Basis, cost: Cost, var: Variation, evaluate: bool = True,
                       nthread: Optional[int] = None, engine: str = "native") -> Callable:
    """`make_native_update(..., batched=True)` in a varied scene, with common random numbers (`Variation`).

    Per update and learner: M scenes are drawn from the update's key (the attractor-only
    twins of a seed, sharing its keys, see the same ones); the K - sigma new rollouts, the
    noise-free one and the sigma reused ones all run in each, and the reused ones' costs
    are replaced by their re-run's before `tell` ranks them. Returns a host-side
    `update(state, cost_params, key) -> (state, UpdateInfo)` over S learners.
    """
    _n_steps_check("make_varied_update", config, basis)
    sim = make_simulator(config, nthread, engine)
    dtype = _dtype()
    sched_b = jax.vmap(_schedule_fn(cdmp_policy(basis), config.n_steps, sim.controls,
                                    jnp.asarray(sim.x0, dtype), dtype))
    score_one = _score_fn(cost, config.dt, config.bound, False, sim.obs_type)
    draw = draws_fn(config, var, dtype)
    sigma = learner.n_reuse

    def ask_one(state, key, scale):
        params, state, batch, keys = learn.ask_batch(learner, state, key, evaluate)
        buf = state.buffer
        old = CDMPParams(buf.theta_x, buf.theta_p, jnp.broadcast_to(state.theta.kappa_v, (sigma,)))
        full = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), old, batch)
        keys = jnp.concatenate([jax.random.split(jax.random.fold_in(key, REUSE_SALT), sigma), keys])
        return params, state, sched_b(full, keys), draw(jax.random.fold_in(key, DRAW_SALT), scale)

    def tell_one(state, params, cost_params, obs, sched, scale):
        per = jax.vmap(jax.vmap(score_one, in_axes=(None, 0, None)), in_axes=(None, 0, 0))
        res = _mean_over_draws(per(cost_params, obs, sched), 1, scale != 0)  # (R,): [reused, new, noise-free]
        buf = state.buffer._replace(q=res.q[:sigma], ctrl=res.ctrl[:sigma], phi=res.phi[:sigma])
        rest = jax.tree.map(lambda a: a[sigma:], res)
        return learn.tell_batch(learner, state._replace(buffer=buf), params, rest, evaluate)

    ask = jax.jit(jax.vmap(ask_one))
    # on a GPU in chunks of learners (`learn._chunked`: cuSOLVER's batched eigh has a limit); obs (S, R, M, N, ...):
    # rows R x M, each of N steps
    tell = jax.jit(learn._chunked(tell_one, max(1, learn.CHUNK_ROWS // config.n_steps)))
    scale = jnp.asarray(var.scale, dtype)

    def update(state, cost_params, key):
        params, state, sched, draws = ask(state, key, scale)
        _check(False, sched.asym)
        return tell(state, params, cost_params, _observe_drawn(sim, sched, draws, dtype, var.scale), sched, scale)

    update.sim = sim
    return update


def make_varied_eval(config, basis: Basis, cost: Cost, sim=None, nthread: Optional[int] = None,
                     engine: str = "native") -> Callable:
    """`evaluate(theta, cost_params, draws, scale=None) -> (total cost (S, M), RolloutResult (S, M) with
    traces)`: S noise-free CDMPs, each in the M drawn scenes `draws` (leading S, M) of its learner; `scale`
    (S,) as `_observe_drawn`'s (a learner with 0 sees the nominal scene, simulated once)."""
    sim, dtype, sched_one, result_one = _eval_parts("make_varied_eval", config, basis, cost, sim, nthread, engine)

    @jax.jit
    def schedules(theta):
        params = CDMPParams(theta.theta_x[:, None, None], theta.theta_p[:, None, None], theta.kappa_v[:, None])
        keys = jax.random.split(jax.random.key(0), theta.kappa_v.shape[0])[:, None]
        return jax.vmap(jax.vmap(sched_one))(params, keys)  # (S, 1, ...)

    def per_learner(cost_params, obs, sched):
        res = jax.vmap(result_one, in_axes=(None, 0, None))(cost_params, obs, sched)  # over the M scenes
        return learn.total_cost(res), res

    chunked = learn._chunked(per_learner, learn.CHUNK_ROWS, obs_arg=1)  # obs (S, M, N, ...): rows M x N

    @jax.jit
    def results(cost_params, obs, sched):
        return chunked(cost_params, jax.tree.map(lambda a: a[:, 0], obs), jax.tree.map(lambda a: a[:, 0], sched))

    def evaluate(theta: CDMPParams, cost_params, draws, scale=None):
        sched = schedules(theta)
        _check(False, sched.asym)
        return results(cost_params, _observe_drawn(sim, sched, draws, dtype, scale), sched)

    evaluate.sim = sim
    return evaluate
