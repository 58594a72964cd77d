"""The native arm backend (saphari_jax/envs/arm/native.py) against its NumPy twin, MJX and the truth.

Oracles: `arm_twins.native_step` (MuJoCo C stepped one physics step at a time from Python,
with the ground-truth contact torques from the constraint forces),
`arm_twins.native_observations_loop` (the observation pass as one MuJoCo evaluation per
control step from Python) and, in a slow test, the MJX arm env on the same "actuators"
controller.
"""

import dataclasses
import json

import jax
import numpy as np
import pytest

import arm_twins
from experiments import push
from saphari_jax.envs import arm
from saphari_jax.engine.native import NativeBackendError, make_native_update
from saphari_jax.envs.arm import native as native_arm
from saphari_jax.envs.arm.native import NativeArm
from test_arm import K_INIT, KAPPA_V, mjx_push_line, native_run, push_line, smooth

CONFIG = arm.ArmConfig(controller="actuators", duration=3.0)
# mujoco.rollout and the Python loop run the same C code on the same model: rounding only
# (measured 0.0 m and 3.6e-15 N m).
ORACLE_TOL = 1e-10
# The batched pass (mujoco.batch on the arm without gravity and gravcomp, NumPy over all
# steps) against one MuJoCo evaluation per step: rounding only (measured 2e-14 N m, 4e-14 N).
LOOP_TOL = 1e-12
# The native f_ext is estimated from T_ext (as a real arm's force estimate); against the
# simulated contact force over the 3 s push: measured 0.13 N max on 100 ms means.
TOL_F_EST = 0.5  # N, 100 ms moving means of the norms
TOL_EST_RMS = 0.05  # T_ext estimate vs ground truth, relative to the rms truth (measured 0.8 %)
# MJX float64 vs MuJoCo C on the same actuator model: identical arithmetic up to summation
# order before contact (measured 4e-14 m); in contact MJX's sphere-box contacts differ from
# C's (see test_arm): measured 1.7 mm (pusher) and 0.7 mm (box) over 1.2 s, 0.77 N m on
# 100 ms means of ||T_ext||.
TOL_FREE = 1e-9  # m, first 0.5 s
TOL_POS = 3e-3  # m, 1.2 s incl. contact
TOL_TAU_SMOOTH = 2.0  # N m, 100 ms means of ||T_ext||


def schedule_ctrl(x_d, k, kappa_v=KAPPA_V):
    return np.stack([arm.impedance_controls(x, k, np.float64(kappa_v), xp=np) for x in x_d])


@pytest.fixture(scope="module")
def oracle():
    return native_run(CONFIG, push_line(CONFIG.n_steps, CONFIG.dt))


@pytest.fixture(scope="module")
def native():
    sim = NativeArm(CONFIG, nthread=2)
    x_d = push_line(CONFIG.n_steps, CONFIG.dt)
    ctrl = np.stack([schedule_ctrl(x_d, K_INIT * np.eye(3)),
                     schedule_ctrl(x_d, np.array([[600.0, 50, 0], [50, 300, 20], [0, 20, 500]]))])
    states, sens = sim.simulate(ctrl)
    return sim, states, sens, sim.observations(states, sens)


def test_native_arm_equals_numpy_loop(oracle, native):
    sim, states, _, obs = native
    assert obs["x"].shape == (2, CONFIG.n_steps + 1, 3) and obs["tau_ext"].shape == (2, CONFIG.n_steps, 7)
    np.testing.assert_allclose(obs["x"][0, 0], sim.x0, atol=1e-12)
    np.testing.assert_allclose(obs["x"][0, 1:], oracle["x"], rtol=0, atol=ORACLE_TOL)
    np.testing.assert_allclose(obs["tau_ext"][0], oracle["tau_est"], rtol=0, atol=ORACLE_TOL)
    np.testing.assert_allclose(obs["x_obj"][0], oracle["qpos"][:, :3], rtol=0, atol=ORACLE_TOL)
    assert obs["x_obj"][0, -1, 1] - obs["x_obj"][0, 0, 1] > 0.1  # the box was pushed
    assert np.abs(obs["x"][1] - obs["x"][0]).max() > 1e-3  # the other stiffness differs


def test_native_arm_pass_equals_per_step_loop(native):
    sim, states, sens, obs = native
    ref = arm_twins.native_observations_loop(sim, states, sens)
    for k, v in ref.items():
        np.testing.assert_allclose(obs[k], v, rtol=0, atol=LOOP_TOL, err_msg=k)
    assert np.abs(ref["tau_ext"]).max() > 1.0  # in contact


def test_native_arm_pass_is_the_same_in_chunks_over_threads(native, monkeypatch):
    _, states, sens, obs = native
    monkeypatch.setattr(native_arm, "CHUNK", 64)
    many = NativeArm(CONFIG, nthread=3)
    other = many.observations(states, sens)
    assert len(many._batches) == 3
    for k, v in obs.items():
        np.testing.assert_array_equal(other[k], v, err_msg=k)


def test_pass_model_refuses_a_model_it_does_not_match():
    m = arm.mj_model(CONFIG, sensors=True)
    m.body_gravcomp[m.body("link3").id] = 0.5  # gravity no longer cancels on the arm's dofs
    with pytest.raises(RuntimeError, match="bias - passive"):
        native_arm.pass_model(CONFIG, m, arm.arm_indices(m))


def test_native_arm_estimates_against_truth(oracle, native):
    *_, obs = native
    tt, te = oracle["tau_true"], obs["tau_ext"][0]
    contact = np.linalg.norm(tt, axis=1) > 0
    assert contact.sum() > 150
    rms = np.sqrt(np.mean(tt[contact] ** 2))
    assert np.sqrt(np.mean((te - tt) ** 2)) < TOL_EST_RMS * rms
    norm = lambda a: np.linalg.norm(a, axis=-1)  # noqa: E731
    assert np.abs(smooth(norm(obs["f_ext"][0])) - smooth(norm(oracle["f"]))).max() < TOL_F_EST


def test_projected_controller_is_refused():
    cfg = push.PushConfig(robot="arm", seeds=(0,), total_rollouts=10, physics={"duration": 1.0})
    env, basis, cost, learner, *_ = push.build(cfg)
    with pytest.raises(NativeBackendError, match="actuators"):
        make_native_update(learner, arm.ArmConfig(duration=1.0), basis, cost)
    with pytest.raises(ValueError, match="controller"):
        push.PushConfig(robot="arm", backend="native", physics={"controller": "projected"}).validate()
    assert push.PushConfig(robot="arm", backend="native").physics_config().controller == "actuators"


def test_native_arm_update_runs_and_matches_shapes():
    cfg = push.PushConfig(robot="arm", backend="native", seeds=(0, 1), total_rollouts=20,
                          physics={"duration": 2.0}, demo_t_start=0.0, demo_t_move=2.0)
    env, basis, cost, learner, states, theta, w = push.build(cfg)
    upd = make_native_update(learner, cfg.physics_config(), basis, cost, batched=True, nthread=2)
    keys = jax.random.split(jax.random.key(0), 2)
    new, info = upd(states, w, keys)
    assert info.diverged.shape == (2, learner.n_new) and not np.any(np.asarray(info.diverged))
    assert np.all(np.isfinite(np.asarray(info.eval_cost)))
    assert np.all(np.asarray(info.metrics["tau_ext"]) > 0)  # it touched the box
    assert np.all(np.asarray(new.n_rollouts) == learner.n_new)


@pytest.mark.slow
def test_native_arm_reproduction_learns(tmp_path):
    """`push --robot arm --backend native`, 2 random seeds x 100 rollouts of 10 s at the paper's xi_x.

    A short run (the default's 1000 rollouts are in benchmarks/results/pushing/push_arm_native):
    the window error and the joint-torque estimate fall and the box is still pushed.
    """
    cfg = push.PushConfig(robot="arm", backend="native", seeds=(0, 1), total_rollouts=100, xi_x=0.01)
    push.run(cfg, str(tmp_path), progress=False)
    m = json.loads((tmp_path / "metrics.json").read_text())
    i, f = m["initial"], m["final"]
    assert np.mean(f["window_speed_err"]) < np.mean(i["window_speed_err"])
    assert np.mean(f["whole_tau_ext_mean"]) < np.mean(i["whole_tau_ext_mean"])
    assert min(i["box_travel"]) > 0.3 and min(f["box_travel"]) > 0.3  # the box is pushed ~0.39 m
    for name in ("learning_curve.png", "ext_torque.png", "traces.csv"):
        assert (tmp_path / name).stat().st_size > 0


@pytest.mark.slow
def test_mjx_actuators_matches_native(oracle):
    """The MJX arm env on the "actuators" controller vs native MuJoCo, batch 1, 1.2 s."""
    config = dataclasses.replace(CONFIG, duration=1.2)
    res = mjx_push_line(config)
    n = config.n_steps
    x, t_est = np.asarray(res.trace.obs.x), np.asarray(res.trace.obs.tau_ext)
    j = int(0.5 / config.dt)
    assert not bool(res.diverged)
    assert np.abs(x[:j] - oracle["x"][:j]).max() < TOL_FREE
    assert np.abs(x - oracle["x"][:n]).max() < TOL_POS
    assert np.linalg.norm(oracle["tau_true"][n - 20:n], axis=1).mean() > 0.3  # in contact
    norm = lambda a: np.linalg.norm(a, axis=1)  # noqa: E731
    assert np.abs(smooth(norm(t_est)) - smooth(norm(oracle["tau_est"][:n]))).max() < TOL_TAU_SMOOTH
    np.testing.assert_allclose(np.asarray(res.trace.obs.x_obj), oracle["qpos"][:n, :3], atol=TOL_POS)
