"""The native CPU backend (saphari_jax/native.py) against the MJX engine, float64."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.push import PushConfig, build

# MJX float64 and MuJoCo C run the same Euler/Newton maths; they differ by rounding and by
# MJX's fixed iteration count against C's early exit, which over 2 s of pushing stays under
# a micrometre in position. Costs add |xdd| and |f_ext| terms (w = 1e3, 8e3) on finite
# differences of velocities, hence the looser relative cost tolerance.
POS_TOL = 1e-5  # m
COST_RTOL = 1e-3

CFG = PushConfig(seeds=(0,), demo_t_start=0.0, demo_t_move=2.0, total_rollouts=10,
                 physics={"duration": 2.0})


@pytest.fixture(scope="module")
def setup():
    env, basis, cost, learner, states, theta, w = build(CFG)
    assert jnp.asarray(0.0).dtype == jnp.float64  # build enabled x64 for the float64 default
    state = jax.tree.map(lambda a: a[0], states)
    w0 = jax.tree.map(lambda a: a[0], w)
    params, _ = learner.ask(jax.random.key(1), state)
    return env, basis, cost, learner, state, params, w0


def test_native_matches_mjx(setup):
    from saphari_jax.native import native_batched_rollout
    from saphari_jax.rollout import batched_rollout
    from saphari_jax.cdmp import cdmp_policy

    env, basis, cost, learner, state, params, w = setup
    params = jax.tree.map(lambda a: a[:3], params)
    keys = jax.random.split(jax.random.key(2), 3)
    mjx_res = batched_rollout(env, cdmp_policy(basis), cost, trace=True)(params, w, keys)
    nat = native_batched_rollout(CFG.physics_config(), basis, cost, trace=True, nthread=2)
    nat_res = nat(params, w, keys)
    assert jax.tree.structure(nat_res) == jax.tree.structure(mjx_res)
    for a, b in zip(jax.tree.leaves(nat_res), jax.tree.leaves(mjx_res)):
        assert a.shape == b.shape and a.dtype == b.dtype
    x_n, x_m = np.asarray(nat_res.trace.obs.x), np.asarray(mjx_res.trace.obs.x)
    assert np.max(np.abs(x_n - x_m)) < POS_TOL
    assert np.max(np.abs(x_m[:, -1, 1] - x_m[:, 0, 1])) > 0.05  # it moved, pushing the box
    assert np.max(np.asarray(mjx_res.metrics["f_ext"])) > 1.0  # in contact
    from saphari_jax.learn import total_cost
    np.testing.assert_allclose(total_cost(nat_res), total_cost(mjx_res), rtol=COST_RTOL)
    assert not np.any(np.asarray(nat_res.diverged))
    # a second call with new data reuses the compiled functions and agrees with itself
    again = nat(params, w, keys)
    np.testing.assert_array_equal(np.asarray(again.q), np.asarray(nat_res.q))


def test_native_update_shapes_match_mjx(setup):
    from saphari_jax.learn import make_update
    from saphari_jax.native import make_native_update

    env, basis, cost, learner, state, params, w = setup
    key = jax.random.key(3)
    want = jax.eval_shape(make_update(learner, env, basis, cost), state, w, key)
    upd = make_native_update(learner, CFG.physics_config(), basis, cost, nthread=2)
    got = upd(state, w, key)
    assert jax.tree.structure(got) == jax.tree.structure(want)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        assert a.shape == b.shape and a.dtype == b.dtype
    assert np.isfinite(float(got[1].eval_cost))
    # S = 2 learners side by side in one mujoco.rollout call
    states2 = jax.tree.map(lambda a: jnp.stack([a, a]), state)
    w2 = jax.tree.map(lambda a: jnp.stack([a, a]), w)
    updb = make_native_update(learner, CFG.physics_config(), basis, cost, batched=True, nthread=2)
    s2, info2 = updb(states2, w2, jax.random.split(key, 2))
    np.testing.assert_allclose(info2.eval_cost[0], got[1].eval_cost, rtol=1e-12)


def test_feedback_policy_is_refused(setup):
    from saphari_jax.native import NativeBackendError, native_batched_rollout
    from saphari_jax.rollout import Action, Policy

    env, basis, cost, learner, state, params, w = setup

    def act(p, ps, i, obs):  # x_d follows the state: a feedback (DS-like) policy
        x_d = obs.x + 0.01
        k = 400.0 * jnp.eye(3)
        return Action(x_d=x_d, k=k, command=k @ (x_d - obs.x), kappa_v=jnp.asarray(40.0)), ps

    pol = Policy(init=lambda p, k: (), act=act)
    nat = native_batched_rollout(CFG.physics_config(), basis, cost, policy=pol, nthread=1)
    with pytest.raises(NativeBackendError, match="MJX backend"):
        nat(jax.tree.map(lambda a: a[:1], params), w, jax.random.split(jax.random.key(0), 1))
