"""Reaching past an obstacle with a modulated DS inside the rollout engine (Sec. 1).

An end-effector point mass in 3-D (pure JAX, like `envs.toy`) is driven by the impedance
law at the physics rate; the policy's desired motion comes from the modulated DS of
`saphari_jax.modulation`, recomputed at every control step:

* ``ds="optimal"`` (default): the optimal modulated velocity f' = M f + u*, eqs. (2)-(5),
  which keeps impenetrability and restores V' <= -gamma(p), so the goal is reached;
  ``ds="plain"``: the plain modulated DS p' = M(p) (f - v_o) + v_o (ref. [3], [2]).
* ``tracking="reference"`` (default): the policy carries a reference x_d in its state,
  set to the measured x at the first step and integrated along f'(x_d, t) by one RK4 step
  per control period; the command is K (x_d - x) - kappa_v (xd - v_d), a spring to the
  reference plus damping of the velocity error with the reference's own velocity over the
  period, v_d = (x_d(t + dt) - x_d(t)) / dt (the RK4 average of f'), as feed-forward. The reference is
  an exact (up to RK4) solution of the modulated DS, so it keeps Gamma >= 1 of the obstacle
  inflated by `Obstacle.margin`; the mass tracks it within a few mm, which the margin
  absorbs. ``tracking="feedback"``: f' is evaluated at the measured x each step and the
  command is the velocity servo kappa_v (f'(x, t) - xd) (x_d = x, no spring): reactive to
  pushes, but its lag is not bounded by a reference.

The unmodulated DS is f(x) = s(x) A (x - goal), saturated at `v_max` (s = min(1, v_max /
|A (x - goal)|) > 0 keeps the equilibrium and V(x) = (x - goal)^T P (x - goal) with
A^T P + P A = -I a Lyapunov function). Obstacles and goal live in `ReachParams`, so a batch
of random obstacle poses, goals and gains is a `jax.vmap`; a moving obstacle is an
`Obstacle` with a velocity (its center at time t is c + t v).

`NEEDS_STATE_FEEDBACK`: this policy must be called with the observed state at every control
step (the reference starts at the measured x, the command closes the loop on (x, xd), and in
``feedback`` mode the DS itself is evaluated at x). An engine that precomputes the command
tables open-loop, such as a native CPU backend replaying x_d(t), K(t), cannot run it and
should check `ds_policy.NEEDS_STATE_FEEDBACK` (also the module constant).

Contact with the obstacle is measured on its true surface (margin 0) by the cost's
``gamma`` metric (min over obstacles of Gamma at the end-effector; >= 1 means no contact),
and the goal error by ``goal_dist``; `summarize` reduces a batch of rollouts to both.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from saphari_jax import modulation as mod
from saphari_jax.costs import safe_norm
from saphari_jax.engine.rollout import rollout
from saphari_jax.types import Action, Cost, Env, Obs, Policy, RolloutResult

NEEDS_STATE_FEEDBACK = True  # see the module docstring; `ds_policy` carries the same flag

DS_MODES = ("optimal", "plain")
TRACKING_MODES = ("reference", "feedback")

START_LOW = (-0.55, -0.08, 0.22)  # m, default box of random starts
START_HIGH = (-0.45, 0.08, 0.38)  # m
GOAL = (0.45, 0.0, 0.3)  # m


def make_env(duration: float = 5.0, dt: float = 0.01, mass: float = 1.0, n_substeps: int = 10,
             start_low=START_LOW, start_high=START_HIGH) -> Env:
    """End-effector point mass in 3-D; state (x (3,) m, xd (3,) m/s).

    Physics: semi-implicit Euler at dt / n_substeps (1 kHz by default under a 100 Hz policy).
    The impedance law is re-evaluated at every substep as
    f = command - k (x - x_i) - kappa_v (xd - xd_i), with (x_i, xd_i) the state at the
    control step: for a command K (x_d - x_i) - kappa_v (xd_i - v_ff) this is exactly
    K (x_d - x) - kappa_v (xd - v_ff) with x_d and the feed-forward v_ff held over the period
    (and for `cdmp_policy` the toy env's K (x_d - x) - kappa_v xd).

    Args:
      duration: s, rollout length (N = duration / dt control steps).
      dt: s, control period.
      mass: kg.
      n_substeps: physics substeps per control step.
      start_low, start_high: (3,) m, box of uniformly random starts drawn by `reset`
        from its key; equal bounds give a fixed start.
    """
    lo, hi = np.asarray(start_low, float), np.asarray(start_high, float)
    if not (mass > 0 and dt > 0 and duration >= dt and n_substeps >= 1):
        raise ValueError(f"reaching env: mass={mass} (> 0 kg), dt={dt} (> 0 s), duration={duration} "
                         f"(>= dt s), n_substeps={n_substeps} (>= 1)")
    if lo.shape != (3,) or hi.shape != (3,) or np.any(hi < lo) or not np.all(np.isfinite(lo + hi)):
        raise ValueError(f"reaching env: start_low={lo.tolist()}, start_high={hi.tolist()}; "
                         "expected finite (3,) bounds with start_low <= start_high")
    h = dt / n_substeps

    def reset(key):
        x0 = jnp.asarray(lo) + (jnp.asarray(hi) - jnp.asarray(lo)) * jax.random.uniform(key, (3,))
        return x0, jnp.zeros((3,))

    def observe(state):
        x, xd = state
        return Obs(x=x, xd=xd, xdd=jnp.zeros_like(x), f_ext=jnp.zeros_like(x))

    def step(state, action: Action):
        x_i, xd_i = state

        def sub(s, _):
            x, xd = s
            f = action.command - action.k @ (x - x_i) - action.kappa_v * (xd - xd_i)
            xd = xd + h * f / mass
            return (x + h * xd, xd), None

        state, _ = jax.lax.scan(sub, state, None, length=n_substeps)
        return state

    return Env(name="reaching", m=3, dt=dt, n_steps=int(round(duration / dt)), reset=reset,
               observe=observe, step=step, bound=10.0)


def sample_starts(env: Env, keys: jax.Array) -> jax.Array:
    """The starts (K, 3) m that `rollout(env, ..., key)` draws for each of `keys` (K,).

    Mirrors the engine's key split (`k_env, k_pol = split(key)`); tests/test_reaching.py
    checks that the two agree.
    """
    return jax.vmap(lambda k: env.reset(jax.random.split(k)[0])[0])(keys)


class ReachParams(NamedTuple):
    """One reaching task as seen by the policy and the cost (a leading K axis batches tasks)."""

    goal: jax.Array  # (3,) m, p_hat
    obstacle: mod.Obstacle  # true geometry (optionally stacked (n_obs, ...)); its `margin` (m)
    # is the clearance the DS keeps; contacts are measured with margin 0
    a: jax.Array  # (3, 3) 1/s, Hurwitz A of the unmodulated DS f = A (x - goal)
    v_max: jax.Array  # () m/s, saturation of |f|
    k: jax.Array  # () N/m, stiffness K = k I towards the reference
    kappa_v: jax.Array  # () N s/m, damping of the velocity error
    gamma: mod.GammaParams  # gamma(p) of the decrease constraint V' <= -gamma, Sec. 1.1


def reach_params(obstacle: mod.Obstacle, goal=GOAL, a=None, v_max=0.5, k=400.0, kappa_v=40.0,
                 gamma=None) -> ReachParams:
    """`ReachParams` from numbers (m, m/s, N/m, N s/m); by default A = -3 I and
    gamma(p) = min(0.02, 0.02 (1 - exp(-|p - goal| / 1 m))).

    With A = -3 I, P = I / 6 and the unmodulated decrease is -V' = v_max |e| / 3 where f is
    saturated, |e|^2 inside (e = x - goal). gamma is kept well below it, so u* acts only where
    the modulation has nearly stopped the flow (behind an obstacle) and within ~2 cm of the goal,
    where gamma ~ 0.02 |e| > |e|^2 makes the reference arrive at ~gamma / |grad V| = 0.06 m/s
    (a larger gamma there makes the reference chatter around the goal by |f'| dt per step).
    """
    a = -3.0 * jnp.eye(3) if a is None else jnp.asarray(a, dtype=float)
    gamma = mod.gamma_params(0.02, 0.02, 1.0) if gamma is None else gamma
    f = lambda v: jnp.asarray(v, dtype=float)  # noqa: E731
    return ReachParams(goal=f(goal), obstacle=obstacle, a=a, v_max=f(v_max), k=f(k),
                       kappa_v=f(kappa_v), gamma=gamma)


class PolicyState(NamedTuple):
    """State carried by `ds_policy` between control steps."""

    x_ref: jax.Array  # (3,) m, reference x_d (reference tracking); set to x at step 0
    p_mat: jax.Array  # (3, 3) P of V = e^T P e, from A^T P + P A = -I


def ds_velocity(params: ReachParams, p_mat: jax.Array, x: jax.Array, t, ds: str = "optimal",
                constraint: str = "blended") -> jax.Array:
    """f'(x, t): (3,) m/s, the (optimal or plain) modulated velocity of the saturated linear DS."""
    e = x - params.goal
    f = params.a @ e
    f = f * jnp.minimum(1.0, params.v_max / jnp.maximum(safe_norm(f), 1e-12))
    if ds == "plain":
        return mod.modulated_velocity(f, params.obstacle, x, t)
    grad_v = 2.0 * p_mat @ e  # grad of V = e^T P e, P symmetric
    fp, _ = mod.optimal_velocity(f, params.obstacle, x, grad_v, params.goal, params.gamma, t,
                                 constraint)
    return fp


def ds_policy(dt: float, ds: str = "optimal", tracking: str = "reference",
              constraint: str = "blended") -> Policy:
    """A `rollout.Policy` over `ReachParams` driving the end-effector with the modulated DS.

    Needs the observed state at every control step (`ds_policy.NEEDS_STATE_FEEDBACK`); see the
    module docstring for the two DS and tracking modes.

    Args:
      dt: s, the env's control period (the reference's RK4 step); pass `env.dt`.
      ds: "optimal" (f' = M f + u*, default) or "plain" (M f).
      tracking: "reference" (integrate x_d along f'(x_d), default) or "feedback" (f'(x)).
      constraint: closed form of u* for ds="optimal", see `saphari_jax.modulation`.

    Returns:
      `Policy`; its actions carry x_d (3,) m, K = k I (3, 3) N/m, the command (3,) N and kappa_v.
    """
    if not dt > 0:
        raise ValueError(f"ds_policy: dt={dt}; allowed: > 0 s (the env's control period)")
    if ds not in DS_MODES:
        raise ValueError(f"ds_policy: ds={ds!r}; allowed: {DS_MODES}")
    if tracking not in TRACKING_MODES:
        raise ValueError(f"ds_policy: tracking={tracking!r}; allowed: {TRACKING_MODES}")
    if constraint not in mod.CONSTRAINTS:
        raise ValueError(f"ds_policy: constraint={constraint!r}; allowed: {mod.CONSTRAINTS}")

    def init(params: ReachParams, key):
        del key
        p_mat = mod.solve_lyapunov(params.a)
        return PolicyState(x_ref=jnp.zeros_like(params.goal), p_mat=p_mat)

    def act(params: ReachParams, pstate: PolicyState, i, obs: Obs):
        t = obs.t
        kmat = params.k * jnp.eye(3)
        field = lambda tt, p: ds_velocity(params, pstate.p_mat, p, tt, ds, constraint)  # noqa: E731
        if tracking == "reference":
            x_ref = jnp.where(i == 0, obs.x, pstate.x_ref)
            h = jnp.asarray(dt, x_ref.dtype)
            nxt = mod.rk4_step(field, t, x_ref, h)
            # feed-forward: the reference's mean velocity over the period, not f'(x_ref): at
            # the goal the RK4 map of the (direction-discontinuous) optimal field has a fixed
            # point where f' != 0, and f' as feed-forward would hold the mass off the goal
            v_ref = (nxt - x_ref) / h
            u = kmat @ (x_ref - obs.x) - params.kappa_v * (obs.xd - v_ref)
        else:
            x_ref = obs.x
            v = field(t, obs.x)
            u = params.kappa_v * (v - obs.xd)
            nxt = x_ref
            kmat = jnp.zeros((3, 3))  # no spring: the env re-evaluates only the damping at its rate
        action = Action(x_d=x_ref, k=kmat, command=u, kappa_v=params.kappa_v)
        return action, pstate._replace(x_ref=nxt)

    return Policy(init=init, act=act)


ds_policy.NEEDS_STATE_FEEDBACK = NEEDS_STATE_FEEDBACK


def true_gamma(obstacle: mod.Obstacle, x: jax.Array, t) -> jax.Array:
    """() min over obstacles of Gamma at x (3,) m and time t (s) on the true surface (margin 0)."""
    bare = obstacle._replace(margin=jnp.zeros_like(obstacle.margin))
    return jnp.min(mod.frames(bare, x, t).gamma)


def reach_cost(w_goal: float = 1.0) -> Cost:
    """Cost over `ReachParams`: q = w_goal |x - goal| per step, phi = w_goal |x_N - goal|, R = 0.

    Metrics per step: ``gamma`` (true-surface Gamma of the end-effector, `true_gamma`;
    < 1 is a penetration) and ``goal_dist`` (m).
    """

    def step(params: ReachParams, obs: Obs, action: Action):
        del action
        dist = safe_norm(obs.x - params.goal)
        return w_goal * dist, {"gamma": true_gamma(params.obstacle, obs.x, obs.t), "goal_dist": dist}

    def terminal(params: ReachParams, obs: Obs):
        return w_goal * safe_norm(obs.x - params.goal)

    return Cost(step=step, terminal=terminal, control_weight=lambda params: jnp.zeros((3, 3)))


def batched_reach(env: Env, policy: Policy, cost: Cost, trace: bool = False):
    """Jitted `f(params, keys)` running K rollouts with K tasks: params `ReachParams` and keys with a
    leading K axis; the same params serve policy and cost (`jax.vmap(rollout)`, the pushing engine)."""

    def one(params, key):
        return rollout(env, policy, cost, params, params, key, trace=trace)

    return jax.jit(jax.vmap(one))


def summarize(res: RolloutResult) -> dict:
    """Per-rollout contact and goal numbers of a batch (host floats).

    Returns:
      dict with ``min_gamma`` (K,) (min over the rollout of the true-surface Gamma; >= 1: no
      contact), ``goal_error`` (K,) m (|x_N - goal|), ``diverged`` (K,) and their worst cases.
    """
    g = np.asarray(res.metrics["gamma"]).min(axis=-1)
    e = np.asarray(res.metrics["goal_dist"])[..., -1]
    return {"min_gamma": g, "goal_error": e, "diverged": np.asarray(res.diverged),
            "worst_min_gamma": float(g.min()), "worst_goal_error": float(e.max()),
            "n_contacts": int(np.sum(g < 1.0))}


def sample_obstacles(key: jax.Array, n: int, radius=(0.12, 0.18), center_low=(-0.08, -0.06, 0.24),
                     center_high=(0.08, 0.06, 0.36), speed: float = 0.0, margin: float = 0.03,
                     rho: float = 1.0) -> mod.Obstacle:
    """n random spheres (leading axis n) on the way from the default start box to the goal.

    With speed > 0 each moves at that speed (m/s) in a random direction of the y-z plane,
    crossing the straight path; its center starts shifted back by 1 s of motion.
    """
    kc, kr, kd = jax.random.split(key, 3)
    lo, hi = jnp.asarray(center_low), jnp.asarray(center_high)
    c = lo + (hi - lo) * jax.random.uniform(kc, (n, 3))
    r = jax.random.uniform(kr, (n,), minval=radius[0], maxval=radius[1])
    ang = jax.random.uniform(kd, (n,), maxval=2 * jnp.pi)
    v = speed * jnp.stack([jnp.zeros(n), jnp.cos(ang), jnp.sin(ang)], axis=-1)
    c = c - 1.0 * v
    return jax.vmap(lambda ci, ri, vi: mod.sphere(ci, ri, rho, margin, vi))(c, r, v)


def validate_tasks(env: Env, params: ReachParams, keys: jax.Array, tol: float = 1e-6) -> None:
    """Host-side checks of a batch (leading K axis on params and keys); raises ValueError.

    * every obstacle is valid (`modulation.validate_obstacle`);
    * A is Hurwitz, v_max, k, kappa_v > 0;
    * no start (`sample_starts`) lies inside an obstacle inflated by its margin at t = 0;
    * no goal lies inside or on an inflated obstacle at any control time (a moving obstacle
      covering the goal makes it unreachable).
    """
    keys = jnp.asarray(keys)
    n = keys.shape[0]
    obst = params.obstacle
    for i in range(n):
        one = jax.tree.map(lambda a: a[i], obst)
        mod.validate_obstacle(one, 3)
        mod.check_hurwitz(np.asarray(params.a)[i])
    for name in ("v_max", "k", "kappa_v"):
        v = np.asarray(getattr(params, name))
        if v.shape != (n,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ValueError(f"ReachParams.{name} must be finite and > 0 with shape ({n},) (got {v.tolist()})")
    starts = sample_starts(env, keys)
    gam = jax.jit(jax.vmap(lambda ob, p, t: jnp.min(mod.frames(ob, p, t).gamma), in_axes=(0, 0, None)))
    g0 = np.asarray(gam(obst, starts, 0.0))
    bad = np.nonzero(g0 < 1.0 - tol)[0]
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"start {np.asarray(starts[i]).tolist()} of task {i} lies inside an obstacle "
                         f"(with its margin): Gamma = {g0[i]:.6g}, allowed Gamma >= 1 "
                         f"({bad.size} of {n} tasks)")
    ts = np.arange(env.n_steps + 1) * env.dt
    gg = np.asarray(jax.jit(jax.vmap(lambda t: gam(obst, params.goal, t)))(jnp.asarray(ts)))  # (T, K)
    bad_t, bad_k = np.nonzero(gg <= 1.0 + tol)
    if bad_k.size:
        i, j = int(bad_k[0]), int(bad_t[0])
        raise ValueError(f"goal {np.asarray(params.goal[i]).tolist()} of task {i} lies inside or on an "
                         f"obstacle (with its margin) at t = {ts[j]:.3g} s: Gamma = {gg[j, i]:.6g}, "
                         "allowed Gamma > 1")
