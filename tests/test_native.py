"""The native CPU backend (saphari_jax/native.py) against the MJX engine, float64."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.push import PushConfig, build

# The native backend must equal MuJoCo C driven by the NumPy impedance loop up to rounding
# (the actuators realise the same law; measured 2.5e-14 m over 2 s): ORACLE_TOL.
# MJX float64 against MuJoCo C agrees to rounding until first contact (step ~60) and then
# drifts: MJX's sphere-box / box-plane contacts are not C's (measured 5 mm over 2 s of
# pushing, peak |f_ext| 34 N vs 26 N), so the two backends agree only within MJX_POS_TOL
# and, for the total cost (dominated by velocity error and |f_ext|), MJX_COST_RTOL.
ORACLE_TOL = 1e-10  # m
PRE_CONTACT_TOL = 1e-9  # m, MJX vs native before the pusher reaches the box
MJX_POS_TOL = 0.01  # m
MJX_COST_RTOL = 0.05  # measured 0.2-2.1 % on these three rollouts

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
    from saphari_jax.engine.native import native_batched_rollout
    from saphari_jax.engine.rollout import batched_rollout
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
    assert np.max(np.abs(x_n[:, :50] - x_m[:, :50])) < PRE_CONTACT_TOL
    assert np.max(np.abs(x_n - x_m)) < MJX_POS_TOL
    assert np.max(np.abs(x_m[:, -1, 1] - x_m[:, 0, 1])) > 0.05  # it moved, pushing the box
    assert np.max(np.asarray(mjx_res.metrics["f_ext"])) > 1.0  # in contact
    from saphari_jax.engine.learn import total_cost
    np.testing.assert_allclose(total_cost(nat_res), total_cost(mjx_res), rtol=MJX_COST_RTOL)
    assert not np.any(np.asarray(nat_res.diverged))
    # a second call with new data reuses the compiled functions and agrees with itself
    again = nat(params, w, keys)
    np.testing.assert_array_equal(np.asarray(again.q), np.asarray(nat_res.q))


def test_native_equals_numpy_loop_oracle(setup):
    """MuJoCo C with F = K (x_d - x) - kappa_v xd + m g in NumPy at every physics step."""
    import mujoco
    from saphari_jax.envs import pushing
    from saphari_jax.engine.native import native_batched_rollout

    import dataclasses

    env, basis, cost, learner, state, params, w = setup
    # a converged solver: with the iteration cap hit, C's qfrc_constraint is not exactly the
    # force that accelerated the pusher (M qacc - qfrc_smooth, which the native backend
    # reports); at convergence the two are the same
    pc = dataclasses.replace(CFG.physics_config(), iterations=100, ls_iterations=50, tolerance=1e-14)
    p1 = jax.tree.map(lambda a: a[:1], params)
    res = native_batched_rollout(pc, basis, cost, trace=True, nthread=1)(
        p1, w, jax.random.split(jax.random.key(0), 1))
    m = pushing.mj_model(pc)
    d = mujoco.MjData(m)
    qadr, dadr = pushing.pusher_indices(m)
    x0 = m.body_pos[m.body("pusher").id]
    x_d = np.asarray(basis.h @ p1.theta_x[0, 0])
    k = np.einsum("ij,jab->iab", np.asarray(basis.h), np.asarray(p1.theta_p[0, 0]))
    kv = float(p1.kappa_v[0])
    xs, fs = [], []
    for i in range(pc.n_steps):
        f = np.zeros(3)
        for _ in range(pc.n_substeps):
            x, v = x0 + d.qpos[qadr], d.qvel[dadr]
            d.qfrc_applied[dadr] = k[i] @ (x_d[i] - x) - kv * v + [0, 0, pc.pusher_mass * 9.81]
            mujoco.mj_step(m, d)
            f += d.qfrc_constraint[dadr]
        xs.append(x0 + d.qpos[qadr])
        fs.append(f / pc.n_substeps)
    np.testing.assert_allclose(np.asarray(res.trace.obs.x[0]), np.array(xs), atol=ORACLE_TOL)
    np.testing.assert_allclose(np.asarray(res.trace.obs.f_ext[0]), np.array(fs), atol=1e-5)


def test_native_update_shapes_match_mjx(setup):
    from saphari_jax.engine.learn import make_update
    from saphari_jax.engine.native import make_native_update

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
    from saphari_jax.engine.native import NativeBackendError, native_batched_rollout
    from saphari_jax.engine.rollout import Action, Policy

    env, basis, cost, learner, state, params, w = setup

    def act(p, ps, i, obs):  # x_d follows the state: a feedback (DS-like) policy
        x_d = obs.x + 0.01
        k = 400.0 * jnp.eye(3)
        return Action(x_d=x_d, k=k, command=k @ (x_d - obs.x), kappa_v=jnp.asarray(40.0)), ps

    pol = Policy(init=lambda p, k: (), act=act)
    nat = native_batched_rollout(CFG.physics_config(), basis, cost, policy=pol, nthread=1)
    with pytest.raises(NativeBackendError, match="MJX backend"):
        nat(jax.tree.map(lambda a: a[:1], params), w, jax.random.split(jax.random.key(0), 1))
