"""The upright box (PushingConfig.box_joint="upright") against the paper's free box.

The upright box trades tipping for speed: one foot contact with the table instead of four
corner contacts (saphari_jax/envs/pushing.py, `mj_model`). These tests pin what it keeps:
the same push, in MuJoCo C, as the free box up to the end of the demonstration, and the
same physics in MJX as in C.
"""


import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from experiments.push import PushConfig, build
from saphari_jax.cdmp import CDMPParams
from saphari_jax.envs import pushing
from saphari_jax.engine.native import native_batched_rollout

# MuJoCo C, the push's default demonstration (10 s; first contact at 1.68 s, the pusher
# slows below 1 cm/s by 5 s):
# - box x2, upright vs free, up to t = 5 s: measured at most 2.7 mm apart: PUSH_TOL.
# - box at 10 s: measured 10.8 mm apart. After the push both boxes creep under a spring
#   force just below mu m g (MuJoCo's soft friction), the upright one faster: FINAL_TOL.
# - mean |f_ext| over 1.7-5 s: measured 16.68 N vs 16.61 N (0.4 %): FORCE_RTOL.
PUSH_TOL = 5e-3  # m
FINAL_TOL = 0.02  # m
FORCE_RTOL = 0.05
# MJX float64 against C on the upright model, 2 s with the box pushed 0.35 m: equal to
# rounding before contact (measured 7e-18 m), then MJX's sphere-box contact (not C's) lets
# them drift as on the free box (test_native: 5 mm): measured 7.3 mm (pusher and box).
PRE_CONTACT_TOL = 1e-9  # m
# The box settling onto its foot in the first steps differs more (MJX's sphere-plane
# contact; the free box's corners agree to ~1e-6, test_pushing_env): measured 6.7e-6 m at
# 20 ms, 4e-12 m by 0.5 s.
SETTLE_TOL = 2e-5  # m
MJX_POS_TOL = 0.01  # m


def _nominal(box_joint, duration=10.0):
    phys = {"box_joint": box_joint, "duration": duration}
    cfg = PushConfig(seeds=(0,), physics=phys) if duration == 10.0 else PushConfig(
        seeds=(0,), demo_t_start=0.0, demo_t_move=duration, total_rollouts=10, physics=phys)
    env, basis, cost, learner, states, theta, w = build(cfg)
    one = jax.tree.map(lambda a: a[0], theta)
    params = CDMPParams(one.theta_x[None, None], one.theta_p[None, None], jnp.asarray([one.kappa_v]))
    return cfg, env, basis, cost, params, jax.tree.map(lambda a: a[0], w)


def test_upright_model():
    c = pushing.PushingConfig(box_joint="upright")
    m = pushing.mj_model(c)
    names = {m.joint(j).name for j in range(m.njnt)}
    assert {"box_x1", "box_x2", "box_x3", "box_yaw"} <= names and "box" not in names
    assert m.nq == 7 and m.nv == 7  # 3 + 1 box dofs, 3 pusher slides
    foot, box, table = m.geom("box_foot").id, m.geom("box").id, m.geom("table").id
    assert m.geom_condim[foot] == 4
    mu = c.scene_spec.box_friction
    np.testing.assert_allclose(m.geom_friction[foot, :2], [mu, mu * 0.1 / np.sqrt(2)])
    # the box geom meets the pusher but not the table; the foot meets the table only
    collide = lambda a, b: bool(m.geom_contype[a] & m.geom_conaffinity[b] or m.geom_contype[b] & m.geom_conaffinity[a])  # noqa: E731
    assert not collide(box, table) and collide(box, m.geom("pusher").id) and collide(foot, table)
    assert not collide(foot, m.geom("pusher").id)
    np.testing.assert_array_equal(m.body_ipos[m.body("box").id], 0.0)  # the foot is massless
    assert m.body_mass[m.body("box").id] == c.scene_spec.box_mass


@pytest.mark.parametrize("box_joint", ["free", "upright"])
def test_box_pose_reads_mujoco_kinematics(box_joint):
    """box_pose / box_centre_map against MuJoCo's own body position and orientation."""
    m = pushing.mj_model(pushing.PushingConfig(box_joint=box_joint))
    d = mujoco.MjData(m)
    yaw = 0.3
    if box_joint == "upright":
        for j, v in (("box_x1", 0.02), ("box_x2", 0.11), ("box_x3", -0.004), ("box_yaw", yaw)):
            d.qpos[m.jnt_qposadr[m.joint(j).id]] = v
    else:
        a = m.jnt_qposadr[m.joint("box").id]
        d.qpos[a:a + 3] += [0.02, 0.11, -0.004]
        d.qpos[a + 3:a + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    for j in ("pusher_x1", "pusher_x2", "pusher_x3"):  # the pusher's slides must not leak in
        d.qpos[m.jnt_qposadr[m.joint(j).id]] = 0.5
    mujoco.mj_forward(m, d)
    centre, got_yaw = pushing.box_pose(m, d.qpos)
    body = m.body("box").id
    np.testing.assert_allclose(centre, d.xpos[body], atol=1e-12)
    xmat = d.xmat[body].reshape(3, 3)
    assert got_yaw == pytest.approx(np.arctan2(xmat[1, 0], xmat[0, 0]), abs=1e-12) == pytest.approx(yaw)


def test_upright_pushes_like_the_free_box_in_c():
    out = {}
    for joint in ("free", "upright"):
        cfg, env, basis, cost, params, w = _nominal(joint)
        res = native_batched_rollout(cfg.physics_config(), basis, cost, trace=True, nthread=1)(
            params, w, jax.random.split(jax.random.key(0), 1))
        out[joint] = (np.asarray(res.trace.obs.x_obj[0]), np.asarray(res.trace.obs.f_ext[0]))
    (bf, ff), (bu, fu) = out["free"], out["upright"]
    i5 = int(round(5.0 / 0.01))
    assert bf[-1, 1] - bf[0, 1] > 0.3  # the free box was pushed ~0.37 m
    assert np.abs(bf[:i5, 1] - bu[:i5, 1]).max() < PUSH_TOL
    assert np.linalg.norm(bf[-1, :2] - bu[-1, :2]) < FINAL_TOL
    contact = slice(170, i5)
    nf, nu = np.linalg.norm(ff[contact], axis=1).mean(), np.linalg.norm(fu[contact], axis=1).mean()
    assert abs(nf - nu) < FORCE_RTOL * nf


@pytest.mark.slow
def test_upright_mjx_matches_c():
    from saphari_jax.cdmp import cdmp_policy
    from saphari_jax.engine.rollout import batched_rollout

    cfg, env, basis, cost, params, w = _nominal("upright", duration=2.0)
    keys = jax.random.split(jax.random.key(0), 1)
    m = batched_rollout(env, cdmp_policy(basis), cost, trace=True)(params, w, keys)
    n = native_batched_rollout(cfg.physics_config(), basis, cost, trace=True, nthread=1)(params, w, keys)
    xm, xn = np.asarray(m.trace.obs.x[0]), np.asarray(n.trace.obs.x[0])
    bm, bn = np.asarray(m.trace.obs.x_obj[0]), np.asarray(n.trace.obs.x_obj[0])
    assert np.abs(xm[:50] - xn[:50]).max() < PRE_CONTACT_TOL
    assert np.abs(bm[:50] - bn[:50]).max() < SETTLE_TOL  # the box settling on its foot
    assert np.abs(xm - xn).max() < MJX_POS_TOL
    assert np.abs(bm - bn).max() < MJX_POS_TOL
    assert bn[-1, 1] - bn[0, 1] > 0.05
