"""MuJoCo Warp under the engine, on Warp's CPU device: against MuJoCo C and against MJX (JAX).

The same open-loop schedules run in MuJoCo C float64 (`engine="native"`), in MuJoCo Warp
float32 (`engine="warp"`) and in the MJX env (float64); a whole C-PI2 update runs on Warp
and on MuJoCo C with the same keys. Skipped where the `[warp]` extra is not installed.
"""

import dataclasses

import jax
import numpy as np
import pytest

pytest.importorskip("warp")
pytest.importorskip("mujoco_warp")

from experiments import push  # noqa: E402
from saphari_jax.engine.learn import policy_cost  # noqa: E402
from saphari_jax.engine.native import make_native_eval, make_native_update  # noqa: E402

pytestmark = pytest.mark.slow

# 1.5 s scene, a 1.2 s reach: the pusher meets the box early and pushes it for most of the rollout
CFG = push.PushConfig(seeds=(0, 1), physics={"duration": 1.5}, demo_t_start=0.1, demo_t_move=1.2, total_rollouts=10,
                      ablation=False, backend="native")
# Before contact Warp (float32) and MuJoCo C (float64) agree to float32 rounding (measured 1e-9 m). At the
# contact both solvers stop at their 4 Newton iterations, a little apart, and the trajectories part by
# about a millimetre (measured 0.7 mm pusher, 1.5 mm box over this scene; 0.5 mm for the box after 10 s):
# the same 1 cm scale the GPU runs check before learning (`push.BOX_TOL`), with margin.
FREE_TOL = 1e-6  # m, before the first contact
CONTACT_TOL = 5e-3  # m, after it
FORCE_RTOL = 0.1  # mean |f_ext| over the rollout
COST_RTOL = 0.02  # the total cost of eq. (15)


def contact_onset(r) -> int:
    """The first control step with a contact force on the pusher (all rollouts)."""
    f = np.abs(np.asarray(r.trace.obs.f_ext)).max(axis=(0, 2))
    return int(np.argmax(f > 1e-6))


@pytest.fixture(scope="module")
def built():
    cfg = CFG.validate()
    env, basis, cost, learner, states, theta, w = push.build(cfg)
    pc = cfg.physics_config()
    nat = make_native_eval(pc, basis, cost)
    warp = make_native_eval(dataclasses.replace(pc, precision="float32"), basis, cost, engine="warp")
    return dict(cfg=cfg, env=env, basis=basis, cost=cost, learner=learner, states=states, theta=theta, w=w,
                pc=pc, nat=nat(theta, w), warp=warp(theta, w), warp_sim=warp.sim)


def test_warp_runs_on_cpu(built):
    assert built["warp_sim"].stepper.device == "cpu"
    assert not built["warp_sim"].stepper.graph_used  # CUDA graphs only on a GPU


def test_warp_matches_mujoco_c(built):
    (c_n, r_n), (c_w, r_w) = built["nat"], built["warp"]
    travel = np.abs(np.asarray(r_n.trace.obs.x_obj[:, -1, 1]) - np.asarray(r_n.trace.obs.x_obj[:, 0, 1]))
    assert np.all(travel > 0.01), travel  # the box was pushed: contact is part of the comparison
    i = contact_onset(r_n)
    assert 10 < i < 100, i
    for k in ("x", "x_obj"):
        d = np.abs(np.asarray(getattr(r_n.trace.obs, k)) - np.asarray(getattr(r_w.trace.obs, k)))
        assert d[:, :i].max() < FREE_TOL, (k, d[:, :i].max())
        assert d.max() < CONTACT_TOL, (k, d.max())
    f_n, f_w = (np.abs(np.asarray(r.trace.obs.f_ext)).mean() for r in (r_n, r_w))
    assert f_n > 0.3  # a real contact force (peak about 11 N)
    assert abs(f_w - f_n) < FORCE_RTOL * f_n, (f_w, f_n)
    np.testing.assert_allclose(np.asarray(c_w), np.asarray(c_n), rtol=COST_RTOL)


def test_warp_matches_mjx(built):
    """The JAX implementation (MJX, float64, impedance re-evaluated in JAX) and Warp run the same physics."""
    env, basis, cost = built["env"], built["basis"], built["cost"]
    _, r_j = jax.jit(jax.vmap(lambda th, cp: policy_cost(env, basis, cost, th, cp, jax.random.key(0), trace=True)))(
        built["theta"], built["w"])
    _, r_w = built["warp"]
    d = np.abs(np.asarray(r_j.trace.obs.x_obj) - np.asarray(r_w.trace.obs.x_obj))
    i = contact_onset(r_w)
    assert d[:, :i].max() < FREE_TOL and d.max() < CONTACT_TOL, (d[:, :i].max(), d.max())


def test_warp_update_matches_native(built):
    """Two whole C-PI2 updates (ask, 5 + 1 rollouts per learner, tell) with the same keys on both engines."""
    learner, basis, cost, pc = built["learner"], built["basis"], built["cost"], built["pc"]
    nat = make_native_update(learner, pc, basis, cost, batched=True)
    warp = make_native_update(learner, dataclasses.replace(pc, precision="float32"), basis, cost, batched=True,
                              engine="warp")
    s_n = s_w = built["states"]
    for n in range(2):  # the first fills the reuse buffer, the second moves theta
        keys = jax.random.split(jax.random.key(3 + n), 2)
        s_n, i_n = nat(s_n, built["w"], keys)
        s_w, i_w = warp(s_w, built["w"], keys)
        np.testing.assert_allclose(np.asarray(i_w.eval_cost), np.asarray(i_n.eval_cost), rtol=COST_RTOL)
        np.testing.assert_allclose(np.asarray(i_w.cpi2.cost), np.asarray(i_n.cpi2.cost), rtol=COST_RTOL)
    # the attractors move by centimetres (xi_x 0.04 m) in the same direction: the rollouts' costs differ by
    # under 2 %, which shifts eq. (17)'s weights a little
    x0 = np.asarray(built["states"].theta.theta_x).reshape(2, -1)
    d_n = np.asarray(s_n.theta.theta_x).reshape(2, -1) - x0
    d_w = np.asarray(s_w.theta.theta_x).reshape(2, -1) - x0
    assert np.abs(d_n).max() > 1e-3
    cos = np.sum(d_n * d_w, axis=1) / (np.linalg.norm(d_n, axis=1) * np.linalg.norm(d_w, axis=1))
    assert np.all(cos > 0.8), cos  # measured 0.998 and 0.874


def test_buffers_grow_instead_of_dropping_contacts(built):
    """Buffers too small for the box's contacts: the batch reruns with larger ones, same result."""
    from saphari_jax.engine.warp import WarpStepper

    sim = built["warp_sim"]
    small = WarpStepper(sim.model, sim.n_sub, nconmax=4, njmax=12, device="cpu")
    ctrl = np.zeros((1, 150, sim.model.nu), np.float32)  # the pusher falls onto the table: several contacts
    ctrl[..., :3] = 0.0
    rec = small.records(small.run(ctrl))
    ref = sim.stepper.records(sim.stepper.run(ctrl))
    assert small.nconmax > 4 and small.njmax > 12
    np.testing.assert_allclose(np.asarray(rec.qpos), np.asarray(ref.qpos), atol=FREE_TOL)


def test_arm_in_warp_matches_mujoco_c():
    """The 7-DoF arm's actuator model in MuJoCo Warp against MuJoCo C, observations as the native arm
    defines them (site sensors, model-based joint torques): before contact float32 rounding, after it the
    1 cm scale of the physics check (measured 4 mm for the box in this fast 0.8 s push)."""
    cfg = push.PushConfig(seeds=(0,), robot="arm", backend="native", physics={"duration": 1.0}, demo_t_start=0.1,
                          demo_t_move=0.8, total_rollouts=10, ablation=False).validate()
    _, basis, cost, _, _, theta, w = push.build(cfg)
    pc = cfg.physics_config()
    c_n, r_n = make_native_eval(pc, basis, cost)(theta, w)
    c_w, r_w = make_native_eval(dataclasses.replace(pc, precision="float32"), basis, cost, engine="warp")(theta, w)
    box = np.asarray(r_n.trace.obs.x_obj)
    i = int(np.argmax(np.abs(box - box[:, :1]).max(axis=(0, 2)) > 1e-6))  # the box starts to move (the arm's
    assert 10 < i < 90, i  # f_ext is a joint-torque estimate, never exactly zero)
    for k, tol in (("x", FREE_TOL), ("x_obj", FREE_TOL), ("tau_ext", 1e-4)):
        d = np.abs(np.asarray(getattr(r_n.trace.obs, k)) - np.asarray(getattr(r_w.trace.obs, k)))
        assert d[:, :i].max() < tol, (k, d[:, :i].max())
    d = np.abs(np.asarray(r_n.trace.obs.x_obj) - np.asarray(r_w.trace.obs.x_obj)).max()
    assert 1e-3 < np.abs(np.asarray(r_n.trace.obs.x_obj[0, -1] - r_n.trace.obs.x_obj[0, 0])).max()  # pushed
    assert d < 2 * CONTACT_TOL, d
    np.testing.assert_allclose(np.asarray(c_w), np.asarray(c_n), rtol=COST_RTOL)
