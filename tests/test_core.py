"""Basis, CDMP, demonstrations, noise and costs against float64 NumPy."""

import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saphari_jax.basis import canonical_phase, make_basis, phase_to_time
from saphari_jax.cdmp import CDMPParams, cdmp_policy, command, command_eq6, desired_path
from saphari_jax.costs import pushing_cost, pushing_weights, stiffness_eigenvalues
from saphari_jax.cpi2 import cpi2, hyper
from saphari_jax.demos import fit_cdmp, synthetic_demos
from saphari_jax.envs import toy
from saphari_jax.engine.learn import make_update, policy_cost
from saphari_jax.noise import NOISE_MODELS, sample_p
from saphari_jax.engine.rollout import Action, Obs

RTOL = 1e-5  # float32 evaluation of a few exp / sums against float64


def test_basis_matches_numpy():
    b = make_basis(10, 10.0, 0.01, 0.3)
    t = np.arange(1000) * 0.01
    c = np.linspace(0, 10, 10)
    psi = np.exp(-0.5 * (t[:, None] - c) ** 2 / 0.3) / np.sqrt(2 * np.pi * 0.3)
    np.testing.assert_allclose(b.t, t, atol=1e-5)
    np.testing.assert_allclose(b.psi, psi, rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(b.h.sum(axis=1), 1.0, rtol=RTOL)
    nu = canonical_phase(jnp.asarray(t), 2.0, 0.5)
    np.testing.assert_allclose(phase_to_time(nu, 2.0, 0.5), t, atol=1e-5)
    with pytest.raises(ValueError, match="variance"):
        make_basis(10, 10.0, 0.01, -0.3)
    with pytest.raises(ValueError, match="n_basis"):
        make_basis(1, 10.0, 0.01, 0.3)


def test_eq6_differs_from_eq11_unless_stiffness_equal():
    key = jax.random.key(0)
    h = jax.nn.softmax(jax.random.normal(key, (5,)))
    mu = jax.random.normal(jax.random.key(1), (5, 3))
    x, xd = jnp.ones(3) * 0.1, jnp.ones(3) * 0.2
    k_eq = jnp.tile(300.0 * jnp.eye(3), (5, 1, 1))
    k_var = k_eq * jnp.arange(1.0, 6.0)[:, None, None]
    for k, same in ((k_eq, True), (k_var, False)):
        a = command(h @ mu, jnp.tensordot(h, k, 1), 20.0, x, xd)
        b = command_eq6(h, mu, k, 20.0, x, xd)
        assert bool(jnp.allclose(a, b, rtol=1e-4)) == same


def test_policy_follows_eq12_13():
    b = make_basis(6, 1.0, 0.01, 0.02)
    th = CDMPParams(jax.random.normal(jax.random.key(2), (1, 6, 3)),
                    jnp.tile(200.0 * jnp.eye(3), (1, 6, 1, 1)), jnp.asarray(10.0))
    obs = Obs(x=jnp.zeros(3), xd=jnp.ones(3), xdd=jnp.zeros(3), f_ext=jnp.zeros(3))
    a, _ = cdmp_policy(b).act(th, (), 37, obs)
    h = np.asarray(b.h[37], np.float64)
    xd = h @ np.asarray(th.theta_x[0], np.float64)
    np.testing.assert_allclose(a.x_d, xd, rtol=1e-5)
    np.testing.assert_allclose(a.command, 200.0 * xd - 10.0, rtol=1e-5, atol=1e-4)


def test_fit_single_demo_and_variability():
    b = make_basis(10, 10.0, 0.01, 0.3)
    x0, xg = jnp.array([-0.5459, -0.0144, 0.0501]), jnp.array([-0.5087, 0.4232, 0.0501])
    demo = synthetic_demos(jax.random.key(3), b.t, x0, xg, n_demos=1)
    th = fit_cdmp(demo, b)
    x_d, _ = desired_path(b, th)
    assert float(jnp.max(jnp.abs(x_d - demo[0]))) < 0.02  # 10 broad Gaussians smooth a 4.5 s reach
    np.testing.assert_allclose(th.theta_p, np.tile(400.0 * np.eye(3), (10, 1, 1)))
    # several demos: stiffness in [300, 500], stiffer across the direction that varies least
    demos = synthetic_demos(jax.random.key(4), b.t, x0, xg, n_demos=8, lateral_std=0.01)
    th8 = fit_cdmp(demos, b, kappa_range=(300.0, 500.0))
    lam = np.linalg.eigvalsh(np.asarray(th8.theta_p, np.float64))
    assert lam.min() >= 300.0 - 1e-3 and lam.max() <= 500.0 + 1e-3
    with pytest.raises(ValueError, match="NaN"):
        fit_cdmp(demo.at[0, 5, 1].set(jnp.nan), b)
    with pytest.raises(ValueError, match="shape"):
        fit_cdmp(demo[:, :500], b)


def test_short_demos_keep_their_length():
    """Shorter than the 51-sample tremor kernel (0.3 s at 100 Hz) used to fail to broadcast."""
    x0, xg = jnp.zeros(3), jnp.array([0.0, 0.1, 0.0])
    for n in (5, 30, 51, 80):
        t = jnp.arange(n) * 0.01
        d = synthetic_demos(jax.random.key(0), t, x0, xg, n_demos=2, t_start=0.0, t_move=n * 0.01)
        assert d.shape == (2, n, 3) and bool(jnp.all(jnp.isfinite(d)))


@pytest.mark.parametrize("model", NOISE_MODELS)
def test_noise_models(model):
    theta_p = jnp.tile(400.0 * jnp.eye(3), (10, 1, 1))
    std = jnp.full((10,), 8.0)
    eps = jax.jit(lambda k: sample_p(k, theta_p, std, model, 1))(jax.random.key(5))
    eps_many = jax.vmap(lambda k: sample_p(k, theta_p, std, model, 1))(jax.random.split(jax.random.key(6), 4000))
    np.testing.assert_array_equal(eps, jnp.swapaxes(eps, -1, -2))
    diag = np.asarray(eps_many[..., 0, 0]).ravel()
    np.testing.assert_allclose(diag.std(), 8.0, rtol=0.05)  # std of the diagonal = 2 % of 400
    lam = np.linalg.eigvalsh(np.asarray(theta_p + eps_many))
    assert lam.min() >= 0.0
    if model == "psd":
        assert np.linalg.eigvalsh(np.asarray(eps_many)).min() >= -1e-4
        np.testing.assert_allclose(diag.mean(), 8.0 * np.sqrt(1.5), rtol=0.05)  # raises only
    else:
        assert abs(diag.mean()) < 0.5  # zero mean: can lower stiffness


def test_pushing_costs_match_numpy():
    w = pushing_weights(x_goal=(-0.5087, 0.4232, 0.0501), t_window=(0.5, 4.876))
    k = jnp.array([[400.0, 30.0, 0.0], [30.0, 500.0, 10.0], [0.0, 10.0, 300.0]])
    obs = Obs(x=jnp.array([-0.53, 0.1, 0.05]), xd=jnp.array([0.01, 0.07, 0.0]),
              xdd=jnp.array([0.0, 0.5, 0.1]), f_ext=jnp.array([0.2, -6.0, 0.0]), t=jnp.asarray(2.0))
    act = Action(x_d=jnp.zeros(3), k=k, command=jnp.zeros(3), kappa_v=jnp.asarray(40.0))
    q, met = pushing_cost().step(w, obs, act)
    xd, xdd, f = (np.asarray(a, np.float64) for a in (obs.xd, obs.xdd, obs.f_ext))
    ref = (1e3 * np.linalg.norm(xdd) + 5 * np.trace(np.asarray(k, np.float64))
           + 8e3 * np.linalg.norm(f) + 7e5 * np.linalg.norm(np.array([0, 0.1, 0]) - xd))  # Eq. (22)
    np.testing.assert_allclose(q, ref, rtol=RTOL)
    np.testing.assert_allclose(jnp.sum(met["k_eig"]), np.trace(np.asarray(k)), rtol=RTOL)
    np.testing.assert_allclose(stiffness_eigenvalues(k), np.linalg.eigvalsh(np.asarray(k, np.float64)), rtol=RTOL)
    for t in (0.4, 5.0):  # outside the planned movement [0.5, 4.876] s: target velocity 0
        _, met2 = pushing_cost().step(w, obs._replace(t=jnp.asarray(t)), act)
        np.testing.assert_allclose(met2["vel_err"], np.linalg.norm(xd), rtol=RTOL)
        assert float(met2["in_window"]) == 0.0 and float(met2["window_speed_err"]) == 0.0
    np.testing.assert_allclose(met["window_speed_err"], abs(0.07 - 0.1), rtol=RTOL)
    by_state = pushing_weights(x_goal=(-0.5087, 0.4232, 0.0501), target="short_of_goal")
    _, met3 = pushing_cost().step(by_state, obs, act)  # short of the goal: target 0.1 m/s in x2
    np.testing.assert_allclose(met3["vel_err"], met["vel_err"], rtol=RTOL)
    past = obs._replace(x=jnp.array([-0.51, 0.43, 0.05]))
    _, met2 = pushing_cost().step(by_state, past, act)  # past the goal: target velocity 0
    np.testing.assert_allclose(met2["vel_err"], np.linalg.norm(xd), rtol=RTOL)
    phi = pushing_cost().terminal(w, obs)
    ref_phi = 5e4 * np.linalg.norm(xd) + 5e5 * np.linalg.norm(np.array([-0.5087, 0.4232, 0.0501]) - np.asarray(obs.x, np.float64))
    np.testing.assert_allclose(phi, ref_phi, rtol=RTOL)  # Eq. (23)


def test_toy_task_learns_fast():
    """C-PI2 cuts the via-point task's cost by at least 5x in 40 updates (seconds on CPU)."""
    env, b = toy.make_env(), make_basis(10, 2.0, 0.01, 0.02)
    demo = synthetic_demos(jax.random.key(0), b.t, jnp.array(toy.X_START), jnp.array(toy.X_GOAL),
                           t_start=0.1, t_move=1.6, lateral_std=0.0, tremor_std=0.0)
    theta = fit_cdmp(demo, b, kappa_init=200.0, kappa_v=20.0)
    learner = cpi2(b, 10, 5)
    w, cost = toy.toy_weights(), toy.toy_cost()
    state = learner.init(theta, hyper(xi_x=0.05, p_factor=0.05, decay=0.98))
    upd = jax.jit(make_update(learner, env, b, cost))
    c0, _ = policy_cost(env, b, cost, theta, w, jax.random.key(1))
    t0 = time.perf_counter()
    for k in jax.random.split(jax.random.key(2), 40):
        state, info = upd(state, w, k)
    c1 = float(info.eval_cost)
    assert c1 < float(c0) / 5.0, (float(c0), c1)
    assert time.perf_counter() - t0 < 60.0


def test_diverging_rollouts_are_counted_and_ignored():
    """An exploding rollout is flagged, gets cost inf, weight 0, and theta stays finite."""
    from saphari_jax.engine.rollout import batched_rollout

    env, b = toy.make_env(), make_basis(10, 2.0, 0.01, 0.02)
    theta = CDMPParams(jnp.zeros((10, 2)) + jnp.array(toy.X_GOAL), jnp.tile(100.0 * jnp.eye(2), (10, 1, 1)),
                       jnp.asarray(5.0))
    learner = cpi2(b, 6, 0)
    state = learner.init(theta)
    params, state = learner.ask(jax.random.key(0), state)
    # stiffness 1e8 N/m on a 1 kg mass at 5 ms: semi-implicit Euler is unstable (w h >> 2)
    params = params._replace(theta_p=params.theta_p.at[2].set(1e8 * jnp.eye(2)))
    res = batched_rollout(env, cdmp_policy(b), toy.toy_cost())(params, toy.toy_weights(),
                                                               jax.random.split(jax.random.key(1), 6))
    assert res.diverged.tolist() == [False, False, True, False, False, False]
    assert not np.isfinite(float(res.phi[2]))
    new, info = learner.tell(state, params, res.q, res.ctrl, res.phi)
    assert int(info.n_bad) == 1 and float(jnp.max(info.prob[2])) == 0.0
    assert bool(jnp.all(jnp.isfinite(new.theta.theta_p))) and bool(jnp.all(jnp.isfinite(new.theta.theta_x)))


def test_pushing_cost_ext_source():
    """||T_ext|| of eq. (22): joint torques where observed (the arm), else the contact force."""
    from typing import Any, NamedTuple

    class TorqueObs(NamedTuple):
        x: Any
        xd: Any
        xdd: Any
        f_ext: Any
        t: Any = None
        tau_ext: Any = None

    w = pushing_weights(x_goal=(0.0, 1.0, 0.0), w_acc=0.0, w_gain=0.0, w_vel=0.0, w_ext=1.0)
    z = jnp.zeros(3)
    act = Action(x_d=z, k=jnp.zeros((3, 3)), command=z, kappa_v=jnp.asarray(0.0))
    obs = TorqueObs(x=z, xd=z, xdd=z, f_ext=jnp.array([3.0, 4.0, 0.0]), t=jnp.asarray(1.0),
                    tau_ext=jnp.full(7, 2.0))
    q_auto, met = pushing_cost().step(w, obs, act)
    np.testing.assert_allclose(q_auto, np.sqrt(28.0), rtol=RTOL)  # torque norm
    np.testing.assert_allclose(met["f_ext"], 5.0, rtol=RTOL)  # force kept for plots
    q_force, _ = pushing_cost("force").step(w, obs, act)
    np.testing.assert_allclose(q_force, 5.0, rtol=RTOL)
    plain = Obs(x=z, xd=z, xdd=z, f_ext=obs.f_ext, t=jnp.asarray(1.0))
    with pytest.raises(ValueError, match="tau_ext"):
        pushing_cost("torque").step(w, plain, act)
    with pytest.raises(ValueError, match="ext_source"):
        pushing_cost("joint")
