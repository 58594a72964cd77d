"""Costs: PI2's generalised path cost (eq. 15) and the pushing costs (eqs. 21-24).

Eq. (24) asks for a constant 0.1 m/s in x2 "while moving from start to end position"
within a 10 s rollout in which that motion takes about 4.4 s. Two readings, both array
data in `PushingWeights`:

* "window" (the default): the target is v_target inside the planned movement
  [t_on, t_off], t_off = t_on + (x_goal - x_start) . e / |v_target| (e the target
  direction), and zero outside it. The target is a function of time, as the paper's
  Fig. 3 draws it.
* "short_of_goal": v_target while the end-effector is short of the goal along e, zero
  after. This target depends on the state, so it pays a policy for arriving early.

Eqs. (21)-(24) never mention the box. `w_obj` (0 by default, i.e. the paper's cost) adds
w_obj ||x_obj_goal - x_obj|| at t_N, the box's distance from where a pusher resting at the
goal leaves it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from saphari_jax import _checks as chk
from saphari_jax.types import Action, Cost, Obs


def path_cost(q: jax.Array, ctrl: jax.Array, phi: jax.Array) -> jax.Array:
    """S(tau_i) = phi + sum_{j>=i} q_j + sum_{j>=i+1} ctrl_j for every i: (N,), (N,), () -> (N,).

    `ctrl` is the control cost 1/2 u^T R u per step; its sum starts at i + 1, eq. (15).
    """
    (n,) = chk.real_array("path_cost", "q", q, shape=("N",), what="state costs (N,)")
    chk.real_array("path_cost", "ctrl", ctrl, shape=(n,), what=f"control costs (N,) matching q's N = {n}")
    chk.real_array("path_cost", "phi", phi, shape=(), what="a terminal cost ()")
    q_to_go = jnp.cumsum(q[::-1])[::-1]
    c_to_go = jnp.cumsum(ctrl[::-1])[::-1]
    c_next = jnp.concatenate([c_to_go[1:], jnp.zeros((1,), ctrl.dtype)])
    return phi + q_to_go + c_next  # Eq. (15)


def stiffness_eigenvalues(k: jax.Array) -> jax.Array:
    """Eigenvalues lambda^P_l of the symmetrised stiffness, ascending: (..., m, m) -> (..., m) N/m."""
    chk.square("stiffness_eigenvalues", "k", k, floating=True, what="square float matrices (..., m, m) in N/m")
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
    w_obj: jax.Array  # () per m, on the final box distance from x_obj_goal (not in the paper: 0)
    x_obj_goal: jax.Array  # (3,) m, box centre with the pusher resting at x_goal
    t_window: jax.Array  # (2,) s, [t_on, t_off] of the planned movement, eq. (24) "window" reading
    by_state: jax.Array  # () 1.0: the "short_of_goal" reading of eq. (24), 0.0: "window"


TARGETS = ("window", "short_of_goal")


def planned_window(x_start, x_goal, v_target, t_on: float) -> tuple[float, float]:
    """s, [t_on, t_off]: the planned movement at |v_target| along v_target's direction, eq. (24)."""
    v = np.asarray(v_target, float)
    speed = float(np.linalg.norm(v))
    if speed == 0.0:
        return float(t_on), float(t_on)
    dist = float(np.dot(np.asarray(x_goal, float) - np.asarray(x_start, float), v / speed))
    return float(t_on), float(t_on) + max(dist, 0.0) / speed


def pushing_weights(x_goal, v_target=(0.0, 0.1, 0.0), w_acc=1e3, w_gain=5.0, w_ext=8e3,
                    w_vel=7e5, w_move=5e4, w_goal=5e5, dtype=None, w_obj=0.0,
                    x_obj_goal=None, t_window=(0.0, np.inf), target="window") -> PushingWeights:
    """The paper's weights (Sec. 2.4) as arrays, plus the optional box term (module docstring).

    x_goal, v_target, x_obj_goal: (3,); weights: finite and >= 0 (arrays of shapes that
    broadcast together are a sweep). x_obj_goal defaults to x_goal (only used when w_obj > 0).
    t_window: s, the planned movement [t_on, t_off] with t_on <= t_off (`planned_window`;
    t_off may be inf); target: "window" or "short_of_goal" (module docstring). Values are
    checked where concrete; TypeError or ValueError for a wrong argument.
    """
    _check_weights(x_goal, v_target, dict(w_acc=w_acc, w_gain=w_gain, w_ext=w_ext, w_vel=w_vel, w_move=w_move,
                                          w_goal=w_goal, w_obj=w_obj), dtype, x_obj_goal, t_window, target)
    a = lambda v: jnp.asarray(v, dtype=dtype)  # noqa: E731
    m = len(x_goal)
    x_obj_goal = x_goal if x_obj_goal is None else x_obj_goal
    return PushingWeights(a(w_acc), a(w_gain), a(w_ext), a(w_vel), a(w_move), a(w_goal),
                          a(v_target), a(x_goal), jnp.zeros((m, m), dtype=dtype), a(w_obj), a(x_obj_goal),
                          a(t_window), a(1.0 if target == "short_of_goal" else 0.0))


def _check_weights(x_goal, v_target, weights, dtype, x_obj_goal, t_window, target) -> None:
    """`pushing_weights`'s argument checks."""
    where = "pushing_weights"
    chk.choice(where, "target", target, TARGETS)
    chk.float_dtype(where, "dtype", dtype)
    for name, v, what in (("x_goal", x_goal, "a goal position in m"),
                          ("v_target", v_target, "a target velocity in m/s (x_goal's dimension)"),
                          ("x_obj_goal", x_obj_goal, "None or a box goal in m")):
        if v is None and name == "x_obj_goal":
            continue
        chk.real_array(where, name, v, shape=(3,), what=what)
        chk.real_values(where, name, v, unit="m/s" if name == "v_target" else "m", dtype=dtype)
    shapes = {name: chk.real_values(where, name, v, 0.0, dtype=dtype) for name, v in weights.items()}
    try:
        np.broadcast_shapes(*shapes.values())
    except ValueError:
        text = ", ".join(f"{k} {v}" for k, v in shapes.items())
        raise ValueError(f"{where}: shapes {text} do not broadcast; expected scalars or arrays of one shape") from None
    window = "[t_on, t_off] in s with t_on finite, t_on <= t_off (t_off may be inf)"
    chk.real_array(where, "t_window", t_window, shape=(2,), what=window)
    w = chk.values(t_window)
    if w is not None and not (np.isfinite(w[0]) and not np.isnan(w[1]) and w[0] <= w[1]):
        chk.refuse(where, "t_window", t_window, window)


def in_window(w: PushingWeights, t: jax.Array) -> jax.Array:
    """() bool: t inside the planned movement [t_on, t_off]."""
    return (t >= w.t_window[0]) & (t <= w.t_window[1])


def target_velocity(w: PushingWeights, x: jax.Array, t: jax.Array) -> jax.Array:
    """Eq. (24)'s target at (x, t): v_target inside the window or short of the goal, else 0."""
    direction = w.v_target / jnp.maximum(safe_norm(w.v_target), 1e-12)
    short = jnp.dot(w.x_goal - x, direction) > 0.0
    active = jnp.where(w.by_state > 0.5, short, in_window(w, t))
    return jnp.where(active, w.v_target, jnp.zeros_like(w.v_target))


EXT_SOURCES = ("auto", "force", "torque")


def pushing_step_cost(w: PushingWeights, obs: Obs, action: Action, ext_source: str = "auto"):
    """Immediate cost r of eq. (22) and its parts; the eigenvalues are computed on device.

    ||T_ext|| of eq. (22) is the external joint-torque estimate `obs.tau_ext` (N m) where the
    observation has one (the arm) and `ext_source` is "auto" or "torque", else the contact
    force on the end-effector `obs.f_ext` (N; the floating pusher).
    """
    lam = stiffness_eigenvalues(action.k)
    g = safe_norm(target_velocity(w, obs.x, obs.t) - obs.xd)  # Eq. (24)
    acc, f_ext = safe_norm(obs.xdd), safe_norm(obs.f_ext)
    tau = getattr(obs, "tau_ext", None)
    if ext_source == "torque" and tau is None:
        raise ValueError("pushing_cost(ext_source='torque'): the env's Obs has no tau_ext")
    use_tau = tau is not None and ext_source in ("auto", "torque")
    ext = safe_norm(tau) if use_tau else f_ext
    q = w.w_acc * acc + w.w_gain * jnp.sum(lam) + w.w_ext * ext + w.w_vel * g  # Eq. (22)
    speed = jnp.dot(obs.xd, w.v_target) / jnp.maximum(safe_norm(w.v_target), 1e-12)
    win = in_window(w, obs.t).astype(g.dtype)
    # |v - v_target| along the target direction inside the window (the paper's Fig. 3 error);
    # its time mean over mean(in_window) is the mean over the window
    metrics = {"vel_err": g, "f_ext": f_ext, "acc": acc, "k_eig": lam, "speed": speed, "in_window": win,
               "window_speed_err": win * jnp.abs(speed - safe_norm(w.v_target))}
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
