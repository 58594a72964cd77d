"""One C-PI2 update as one jitted call: ask -> K - sigma rollouts (vmapped) -> tell.

`make_update` is what experiments and sweeps use; vmapping it over learners gives a
sweep of whole learners in one batched call.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from saphari_jax.cdmp import CDMPParams, cdmp_policy
from saphari_jax.cpi2 import CPI2, CPI2Info, CPI2State
from saphari_jax.basis import Basis
from saphari_jax.rollout import Cost, Env, rollout


class UpdateInfo(NamedTuple):
    """What one update reports (small: per-rollout scalars, no per-step arrays)."""

    cpi2: CPI2Info  # the learner's diagnostics
    diverged: jax.Array  # (K - sigma,) bool, new rollouts that diverged
    metrics: dict  # name -> (K - sigma, ...) time-averaged metrics of the new rollouts
    eval_cost: jax.Array  # () total cost S(tau_0) of the noise-free policy after the update
    eval_metrics: dict  # name -> (...) its time-averaged metrics


def policy_cost(env: Env, basis: Basis, cost: Cost, theta: CDMPParams, cost_params, key,
                trace: bool = False):
    """Runs the noise-free CDMP `theta` (p, ...) once; returns (total cost, RolloutResult)."""
    params = CDMPParams(theta.theta_x[None], theta.theta_p[None], theta.kappa_v)
    res = rollout(env, cdmp_policy(basis), cost, params, cost_params, key, trace=trace)
    total = res.phi + jnp.sum(res.q) + jnp.sum(res.ctrl[1:])  # S(tau_0), eq. (15)
    return total, res


def make_update(learner: CPI2, env: Env, basis: Basis, cost: Cost, evaluate: bool = True):
    """Returns `update(state, cost_params, key) -> (state, UpdateInfo)` (not jitted: jit or vmap it).

    Args:
      learner: a `cpi2(...)` learner on `basis`.
      env: the task; its n_steps must equal the basis' N.
      basis: the CDMP's temporal basis.
      cost: the task cost; `cost_params` is passed at call time (sweepable arrays).
      evaluate: also run the noise-free policy after the update (one extra rollout per
        update) for an honest learning curve.
    """
    if env.n_steps != basis.h.shape[0]:
        raise ValueError(f"make_update: env.n_steps={env.n_steps} != basis N={basis.h.shape[0]}")
    policy = cdmp_policy(basis)
    roll = jax.vmap(lambda pp, cp, k: rollout(env, policy, cost, pp, cp, k), in_axes=(0, None, 0))

    def update(state: CPI2State, cost_params: Any, key: jax.Array):
        k_ask, k_roll, k_eval = jax.random.split(key, 3)
        params, state = learner.ask(k_ask, state)
        res = roll(params, cost_params, jax.random.split(k_roll, learner.n_new))
        state, info = learner.tell(state, params, res.q, res.ctrl, res.phi)
        metrics = {k: jnp.mean(v, axis=1) for k, v in res.metrics.items()}
        if evaluate:
            ev_cost, ev = policy_cost(env, basis, cost, state.theta, cost_params, k_eval)
            ev_metrics = {k: jnp.mean(v, axis=0) for k, v in ev.metrics.items()}
        else:
            ev_cost, ev_metrics = jnp.asarray(jnp.nan), {}
        return state, UpdateInfo(cpi2=info, diverged=res.diverged, metrics=metrics,
                                 eval_cost=ev_cost, eval_metrics=ev_metrics)

    return update
