"""One C-PI2 update as one jitted call: ask -> K - sigma rollouts (vmapped) -> tell.

`make_update` is what experiments and sweeps use; vmapping it over learners gives a
sweep of whole learners in one batched call.
"""


from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from saphari_jax import _checks as chk
from saphari_jax.cdmp import CDMPParams, cdmp_policy
from saphari_jax.cpi2 import CPI2, CPI2Info, CPI2State
from saphari_jax.basis import Basis
from saphari_jax.engine.rollout import Cost, Env, rollout


class UpdateInfo(NamedTuple):
    """What one update reports (small: per-rollout scalars, no per-step arrays)."""

    cpi2: CPI2Info  # the learner's diagnostics
    diverged: jax.Array  # (K - sigma,) bool, new rollouts that diverged
    metrics: dict  # name -> (K - sigma, ...) time-averaged metrics of the new rollouts ("final_*": at t_N)
    eval_cost: jax.Array  # () S(tau_0) of the noise-free policy the new rollouts explored
    # around (theta before this update; NaN when evaluate=False)
    eval_metrics: dict  # name -> (...) its time-averaged metrics


def policy_cost(env: Env, basis: Basis, cost: Cost, theta: CDMPParams, cost_params, key,
                trace: bool = False):
    """Runs the noise-free CDMP `theta` (p, ...) once; returns (total cost, RolloutResult)."""
    params = CDMPParams(theta.theta_x[None], theta.theta_p[None], theta.kappa_v)
    res = rollout(env, cdmp_policy(basis), cost, params, cost_params, key, trace=trace)
    return total_cost(res), res


def total_cost(res) -> jax.Array:
    """S(tau_0) = phi + sum_i q_i + sum_{i>=1} ctrl_i of a rollout, eq. (15)."""
    return res.phi + jnp.sum(res.q, axis=-1) + jnp.sum(res.ctrl[..., 1:], axis=-1)


def with_mean_policy(params: CDMPParams, theta: CDMPParams) -> CDMPParams:
    """Appends the noise-free `theta` (p, ...) as one more rollout to `ask`'s batch (K - sigma, T, ...)."""
    t_dim = params.theta_x.shape[1]
    mean = CDMPParams(jnp.broadcast_to(theta.theta_x, (1, t_dim) + theta.theta_x.shape),
                      jnp.broadcast_to(theta.theta_p, (1, t_dim) + theta.theta_p.shape),
                      theta.kappa_v[None])
    return jax.tree.map(lambda a, b: jnp.concatenate([a, b]), params, mean)


def reduce_metric(name: str, v: jax.Array, axis: int) -> jax.Array:
    """A per-step metric over a rollout's time `axis`: its mean, or its last value for "final_*"."""
    return jnp.take(v, -1, axis=axis) if name.startswith("final_") else jnp.mean(v, axis=axis)


def tell_batch(learner: CPI2, state: CPI2State, params: CDMPParams, res, evaluate: bool):
    """Tells the K - sigma new rollouts of `res` (plus the noise-free one last, if `evaluate`).

    Shared by the MJX update and the native backend; returns (state, UpdateInfo).
    """
    n_new = learner.n_new
    new = jax.tree.map(lambda a: a[:n_new], res)
    state, info = learner.tell(state, params, new.q, new.ctrl, new.phi)
    metrics = {k: reduce_metric(k, v, 1) for k, v in new.metrics.items()}
    if evaluate:
        ev = jax.tree.map(lambda a: a[n_new], res)
        ev_cost = total_cost(ev)
        ev_metrics = {k: reduce_metric(k, v, 0) for k, v in ev.metrics.items()}
    else:
        ev_cost, ev_metrics = jnp.asarray(jnp.nan, new.phi.dtype), {}
    return state, UpdateInfo(cpi2=info, diverged=new.diverged, metrics=metrics,
                             eval_cost=ev_cost, eval_metrics=ev_metrics)


def make_update(learner: CPI2, env: Env, basis: Basis, cost: Cost, evaluate: bool = True):
    """Returns `update(state, cost_params, key) -> (state, UpdateInfo)` (not jitted: jit or vmap it).

    Args:
      learner: a `cpi2(...)` learner on `basis`.
      env: the task; its n_steps must equal the basis' N.
      basis: the CDMP's temporal basis.
      cost: the task cost; `cost_params` is passed at call time (sweepable arrays).
      evaluate: also run the noise-free policy (theta before the update) as one more
        rollout in the same batch, for an honest learning curve. Sharing the batch keeps
        one copy of the physics in the compiled graph.
    """
    if env.n_steps != basis.h.shape[0]:
        raise ValueError(f"make_update: env.n_steps={env.n_steps} != basis N={basis.h.shape[0]}")
    policy = cdmp_policy(basis)
    roll = jax.vmap(lambda pp, cp, k: rollout(env, policy, cost, pp, cp, k), in_axes=(0, None, 0))

    def update(state: CPI2State, cost_params: Any, key: jax.Array):
        if not isinstance(state, CPI2State):
            chk.refuse("update", "state", state, "a CPI2State (learner.init(...)); vmap update over learners",
                       TypeError)
        chk.prng_key("update", "key", key)
        params, state, batch, keys = ask_batch(learner, state, key, evaluate)
        return tell_batch(learner, state, params, roll(batch, cost_params, keys), evaluate)

    return update


def ask_batch(learner: CPI2, state: CPI2State, key: jax.Array, evaluate: bool):
    """The rollouts one update runs: `ask`'s K - sigma CDMPs, plus the noise-free one last if `evaluate`.

    Returns (params, state, batch, keys): ask's params and state, the batch to roll out
    (K - sigma + evaluate, ...) and one rollout key per element of it.
    """
    k_ask, k_roll = jax.random.split(key)
    theta = state.theta
    params, state = learner.ask(k_ask, state)
    batch = with_mean_policy(params, theta) if evaluate else params
    return params, state, batch, jax.random.split(k_roll, learner.n_new + int(evaluate))


# most per-step rows (rollouts x steps) scored in one batched call on a GPU: the stiffness eigenvalues of
# eq. (22) are one batched cuSOLVER call there, which refuses a batch of millions of 3x3 matrices
CHUNK_ROWS = 1 << 18


def _chunked(f: Callable, max_rows: int, obs_arg: int = 3) -> Callable:
    """`jax.vmap(f)` over the learner axis; on a GPU in chunks of learners whose rows (the first two axes
    after the learner's of argument `obs_arg`, e.g. rollouts x steps) stay within `max_rows`
    (`jax.lax.map` with a batch size: the same values, a bounded batch per call)."""
    batched = jax.vmap(f)

    def g(*args):
        if jax.default_backend() == "cpu":
            return batched(*args)
        s = jax.tree.leaves(args)[0].shape[0]
        rows = max(int(a.shape[1] * a.shape[2]) for a in jax.tree.leaves(args[obs_arg]) if a.ndim >= 3)
        size = max(1, min(s, max_rows // max(rows, 1)))
        return batched(*args) if size >= s else jax.lax.map(lambda a: f(*a), args, batch_size=size)

    return g


def make_host_update(learner: CPI2, prepare: Callable, simulate: Callable, score: Callable,
                     evaluate: bool = True, batched: bool = False) -> Callable:
    """`make_update`'s loop around physics stepped outside JAX: ask_batch -> simulate -> tell_batch.

    Args:
      learner: the C-PI2 learner.
      prepare: (batch, keys) -> what `simulate` needs (traceable, e.g. control schedules).
      simulate: host function, prepare's output (leading axes (S,) n_roll with `batched`)
        -> observations (arrays with the same leading axes).
      score: (cost_params, observations, prepare's output) -> RolloutResult of one
        learner's n_roll rollouts (traceable).
      evaluate, batched: as `make_update`; with `batched` every input carries a leading
        S axis (S learners, as `jax.vmap(make_update(...))` takes them) and `simulate`
        sees all S n_roll rollouts at once.

    Returns a host-side `update(state, cost_params, key) -> (state, UpdateInfo)` drawing the
    same keys as `make_update`'s.
    """
    def ask_one(state, key):
        params, state, batch, keys = ask_batch(learner, state, key, evaluate)
        return params, state, prepare(batch, keys)

    def tell_one(state, params, cost_params, obs, prepared):
        return tell_batch(learner, state, params, score(cost_params, obs, prepared), evaluate)

    ask = jax.jit(jax.vmap(ask_one) if batched else ask_one)
    tell = jax.jit(_chunked(tell_one, CHUNK_ROWS) if batched else tell_one)

    def update(state: CPI2State, cost_params, key):
        params, state, prepared = ask(state, key)
        return tell(state, params, cost_params, simulate(prepared), prepared)

    return update
