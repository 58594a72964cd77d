"""Costs: PI2's generalised path cost (eq. 15) and the pushing costs (eqs. 21-24).

Choice for eq. (24): the seed asks for a constant 0.1 m/s in x2 "while moving from start
to end position" over a 10 s window in which that motion takes about 4.4 s. Holding
0.1 m/s for all 10 s would carry the box a metre past the goal, so the target velocity
here is (0, 0.1, 0) m/s while the end-effector is short of the goal in x2, and zero once
it has reached it; the terminal cost (eq. 23) then asks it to rest at the goal.

Eqs. (21)-(24) never mention the box: a policy that lifts the pusher over it or slips past
it reaches the goal at lower cost than one that pushes (measured: 2 of 5 default seeds
learn that). `w_obj` (0 by default, i.e. the seed's cost) adds w_obj ||x_obj_goal - x_obj||
at t_N, the box's distance from where a pusher resting at the goal leaves it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from saphari_jax.rollout import Action, Cost, Obs


def path_cost(q: jax.Array, ctrl: jax.Array, phi: jax.Array) -> jax.Array:
    """S(tau_i) = phi + sum_{j>=i} q_j + sum_{j>=i+1} ctrl_j for every i: (N,), (N,), () -> (N,).

    `ctrl` is the control cost 1/2 u^T R u per step; its sum starts at i + 1, eq. (15).
    """
    q_to_go = jnp.cumsum(q[::-1])[::-1]
    c_to_go = jnp.cumsum(ctrl[::-1])[::-1]
    c_next = jnp.concatenate([c_to_go[1:], jnp.zeros((1,), ctrl.dtype)])
    return phi + q_to_go + c_next  # Eq. (15)


def stiffness_eigenvalues(k: jax.Array) -> jax.Array:
    """Eigenvalues lambda^P_l of the symmetrised stiffness, ascending: (..., m, m) -> (..., m) N/m."""
    return jnp.linalg.eigvalsh(0.5 * (k + jnp.swapaxes(k, -1, -2)))


def safe_norm(v: jax.Array) -> jax.Array:
    """||v|| over the last axis, exact, with a zero (not NaN) gradient at v = 0."""
    sq = jnp.sum(v * v, axis=-1)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


class PushingWeights(NamedTuple):
    """Cost weights and targets of the pushing task, Sec. 2.4 (all arrays: sweepable)."""

    w_acc: jax.Array  # () per m/s^2, on ||xdd||, eq. (22)
    w_gain: jax.Array  # () per N/m, on sum of stiffness eigenvalues, eq. (22)
    w_ext: jax.Array  # () per N, on ||f_ext||, eq. (22)
    w_vel: jax.Array  # () per m/s, on g, eqs. (22), (24)
    w_move: jax.Array  # () per m/s, on final ||xd||, eq. (23)
    w_goal: jax.Array  # () per m, on final goal distance, eq. (23)
    v_target: jax.Array  # (m,) m/s, (0, 0.1, 0), eq. (24)
    x_goal: jax.Array  # (m,) m, x_tN
    r: jax.Array  # (m, m) control weight R of eq. (14); zero: eq. (22) has no such term
    w_obj: jax.Array  # () per m, on the final box distance from x_obj_goal (not in the seed: 0)
    x_obj_goal: jax.Array  # (3,) m, box centre with the pusher resting at x_goal


def pushing_weights(x_goal, v_target=(0.0, 0.1, 0.0), w_acc=1e3, w_gain=5.0, w_ext=8e3,
                    w_vel=7e5, w_move=5e4, w_goal=5e5, dtype=None, w_obj=0.0,
                    x_obj_goal=None) -> PushingWeights:
    """The seed's weights (Sec. 2.4) as arrays, plus the optional box term (module docstring).

    x_obj_goal defaults to x_goal (only used when w_obj > 0).
    """
    a = lambda v: jnp.asarray(v, dtype=dtype)  # noqa: E731
    m = len(x_goal)
    x_obj_goal = x_goal if x_obj_goal is None else x_obj_goal
    return PushingWeights(a(w_acc), a(w_gain), a(w_ext), a(w_vel), a(w_move), a(w_goal),
                          a(v_target), a(x_goal), jnp.zeros((m, m), dtype=dtype), a(w_obj), a(x_obj_goal))


def target_velocity(w: PushingWeights, x: jax.Array) -> jax.Array:
    """v_target while short of the goal along the target direction, 0 after (module docstring)."""
    direction = w.v_target / jnp.maximum(safe_norm(w.v_target), 1e-12)
    short = jnp.dot(w.x_goal - x, direction) > 0.0
    return jnp.where(short, w.v_target, jnp.zeros_like(w.v_target))


EXT_SOURCES = ("auto", "force", "torque")


def pushing_step_cost(w: PushingWeights, obs: Obs, action: Action, ext_source: str = "auto"):
    """Immediate cost r of eq. (22) and its parts; the eigenvalues are computed on device.

    ||T_ext|| of eq. (22) is the external joint-torque estimate `obs.tau_ext` (N m) where the
    observation has one (the arm) and `ext_source` is "auto" or "torque", else the contact
    force on the end-effector `obs.f_ext` (N; the floating pusher).
    """
    lam = stiffness_eigenvalues(action.k)
    g = safe_norm(target_velocity(w, obs.x) - obs.xd)  # Eq. (24)
    acc, f_ext = safe_norm(obs.xdd), safe_norm(obs.f_ext)
    tau = getattr(obs, "tau_ext", None)
    if ext_source == "torque" and tau is None:
        raise ValueError("pushing_cost(ext_source='torque'): the env's Obs has no tau_ext")
    use_tau = tau is not None and ext_source in ("auto", "torque")
    ext = safe_norm(tau) if use_tau else f_ext
    q = w.w_acc * acc + w.w_gain * jnp.sum(lam) + w.w_ext * ext + w.w_vel * g  # Eq. (22)
    speed = jnp.dot(obs.xd, w.v_target) / jnp.maximum(safe_norm(w.v_target), 1e-12)
    metrics = {"vel_err": g, "f_ext": f_ext, "acc": acc, "k_eig": lam, "speed": speed}
    if tau is not None:
        metrics["tau_ext"] = safe_norm(tau)
    x_obj = getattr(obs, "x_obj", None)
    if x_obj is not None:  # m, the box's distance from x_obj_goal; "final_": reported at t_N
        metrics["final_box_dist"] = safe_norm(w.x_obj_goal - x_obj)
    return q, metrics


def pushing_terminal_cost(w: PushingWeights, obs: Obs) -> jax.Array:
    """phi_tN = w_move ||xd|| + w_goal ||x_tN - x||, eq. (23) (+ w_obj ||x_obj_goal - x_obj||)."""
    phi = w.w_move * safe_norm(obs.xd) + w.w_goal * safe_norm(w.x_goal - obs.x)  # Eq. (23)
    if getattr(obs, "x_obj", None) is not None:  # the optional box term (module docstring)
        phi = phi + w.w_obj * safe_norm(w.x_obj_goal - obs.x_obj)
    return phi


def pushing_cost(ext_source: str = "auto") -> Cost:
    """The pushing cost of Sec. 2.4 as a `rollout.Cost` over `PushingWeights`.

    Args:
      ext_source: what ||T_ext|| of eq. (22) measures: "auto" (joint torques where the
        env observes them, else the contact force), "force" or "torque".
    """
    if ext_source not in EXT_SOURCES:
        raise ValueError(f"pushing_cost: ext_source={ext_source!r}; allowed: {EXT_SOURCES}")
    step = lambda w, obs, action: pushing_step_cost(w, obs, action, ext_source)  # noqa: E731
    return Cost(step=step, terminal=pushing_terminal_cost, control_weight=lambda w: w.r)
