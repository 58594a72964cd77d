"""The modulated-DS reaching policy inside the rollout engine."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saphari_jax import modulation as mod
from saphari_jax.envs import reaching as R
from saphari_jax.engine.rollout import Action, Policy, rollout
from compile_log import compiles

K = 256  # random starts and obstacle poses per batch
# The reference keeps Gamma >= 1 of the obstacle inflated by its 3 cm margin; the mass tracks
# the reference within a few mm, so on the true surface Gamma stays well above 1. Measured
# (seed keys below): worst min Gamma 1.38 static, 1.43 moving; the worst clearance is 3.0 cm.
MIN_GAMMA = 1.2  # true-surface Gamma, i.e. >= ~1.5 cm clearance for the 12-18 cm spheres
CLEARANCE = 0.02  # m, distance from the true sphere surface
# Goal error after 5 s: measured <= 0.25 mm (optimal DS); the bound leaves 4x.
GOAL_ERROR = 1e-3  # m


def _batch(n, speed=0.0, key=1, margin=0.03):
    env = R.make_env()
    obst = R.sample_obstacles(jax.random.key(key), n, speed=speed, margin=margin)
    params = jax.vmap(lambda o: R.reach_params(o))(obst)
    keys = jax.random.split(jax.random.key(key + 100), n)
    return env, obst, params, keys


@pytest.fixture(scope="module")
def runner():
    env = R.make_env()
    return R.batched_reach(env, R.ds_policy(env.dt), R.reach_cost())


def _clearance(obst, res):
    r = np.asarray(obst.radii[:, 0])
    return r * np.sqrt(R.summarize(res)["min_gamma"]) - r  # sphere: Gamma = (|x - c| / r)^2


@pytest.mark.parametrize("speed", [0.0, 0.15], ids=["static", "moving"])
def test_no_penetration_and_goal_reached(runner, speed):
    env, obst, params, keys = _batch(K, speed)
    R.validate_tasks(env, params, keys)
    res = runner(params, keys)
    s = R.summarize(res)
    assert not s["diverged"].any()
    assert s["n_contacts"] == 0
    assert s["worst_min_gamma"] >= MIN_GAMMA, s["worst_min_gamma"]
    assert _clearance(obst, res).min() >= CLEARANCE
    assert s["worst_goal_error"] <= GOAL_ERROR, s["worst_goal_error"]


def test_second_batch_does_not_recompile(runner):
    env, _, params, keys = _batch(K, 0.0)
    jax.block_until_ready(runner(params, keys))
    env, _, params2, keys2 = _batch(K, 0.1, key=7)
    params2 = params2._replace(k=params2.k * 1.5, kappa_v=params2.kappa_v * 1.2)  # gains are data
    with compiles() as c:
        res = jax.block_until_ready(runner(params2, keys2))
    assert c.backend == 0 and not c.logged, c.logged
    assert R.summarize(res)["n_contacts"] == 0


FIXED_START = (-0.5, 0.0, 0.3)  # m, on the x axis through the sphere centers below


@pytest.fixture(scope="module")
def fixed_env():
    return R.make_env(start_low=FIXED_START, start_high=FIXED_START)


@pytest.fixture(scope="module")
def fixed_runner(fixed_env):
    """Default policy from FIXED_START, traced; shared by tests batching 2 tasks (one compile)."""
    return R.batched_reach(fixed_env, R.ds_policy(fixed_env.dt), R.reach_cost(), trace=True)


def _two(obstacles):
    params = jax.vmap(lambda o: R.reach_params(o))(mod.stack(obstacles))
    return params, jax.random.split(jax.random.key(0), len(obstacles))


def test_moving_obstacle_sweeps_across_the_path(fixed_env, fixed_runner):
    """A sphere crossing the straight path while the arm passes: the modulation uses the
    velocity relative to the obstacle. Task 1 is the same sphere 5 m away (free motion)."""
    v = jnp.array([0.0, 0.25, 0.0])  # m/s
    c = jnp.array([0.0, -0.35, 0.3])
    params, keys = _two([mod.sphere(c, 0.15, margin=0.03, velocity=v),
                         mod.sphere(c + 5.0, 0.15, margin=0.03, velocity=v)])
    R.validate_tasks(fixed_env, params, keys)
    res = fixed_runner(params, keys)
    s = R.summarize(res)
    t = np.asarray(res.trace.obs.t[0])
    c_t = np.asarray(c) + t[:, None] * np.asarray(v)
    d_free = np.linalg.norm(np.asarray(res.trace.obs.x[1]) - c_t, axis=1).min()
    assert d_free < 0.15  # without avoidance the arm would pass through the sphere's center region
    assert s["min_gamma"][0] >= MIN_GAMMA
    assert s["goal_error"].max() <= GOAL_ERROR


def test_aligned_start_stops_on_the_saddle_without_penetrating(fixed_env, fixed_runner):
    """Start, sphere center and goal exactly aligned (task 0): grad V is parallel to the normal on
    the axis (the degenerate case of `modulation.optimal_correction`, u* = 0 there), so plain and
    optimal DS both stop at the sphere's front point. Task 1 shifts the sphere by 1 mm: the
    symmetry breaks and the optimal DS slides past faster than the plain one. Gamma stays >= 1
    and nothing turns NaN."""
    c = jnp.array([0.0, 0.0, 0.3])
    params, keys = _two([mod.sphere(c, 0.15, margin=0.03),
                         mod.sphere(c + jnp.array([0.0, 1e-3, 0.0]), 0.15, margin=0.03)])
    plain = R.batched_reach(fixed_env, R.ds_policy(fixed_env.dt, "plain"), R.reach_cost())
    err = {}
    for ds, run in (("optimal", fixed_runner), ("plain", plain)):
        s = R.summarize(run(params, keys))
        assert not s["diverged"].any()
        assert s["worst_min_gamma"] >= MIN_GAMMA
        err[ds] = s["goal_error"]
    # measured: aligned 0.630 m for both (0.45 + 0.18 from the goal); offset: plain 3.2 cm,
    # optimal 1.1 cm after 5 s
    np.testing.assert_allclose([err["plain"][0], err["optimal"][0]], 0.63, atol=0.01)
    assert err["optimal"][1] < 0.5 * err["plain"][1]


@pytest.mark.parametrize("ds,tracking", [("plain", "reference"), ("optimal", "feedback")])
def test_other_modes_keep_out(ds, tracking):
    env, _, params, keys = _batch(64, 0.1)
    res = R.batched_reach(env, R.ds_policy(env.dt, ds, tracking), R.reach_cost())(params, keys)
    s = R.summarize(res)
    assert s["worst_min_gamma"] >= MIN_GAMMA
    assert s["worst_goal_error"] <= 0.05  # plain modulation may still be slowing down past the saddle


def test_sample_starts_matches_the_engine():
    """`sample_starts` mirrors the engine's key split: with a zero command and zero initial
    velocity the first observed position is the start itself."""
    env = R.make_env(duration=0.02)
    _, _, params, keys = _batch(2)
    one = jax.tree.map(lambda a: a[0], params)
    zero = Policy(init=lambda p, k: (), act=lambda p, s, i, o: (
        Action(x_d=o.x, k=jnp.zeros((3, 3)), command=jnp.zeros(3), kappa_v=jnp.zeros(())), s))
    res = jax.jit(jax.vmap(lambda k: rollout(env, zero, R.reach_cost(), one, one, k, trace=True)))(keys)
    x0 = R.sample_starts(env, keys)
    assert not np.allclose(x0[0], x0[1])  # starts really are random
    np.testing.assert_allclose(np.asarray(res.trace.obs.x[:, 0]), np.asarray(x0), rtol=0, atol=1e-7)


def test_start_inside_obstacle_raises():
    env = R.make_env(start_low=(0.0, 0.0, 0.3), start_high=(0.0, 0.0, 0.3))
    params = jax.tree.map(lambda a: a[None], R.reach_params(mod.sphere(jnp.array([0.0, 0.0, 0.3]), 0.1)))
    with pytest.raises(ValueError, match="start .* inside an obstacle"):
        R.validate_tasks(env, params, jax.random.split(jax.random.key(0), 1))


def test_start_inside_margin_raises():
    env = R.make_env(start_low=(0.12, 0.0, 0.3), start_high=(0.12, 0.0, 0.3))
    params = jax.tree.map(lambda a: a[None], R.reach_params(
        mod.sphere(jnp.array([0.0, 0.0, 0.3]), 0.1, margin=0.05)))
    with pytest.raises(ValueError, match="with its margin"):
        R.validate_tasks(env, params, jax.random.split(jax.random.key(0), 1))


def test_goal_inside_obstacle_raises():
    env = R.make_env()
    params = jax.tree.map(lambda a: a[None], R.reach_params(mod.sphere(jnp.array(R.GOAL), 0.1)))
    with pytest.raises(ValueError, match="goal .* inside or on an obstacle"):
        R.validate_tasks(env, params, jax.random.split(jax.random.key(0), 1))


def test_goal_covered_later_by_moving_obstacle_raises():
    env = R.make_env(duration=2.0)
    ob = mod.sphere(jnp.array([0.45, -0.5, 0.3]), 0.1, velocity=jnp.array([0.0, 0.5, 0.0]))
    params = jax.tree.map(lambda a: a[None], R.reach_params(ob))
    with pytest.raises(ValueError, match=r"at t = 0\.8 s"):
        R.validate_tasks(env, params, jax.random.split(jax.random.key(0), 1))


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="ds="):
        R.ds_policy(0.01, ds="nope")
    with pytest.raises(ValueError, match="tracking="):
        R.ds_policy(0.01, tracking="nope")
    with pytest.raises(ValueError, match="start_low"):
        R.make_env(start_low=(1.0, 0.0, 0.0), start_high=(0.0, 0.0, 0.0))
    env = R.make_env()
    params = jax.tree.map(lambda a: a[None], R.reach_params(mod.sphere(jnp.zeros(3), 0.1), a=jnp.eye(3)))
    with pytest.raises(ValueError, match="Hurwitz"):
        R.validate_tasks(env, params, jax.random.split(jax.random.key(0), 1))


def test_needs_state_feedback_flag():
    assert R.NEEDS_STATE_FEEDBACK is True
    assert R.ds_policy.NEEDS_STATE_FEEDBACK is True


def test_without_margin_only_the_tracking_lag_is_left(runner):
    """Margin 0: the reference alone keeps Gamma >= 1, so what remains is the mass's tracking lag.
    Measured worst min Gamma 1.004 (static; 0.3 mm clearance): the lag stays below 1 % of Gamma,
    i.e. < 1 mm for these spheres. (The 3 cm default margin is 30x that.)"""
    env, _, params, keys = _batch(K, 0.0, margin=0.0)
    s = R.summarize(runner(params, keys))  # same shapes as the default batch: no recompile
    assert s["worst_min_gamma"] >= 0.99
