"""The rollout engine: one rollout as a `lax.scan` over control steps.

Everything here is written for a single rollout and batched with `jax.vmap` at the
call site (`batched_rollout`). The engine is generic over three small protocols
(defined in `saphari_jax.types`):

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


from typing import Any, Callable

import jax
import jax.numpy as jnp


from saphari_jax import _checks as chk
from saphari_jax.types import Action, Cost, Env, Obs, Policy, RolloutResult, Trace  # noqa: F401  (re-exported)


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
        q, ctrl, metrics, bad_i = step_terms(cost, cost_params, r_weight, obs_next, action, env.bound)
        bad = bad | bad_i
        out = (q, ctrl, metrics, (obs_next, action) if trace else None)
        return (state, pstate, obs_next, bad), out

    obs0 = env.observe(state0)
    obs0 = obs0._replace(xdd=jnp.zeros_like(obs0.x), t=jnp.zeros((), obs0.x.dtype))
    carry0 = (state0, pstate0, obs0, jnp.asarray(False))
    (_, _, obs_n, bad), (q, ctrl, metrics, tr) = jax.lax.scan(
        body, carry0, jnp.arange(env.n_steps)
    )
    return finish(cost, cost_params, obs_n, q, ctrl, metrics, bad, Trace(*tr) if trace else None)


def step_terms(cost: Cost, cost_params: Any, r_weight: jax.Array, obs_next: Obs, action: Action, bound: float):
    """The scoring of one control step i, shared by every backend.

    Returns (q_i, ctrl_i, metrics_i, bad_i): the state cost of obs_{i+1}, the control cost
    of action_i, the cost's metrics, and whether obs_{i+1} is non-finite or beyond `bound`.
    """
    q, metrics = cost.step(cost_params, obs_next, action)
    ctrl = 0.5 * action.command @ r_weight @ action.command  # Eq. (14)
    finite = jnp.all(jnp.isfinite(obs_next.x)) & jnp.all(jnp.isfinite(obs_next.xd))
    return q, ctrl, metrics, ~finite | jnp.any(jnp.abs(obs_next.x) > bound)


def finish(cost: Cost, cost_params: Any, obs_n: Obs, q, ctrl, metrics, bad, trace: Trace | None = None
           ) -> RolloutResult:
    """A rollout's `RolloutResult` from its per-step terms: phi = cost.terminal(obs_N), inf if it diverged."""
    phi = cost.terminal(cost_params, obs_n)
    bad = bad | ~jnp.isfinite(phi) | ~jnp.all(jnp.isfinite(q))
    phi = jnp.where(bad, jnp.inf, phi)
    return RolloutResult(q=q, ctrl=ctrl, phi=phi, metrics=metrics, diverged=bad, trace=trace)


def score(cost: Cost, cost_params: Any, obs: Obs, action: Action, bound: float, trace: bool = False
          ) -> RolloutResult:
    """One recorded rollout's `RolloutResult`, with `rollout`'s scoring (`step_terms`, `finish`).

    For simulators that step physics outside JAX (the native backend): `obs` holds
    obs_1 .. obs_N and `action` action_0 .. action_{N-1}, every leaf with a leading N.
    """
    r_weight = cost.control_weight(cost_params)
    q, ctrl, metrics, bad = jax.vmap(lambda o, a: step_terms(cost, cost_params, r_weight, o, a, bound))(obs, action)
    obs_n = jax.tree.map(lambda a: a[-1], obs)
    return finish(cost, cost_params, obs_n, q, ctrl, metrics, jnp.any(bad), Trace(obs, action) if trace else None)


def batched_rollout(
    env: Env, policy: Policy, cost: Cost, trace: bool = False
) -> Callable[[Any, Any, jax.Array], RolloutResult]:
    """Returns a jitted `f(policy_params, cost_params, keys)` running K rollouts at once.

    `policy_params` and `keys` carry a leading K axis; `cost_params` is shared.
    """

    def one(pp, cp, key):
        return rollout(env, policy, cost, pp, cp, key, trace=trace)

    run = jax.jit(jax.vmap(one, in_axes=(0, None, 0)))

    def batched(policy_params, cost_params, keys):
        """K rollouts; the K of `keys` and of every leaf of `policy_params` checked before the jitted call."""
        shp, _ = chk.spec("batched_rollout", "keys", keys, "K PRNG keys (jax.random.split(key, K))")
        chk.prng_keys("batched_rollout", "keys", keys, shp[0] if shp else None)
        k = shp[0]
        for path, leaf in jax.tree_util.tree_flatten_with_path(policy_params)[0]:
            name = "policy_params" + jax.tree_util.keystr(path)
            lshp, _ = chk.spec("batched_rollout", name, leaf)
            if not lshp or lshp[0] != k:
                chk.refuse("batched_rollout", name, leaf, f"a leading axis of K = {k} rollouts, as keys")
        return run(policy_params, cost_params, keys)

    return batched
