"""The rollout engine: one rollout as a `lax.scan` over control steps.

Everything here is written for a single rollout and batched with `jax.vmap` at the
call site (`batched_rollout`). The engine is generic over three small protocols:

* `Env`: a task's physics (pure JAX point mass, MJX pushing, DS reaching, ...).
* `Policy`: maps (params, step index, observation) to an `Action`.
* `Cost`: per-step state cost q_t (plus scalar metrics) and terminal cost phi.

Timing convention of one step i (i = 0 .. N-1), dt = control period:
    obs_i = env.observe(state_i)
    action_i = policy.act(params, pstate, i, obs_i)
    state_{i+1} = env.step(state_i, action_i)   # physics substeps inside
    q_i, metrics_i = cost.step(cost_params, obs_{i+1}, action_i)
and after the scan phi = cost.terminal(cost_params, obs_N). Only the per-step scalars
(q, ctrl, metrics) and, when asked for, the trace leave the device.
"""


from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp


class Obs(NamedTuple):
    """What a policy and a cost see of the physics after a control step."""

    x: jax.Array  # (m,) m, end-effector position
    xd: jax.Array  # (m,) m/s, end-effector velocity
    xdd: jax.Array  # (m,) m/s^2, acceleration over the last control period; envs return
    # zeros and the engine fills it in as (xd_{i+1} - xd_i) / dt, the same for every env
    f_ext: jax.Array  # (m,) N, external (contact) force acting on the end-effector
    t: Any = None  # () s, time at this observation; filled in by the engine
    x_obj: Any = None  # (3,) m, centre of the pushed object where the task has one (else None)


class Action(NamedTuple):
    """A policy's output at one control step."""

    x_d: jax.Array  # (m,) m, desired position x_d(t), eq. (12)
    k: jax.Array  # (m, m) N/m, stiffness K(t), eq. (13)
    command: jax.Array  # (m,) N, impedance command K (x_d - x) - kappa_v xd, eq. (11)
    kappa_v: jax.Array  # () N s/m, damping; lets an env re-evaluate the impedance law
    # K (x_d - x) - kappa_v xd at its physics rate (substeps) as a real 1 kHz controller does


class Env(NamedTuple):
    """A task as pure functions over its (pytree) physics state.

    Attributes:
      name: registry name.
      m: task-space dimension.
      dt: s, control period (one `step` call).
      n_steps: N, control steps per rollout (static).
      reset: key -> initial state.
      observe: state -> `Obs`.
      step: (state, action: Action) -> state one control period later. A simple env
        applies `action.command`; a physics env may re-evaluate the impedance law
        from (x_d, k, kappa_v) at every substep.
      bound: m, a rollout whose |x| exceeds this (or turns non-finite) has diverged.
    """

    name: str
    m: int
    dt: float
    n_steps: int
    reset: Callable[[jax.Array], Any]
    observe: Callable[[Any], Obs]
    step: Callable[[Any, Action], Any]
    bound: float = 10.0


class Policy(NamedTuple):
    """A policy: `init(params, key) -> pstate`, `act(params, pstate, i, obs) -> (Action, pstate)`."""

    init: Callable[[Any, jax.Array], Any]
    act: Callable[[Any, Any, jax.Array, Obs], tuple[Action, Any]]


class Cost(NamedTuple):
    """A task cost.

    step: (cost_params, obs_next, action) -> (q, metrics) with q a scalar state cost
      and metrics a dict of scalars (kept per step, e.g. velocity error, |f_ext|).
    terminal: (cost_params, obs_N) -> phi, the terminal cost.
    control_weight: cost_params -> R (m, m), the control weight of eq. (14); the
      control cost 1/2 command^T R command is kept apart from q because eq. (15)
      sums it from i+1.
    """

    step: Callable[[Any, Obs, Action], tuple[jax.Array, dict]]
    terminal: Callable[[Any, Obs], jax.Array]
    control_weight: Callable[[Any], jax.Array]


class Trace(NamedTuple):
    """Per-step traces, recorded only when asked for."""

    obs: Obs  # leaves (N, ...): observation after each step
    action: Action  # leaves (N, ...)


class RolloutResult(NamedTuple):
    """One rollout's costs. Batched with vmap every leaf gains a leading axis."""

    q: jax.Array  # (N,) state cost q_{t_i}, eq. (14)
    ctrl: jax.Array  # (N,) control cost 1/2 command^T R command, eq. (14)
    phi: jax.Array  # () terminal cost phi_{t_N}; +inf if the rollout diverged
    metrics: dict  # name -> (N,) per-step scalars
    diverged: jax.Array  # () bool: state left env.bound or turned non-finite
    trace: Optional[Trace]  # per-step traces when trace=True, else None


def rollout(
    env: Env,
    policy: Policy,
    cost: Cost,
    policy_params: Any,
    cost_params: Any,
    key: jax.Array,
    trace: bool = False,
) -> RolloutResult:
    """Runs one closed-loop rollout of N = env.n_steps control steps.

    Args:
      env, policy, cost: the task, policy and cost (static structure).
      policy_params: pytree for `policy.act`, e.g. CDMP parameters with noise.
      cost_params: pytree for `cost`, e.g. cost weights (arrays, so a sweep never
        recompiles).
      key: PRNG key for `env.reset` and `policy.init`.
      trace: also return per-step observations and actions.

    Returns:
      A `RolloutResult`.
    """
    k_env, k_pol = jax.random.split(key)
    state0 = env.reset(k_env)
    pstate0 = policy.init(policy_params, k_pol)
    r_weight = cost.control_weight(cost_params)

    def body(carry, i):
        state, pstate, obs, bad = carry
        action, pstate = policy.act(policy_params, pstate, i, obs)
        state = env.step(state, action)
        obs_next = env.observe(state)
        t_next = (i + 1).astype(obs_next.x.dtype) * env.dt
        obs_next = obs_next._replace(xdd=(obs_next.xd - obs.xd) / env.dt, t=t_next)
        q, metrics = cost.step(cost_params, obs_next, action)
        ctrl = 0.5 * action.command @ r_weight @ action.command  # Eq. (14)
        finite = jnp.all(jnp.isfinite(obs_next.x)) & jnp.all(jnp.isfinite(obs_next.xd))
        bad = bad | ~finite | jnp.any(jnp.abs(obs_next.x) > env.bound)
        out = (q, ctrl, metrics, (obs_next, action) if trace else None)
        return (state, pstate, obs_next, bad), out

    obs0 = env.observe(state0)
    obs0 = obs0._replace(xdd=jnp.zeros_like(obs0.x), t=jnp.zeros((), obs0.x.dtype))
    carry0 = (state0, pstate0, obs0, jnp.asarray(False))
    (_, _, obs_n, bad), (q, ctrl, metrics, tr) = jax.lax.scan(
        body, carry0, jnp.arange(env.n_steps)
    )
    phi = cost.terminal(cost_params, obs_n)
    bad = bad | ~jnp.isfinite(phi) | ~jnp.all(jnp.isfinite(q))
    phi = jnp.where(bad, jnp.inf, phi)
    return RolloutResult(
        q=q,
        ctrl=ctrl,
        phi=phi,
        metrics=metrics,
        diverged=bad,
        trace=Trace(*tr) if trace else None,
    )


def batched_rollout(
    env: Env, policy: Policy, cost: Cost, trace: bool = False
) -> Callable[[Any, Any, jax.Array], RolloutResult]:
    """Returns a jitted `f(policy_params, cost_params, keys)` running K rollouts at once.

    `policy_params` and `keys` carry a leading K axis; `cost_params` is shared.
    """

    def one(pp, cp, key):
        return rollout(env, policy, cost, pp, cp, key, trace=trace)

    return jax.jit(jax.vmap(one, in_axes=(0, None, 0)))
