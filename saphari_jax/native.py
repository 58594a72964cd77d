"""Native CPU backend: CDMP rollouts of the pushing task in MuJoCo C via `mujoco.rollout`.

A CDMP's x_d(t) and K(t) are functions of time only (eqs. 12-13), so the impedance law
F = K(t) (x_d(t) - x) - kappa_v xd + m_pusher g e_3 (eq. 11 + gravity compensation) can
run inside native MuJoCo at every physics step, exactly as the MJX env re-evaluates it at
every substep. The native model (`native_model`) is the shipped scene with 12 actuators:

* 3 motors on the slides, ctrl = [K (x_d - x_0)]_i + m g e_3: the state-free part;
* 3 velocity-gain actuators on the slides (gain = qdot_i), ctrl = -kappa_v;
* 6 length-gain actuators (gain = -L_a) on fixed tendons L_a = u_a^T q with
  u_a in {e1, e2, e3, e1+e2, e1+e3, e2+e3}; ctrl = c_a with K = sum_a c_a u_a u_a^T, i.e.
  c_ij = K_ij off the diagonal and c_i = K_ii - sum_{j != i} K_ij. These six rank-one
  matrices span the symmetric 3x3 matrices, so -sum_a c_a u_a L_a = -K q exactly.

The controls for every physics step are computed in JAX from the policy parameters, the
rollouts are stepped by `mujoco.rollout` over `nthread` threads (one MjData each), and the
costs are computed on the returned trajectories with the same `Cost` functions (vmapped).
`f_ext` (the contact force on the pusher, averaged over the substeps, as in the MJX env)
is recovered from the trajectory: the pusher's dofs are world-aligned slides of mass m, so
qfrc_constraint_k = m (v_{k+1} - v_k) / h - [K (x_d - x_k) - kappa_v v_k] (Euler).

Physics is float64 (MuJoCo C); costs follow JAX's default dtype. Policies whose x_d or K
depend on the state (a DS modulation policy) cannot run here and are refused with
`NativeBackendError`: they need the MJX backend (`saphari_jax.rollout.batched_rollout`).

The 7-DoF arm (`envs.arm.ArmConfig` in place of `PushingConfig`) runs on the same entry
points through `saphari_jax.native_arm.NativeArm`; it needs the arm's "actuators"
controller (the impedance run by MuJoCo's actuators) and refuses "projected".
"""

from __future__ import annotations

import os
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from saphari_jax.basis import Basis
from saphari_jax.cdmp import CDMPParams, cdmp_policy
from saphari_jax.cpi2 import CPI2, CPI2State
from saphari_jax.envs import pushing
from saphari_jax.envs._stiffness import DIRS, stiffness_controls
from saphari_jax.learn import tell_batch, total_cost, with_mean_policy
from saphari_jax.types import Action, Cost, Obs, Policy, RolloutResult, Trace

NU = 12  # actuators of the native model (module docstring)
_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS  # time, qpos, qvel (act, plugin: empty here)
ASYM_TOL = 1e-9  # relative |K - K^T| above which K is refused: the actuators realise symmetric K


class NativeBackendError(ValueError):
    """A policy or setting the native backend cannot run (use the MJX backend)."""


def native_model(config: pushing.PushingConfig = pushing.PushingConfig()) -> mujoco.MjModel:
    """The pushing scene plus the 12 impedance actuators, with `config` applied by `pushing.mj_model`."""
    spec = pushing.mj_spec(config)
    joints = [f"pusher_x{i}" for i in (1, 2, 3)]
    for i, j in enumerate(joints):
        a = spec.add_actuator(name=f"ff_{i}", trntype=mujoco.mjtTrn.mjTRN_JOINT, target=j)
        a.gaintype, a.biastype = mujoco.mjtGain.mjGAIN_FIXED, mujoco.mjtBias.mjBIAS_NONE
        a.gainprm[:3] = [1.0, 0.0, 0.0]
    for i, j in enumerate(joints):
        a = spec.add_actuator(name=f"damp_{i}", trntype=mujoco.mjtTrn.mjTRN_JOINT, target=j)
        a.gaintype, a.biastype = mujoco.mjtGain.mjGAIN_AFFINE, mujoco.mjtBias.mjBIAS_NONE
        a.gainprm[:3] = [0.0, 0.0, 1.0]  # force = ctrl * qdot_i
    for n, d in enumerate(DIRS):
        t = spec.add_tendon(name=f"u_{n}")
        for i in d:
            t.wrap_joint(joints[i], 1.0)
        a = spec.add_actuator(name=f"stiff_{n}", trntype=mujoco.mjtTrn.mjTRN_TENDON, target=f"u_{n}")
        a.gaintype, a.biastype = mujoco.mjtGain.mjGAIN_AFFINE, mujoco.mjtBias.mjBIAS_NONE
        a.gainprm[:3] = [0.0, -1.0, 0.0]  # force = -ctrl * L_a
    m = spec.compile()
    if m.nu != NU:
        raise RuntimeError(f"native_model: expected {NU} actuators, got {m.nu}")
    return m


def impedance_controls(x_d, k, kappa_v, x0, gcomp) -> jax.Array:
    """ctrl (12,) of the native model for one control step: x_d (3,), k (3, 3), kappa_v ()."""
    ff = k @ (x_d - x0) + gcomp
    return jnp.concatenate([ff, jnp.broadcast_to(-kappa_v, (3,)), stiffness_controls(k)])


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
            "only; run it on the MJX backend (saphari_jax.rollout.batched_rollout / learn.make_update)")
    if np.any(np.asarray(asym) > ASYM_TOL):
        raise NativeBackendError(
            f"stiffness K(t) is not symmetric (max relative |K - K^T| = {float(np.max(asym)):.3g}); "
            "the native actuators realise symmetric K only; use the MJX backend")


class NativePushing:
    """The native pushing simulator: model, one MjData per thread, `mujoco.rollout` stepping.

    Interface shared with `native_arm.NativeArm`: `controls`, `simulate`, `observations`,
    `obs_type`, `x0`, `nthread`, `n_steps`.
    """

    obs_type = Obs

    def __init__(self, config: pushing.PushingConfig = pushing.PushingConfig(),
                 nthread: Optional[int] = None):
        self.config = config.validate()
        self.model = native_model(config)
        self.nthread = int(nthread or os.cpu_count() or 1)
        self.datas = [mujoco.MjData(self.model) for _ in range(self.nthread)]
        m = self.model
        qadr, dadr = pushing.pusher_indices(m)
        self.x0 = np.array(m.body_pos[m.body("pusher").id])  # (3,) m
        self.gcomp = np.array([0.0, 0.0, config.pusher_mass * -m.opt.gravity[2]])  # (3,) N
        self.n_sub = config.n_substeps
        self.n_steps = config.n_steps
        self.h = m.opt.timestep
        self.mass = float(config.pusher_mass)
        d = mujoco.MjData(m)
        self.state0 = np.empty(mujoco.mj_stateSize(m, _STATE))
        mujoco.mj_getState(m, d, self.state0, _STATE)
        self.iq = 1 + qadr  # state columns of the pusher's qpos (time comes first)
        self.iv = 1 + m.nq + dadr  # ... and qvel
        self._buf: dict = {}

    def controls(self, x_d: jax.Array, k: jax.Array, kappa_v: jax.Array) -> jax.Array:
        """ctrl (12,) of one control step (traceable)."""
        dtype = jnp.result_type(x_d)
        return impedance_controls(x_d, k, kappa_v, jnp.asarray(self.x0, dtype), jnp.asarray(self.gcomp, dtype))

    def simulate(self, ctrl: np.ndarray) -> tuple[np.ndarray, None]:
        """Steps B rollouts: ctrl (B, N, 12) per control step -> (states (B, N * n_sub, nstate), None).

        Row j of the states is the full physics state after physics step j + 1 (no sensors).
        """
        ctrl = np.asarray(ctrl, np.float64)
        b, n = ctrl.shape[:2]
        per_step = np.repeat(ctrl, self.n_sub, axis=1)
        if b not in self._buf:
            self._buf[b] = (np.empty((b, n * self.n_sub, self.state0.size)),
                            np.zeros((b, self.model.nv)),
                            np.broadcast_to(self.state0, (b, self.state0.size)).copy())
        out, warm, init = self._buf[b]
        if out.shape[1] != n * self.n_sub:
            out = np.empty((b, n * self.n_sub, self.state0.size))
        mj_rollout.rollout(self.model, self.datas[: max(1, min(self.nthread, b))], init, per_step,
                           initial_warmstart=warm, state=out, persistent_pool=True)
        return out, None

    def observations(self, states: np.ndarray, sens, sched: "Schedule") -> dict:
        """Per control step, float64: x, xd (B, N+1, 3), f_ext, x_obj (B, N, 3) (box centre)."""
        x, xd, f_ext = self.trajectories(states, sched.x_d, sched.k, sched.kappa_v)
        return {"x": x, "xd": xd, "f_ext": f_ext, "x_obj": pushing.box_centres(self.model, states, self.n_sub)}

    def trajectories(self, states: np.ndarray, sched_x_d, sched_k, sched_kv):
        """Per control step x (B, N+1, 3), xd (B, N+1, 3) and f_ext (B, N, 3) (float64 NumPy)."""
        b, ns, _ = states.shape
        n = ns // self.n_sub
        q = np.concatenate([np.broadcast_to(self.state0[self.iq], (b, 1, 3)), states[:, :, self.iq]], 1)
        v = np.concatenate([np.broadcast_to(self.state0[self.iv], (b, 1, 3)), states[:, :, self.iv]], 1)
        x = self.x0 + q  # (B, ns + 1, 3)
        xk = x[:, :-1].reshape(b, n, self.n_sub, 3)
        vk = v[:, :-1].reshape(b, n, self.n_sub, 3)
        x_d = np.asarray(sched_x_d, np.float64)
        k = np.asarray(sched_k, np.float64)
        kv = np.asarray(sched_kv, np.float64)
        force = (np.einsum("bnij,bnsj->bnsi", k, x_d[:, :, None] - xk)
                 - kv[:, :, None, None] * vk)  # F_k - gcomp at each physics step
        dv = (v[:, 1:] - v[:, :-1]).reshape(b, n, self.n_sub, 3)
        f_ext = np.mean(self.mass * dv / self.h - force, axis=2)  # mean qfrc_constraint, (B, N, 3)
        return x[:, :: self.n_sub], v[:, :: self.n_sub], f_ext


def _result_fn(cost: Cost, dt: float, bound: float, trace: bool, obs_type=Obs) -> Callable:
    """One rollout's `RolloutResult` from its trajectory, with `rollout.rollout`'s semantics.

    `obs` holds x, xd (N+1, 3), f_ext (N, 3) and any extra per-step field of `obs_type`.
    """

    def one(cost_params, obs: dict, sched: Schedule) -> RolloutResult:
        x, xd, f_ext = obs["x"], obs["xd"], obs["f_ext"]
        extra = {k: v for k, v in obs.items() if k not in ("x", "xd", "f_ext")}
        n = f_ext.shape[0]
        dtype = x.dtype
        t = (jnp.arange(1, n + 1)).astype(dtype) * dt
        obs = obs_type(x=x[1:], xd=xd[1:], xdd=(xd[1:] - xd[:-1]) / dt, f_ext=f_ext, t=t, **extra)
        command = (jnp.einsum("nij,nj->ni", sched.k, sched.x_d - x[:-1])
                   - sched.kappa_v[:, None] * xd[:-1])  # Eq. (11), as the policy saw obs_i
        action = Action(x_d=sched.x_d, k=sched.k, command=command, kappa_v=sched.kappa_v)
        q, metrics = jax.vmap(cost.step, in_axes=(None, 0, 0))(cost_params, obs, action)
        r = cost.control_weight(cost_params)
        ctrl = 0.5 * jnp.einsum("ni,ij,nj->n", command, r, command)  # Eq. (14)
        bad = ~jnp.all(jnp.isfinite(obs.x)) | ~jnp.all(jnp.isfinite(obs.xd))
        bad = bad | jnp.any(jnp.abs(obs.x) > bound)
        obs_n = jax.tree.map(lambda a: a[-1], obs)
        phi = cost.terminal(cost_params, obs_n)
        bad = bad | ~jnp.isfinite(phi) | ~jnp.all(jnp.isfinite(q))
        phi = jnp.where(bad, jnp.inf, phi)
        return RolloutResult(q=q, ctrl=ctrl, phi=phi, metrics=metrics, diverged=bad,
                             trace=Trace(obs, action) if trace else None)

    return one


def _dtype():
    return jax.dtypes.canonicalize_dtype(jnp.float64)


def make_simulator(config, nthread: Optional[int] = None):
    """`NativePushing` for a `PushingConfig`, `native_arm.NativeArm` for an `ArmConfig`.

    Raises:
      NativeBackendError: an arm config whose controller is not "actuators".
    """
    if isinstance(config, pushing.PushingConfig):
        return NativePushing(config, nthread)
    from saphari_jax.envs import arm

    if isinstance(config, arm.ArmConfig):
        if config.controller != "actuators":
            raise NativeBackendError(
                f"ArmConfig.controller = {config.controller!r}: the native backend runs the arm's "
                "'actuators' controller only (the impedance law inside MuJoCo); pass "
                "ArmConfig(controller='actuators') or use the MJX backend")
        from saphari_jax.native_arm import NativeArm

        return NativeArm(config, nthread)
    raise TypeError(f"native backend: config must be a PushingConfig or an ArmConfig, got {type(config).__name__}")


def _n_steps_check(name: str, config, basis: Basis) -> None:
    if config.n_steps != basis.h.shape[0]:
        raise ValueError(f"{name}: config.n_steps={config.n_steps} != basis N={basis.h.shape[0]}")


def _observe(sim, sched: Schedule, lead: tuple, dtype) -> dict:
    """Simulates the schedules (leading axes `lead`) and returns the observations, reshaped back."""
    flat = lambda a: np.asarray(a).reshape((-1,) + a.shape[len(lead):])  # noqa: E731
    states, sens = sim.simulate(flat(sched.ctrl))
    obs = sim.observations(states, sens, jax.tree.map(flat, sched))
    return {k: jnp.asarray(v.reshape(lead + v.shape[1:]), dtype) for k, v in obs.items()}


def native_batched_rollout(config, basis: Basis, cost: Cost, policy: Optional[Policy] = None,
                           trace: bool = False, nthread: Optional[int] = None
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

    Returns:
      A host-side (not jittable) `f(policy_params, cost_params, keys) -> RolloutResult`
      with the same leaves and shapes as the MJX engine's; `policy_params`, `keys` carry a
      leading K axis, `cost_params` is shared.
    """
    _n_steps_check("native_batched_rollout", config, basis)
    sim = make_simulator(config, nthread)
    check = policy is not None
    policy = policy if policy is not None else cdmp_policy(basis)
    dtype = _dtype()
    sched_one = _schedule_fn(policy, config.n_steps, sim.controls, jnp.asarray(sim.x0, dtype), dtype)
    sched_b = jax.jit(jax.vmap(sched_one))
    res_b = jax.jit(jax.vmap(_result_fn(cost, config.dt, config.bound, trace, sim.obs_type),
                             in_axes=(None, 0, 0)))

    def f(policy_params, cost_params, keys) -> RolloutResult:
        s = sched_b(policy_params, keys)
        _check(s.feedback if check else False, s.asym)
        return res_b(cost_params, _observe(sim, s, s.kappa_v.shape[:-1], dtype), s)

    f.sim = sim
    return f


def make_native_eval(config, basis: Basis, cost: Cost, nthread: Optional[int] = None, sim=None) -> Callable:
    """Native counterpart of `jit(vmap(lambda th, cp: learn.policy_cost(env, basis, cost, th, cp, key0, trace=True)))`.

    Returns a host-side `evaluate(theta, cost_params) -> (total cost (S,), RolloutResult)`
    for S noise-free CDMPs `theta` and S cost parameter sets, with traces. `sim`: reuse a
    simulator of the same config (e.g. `make_native_update(...).sim`) instead of building one.
    """
    _n_steps_check("make_native_eval", config, basis)
    sim = sim if sim is not None else make_simulator(config, nthread)
    dtype = _dtype()
    sched_one = _schedule_fn(cdmp_policy(basis), config.n_steps, sim.controls, jnp.asarray(sim.x0, dtype), dtype)
    result_one = _result_fn(cost, config.dt, config.bound, True, sim.obs_type)

    @jax.jit
    def schedules(theta):
        params = CDMPParams(theta.theta_x[:, None], theta.theta_p[:, None], theta.kappa_v)
        keys = jax.random.split(jax.random.key(0), theta.kappa_v.shape[0])  # unused by CDMPs
        return jax.vmap(sched_one)(params, keys)

    @jax.jit
    def results(cost_params, obs, sched):
        res = jax.vmap(result_one)(cost_params, obs, sched)
        return total_cost(res), res

    def evaluate(theta: CDMPParams, cost_params):
        sched = schedules(theta)
        _check(False, sched.asym)
        return results(cost_params, _observe(sim, sched, sched.kappa_v.shape[:-1], dtype), sched)

    evaluate.sim = sim
    return evaluate


def make_native_update(learner: CPI2, config, basis: Basis, cost: Cost, evaluate: bool = True,
                       batched: bool = False, nthread: Optional[int] = None) -> Callable:
    """Native counterpart of `learn.make_update(learner, make_env(config), basis, cost, evaluate)`.

    `config`: a `PushingConfig` or an `ArmConfig` with controller "actuators". Returns a
    host-side `update(state, cost_params, key) -> (state, UpdateInfo)` with the same key use,
    shapes and results as the MJX update (up to physics rounding). With `batched=True`,
    `state`, `cost_params` and `key` carry a leading S axis (S learners, as
    `jax.vmap(make_update(...))` takes them) and all S (K - sigma + evaluate) rollouts run in
    one `mujoco.rollout` call across the threads.
    """
    _n_steps_check("make_native_update", config, basis)
    sim = make_simulator(config, nthread)
    dtype = _dtype()
    sched_one = _schedule_fn(cdmp_policy(basis), config.n_steps, sim.controls, jnp.asarray(sim.x0, dtype), dtype)
    result_one = _result_fn(cost, config.dt, config.bound, False, sim.obs_type)
    n_roll = learner.n_new + int(evaluate)

    def ask_one(state: CPI2State, key):
        k_ask, k_roll = jax.random.split(key)  # as learn.make_update
        theta = state.theta
        params, state = learner.ask(k_ask, state)
        batch = with_mean_policy(params, theta) if evaluate else params
        sched = jax.vmap(sched_one)(batch, jax.random.split(k_roll, n_roll))
        return params, state, sched

    def tell_one(state: CPI2State, params, cost_params, obs, sched):
        res = jax.vmap(result_one, in_axes=(None, 0, 0))(cost_params, obs, sched)
        return tell_batch(learner, state, params, res, evaluate)

    ask = jax.jit(jax.vmap(ask_one) if batched else ask_one)
    tell = jax.jit(jax.vmap(tell_one) if batched else tell_one)

    def update(state: CPI2State, cost_params, key):
        params, state1, sched = ask(state, key)
        _check(False, sched.asym)
        obs = _observe(sim, sched, sched.kappa_v.shape[:-1], dtype)  # lead (S, n_roll) or (n_roll,)
        return tell(state1, params, cost_params, obs, sched)

    update.sim = sim
    return update
