"""A contact-free toy task in pure JAX: a point mass that must pass a via-point.

A 1 kg point mass in the plane is driven by the impedance command (force, N). The cost
asks it to pass `x_via` at `t_via` and to rest at `x_goal` at the end; the initial
policy, fitted to a straight demonstration, misses the via-point. It learns in seconds.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from saphari_jax import _checks as chk
from saphari_jax.costs import safe_norm
from saphari_jax.types import Action, Cost, Env, Obs

X_START = (0.0, 0.0)  # m
X_GOAL = (1.0, 0.0)  # m
X_VIA = (0.5, 0.2)  # m
T_VIA = 1.0  # s


def make_env(duration: float = 2.0, dt: float = 0.01, mass: float = 1.0, n_substeps: int = 2) -> Env:
    """Point mass, semi-implicit Euler at dt / n_substeps; state (x (2,), xd (2,)) in m, m/s.

    Raises TypeError or ValueError for a wrong argument: duration >= dt > 0 s, mass > 0 kg,
    n_substeps an int >= 1.
    """
    where = "toy.make_env"
    chk.real(where, "dt", dt, 0.0, lo_open=True, unit="s", concrete=True)
    chk.real(where, "duration", duration, float(dt), unit="s (at least dt)", concrete=True)
    chk.real(where, "mass", mass, 0.0, lo_open=True, unit="kg")
    chk.integer(where, "n_substeps", n_substeps, 1)
    h = dt / n_substeps

    def reset(key):
        del key
        z = jnp.zeros((2,))
        return (z + jnp.asarray(X_START), z)

    def observe(state):
        x, xd = state
        return Obs(x=x, xd=xd, xdd=jnp.zeros_like(x), f_ext=jnp.zeros_like(x))

    def step(state, action: Action):
        def sub(s, _):
            x, xd = s
            f = action.k @ (action.x_d - x) - action.kappa_v * xd  # impedance at the physics rate
            xd = xd + h * f / mass
            return (x + h * xd, xd), None

        state, _ = jax.lax.scan(sub, state, None, length=n_substeps)
        return state

    return Env(name="toy", m=2, dt=dt, n_steps=int(round(duration / dt)), reset=reset,
               observe=observe, step=step, bound=100.0)


class ToyWeights(NamedTuple):
    """Cost weights of the toy task (arrays: sweepable)."""

    w_via: jax.Array  # () per m, distance to the via-point near t_via
    w_acc: jax.Array  # () per (m/s^2)^2, squared acceleration
    w_goal: jax.Array  # () per m, final goal distance
    w_move: jax.Array  # () per m/s, final speed
    x_via: jax.Array  # (2,) m
    t_via: jax.Array  # () s
    x_goal: jax.Array  # (2,) m
    r: jax.Array  # (2, 2) control weight of eq. (14)


def toy_weights(w_via=1e3, w_acc=1e-3, w_goal=1e3, w_move=1e2, r=1e-6) -> ToyWeights:
    """The toy task's weights (finite, >= 0) with its via-point and goal."""
    for name, v in (("w_via", w_via), ("w_acc", w_acc), ("w_goal", w_goal), ("w_move", w_move), ("r", r)):
        chk.real_values("toy_weights", name, v, 0.0)
    a = jnp.asarray
    return ToyWeights(a(w_via), a(w_acc), a(w_goal), a(w_move), a(X_VIA), a(T_VIA), a(X_GOAL),
                      r * jnp.eye(2))


def toy_cost(width: float = 0.02) -> Cost:
    """Via-point cost: q_t = w_via ||x - x_via|| N(t; t_via, width) dt-weighted, + w_acc ||xdd||^2."""

    def step(w: ToyWeights, obs: Obs, action: Action):
        del action
        bump = jnp.exp(-0.5 * ((obs.t - w.t_via) / width) ** 2)
        via = safe_norm(obs.x - w.x_via)
        q = w.w_via * bump * via + w.w_acc * jnp.sum(obs.xdd**2)
        return q, {"via_dist": via}

    def terminal(w: ToyWeights, obs: Obs):
        return w.w_goal * safe_norm(obs.x - w.x_goal) + w.w_move * safe_norm(obs.xd)

    return Cost(step=step, terminal=terminal, control_weight=lambda w: w.r)
