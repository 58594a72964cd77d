"""The upright box (PushingConfig.box_joint="upright") against the seed's free box.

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
from saphari_jax.native import native_batched_rollout

# MuJoCo C, the seed's demonstration (10 s; the demonstrated motion ends at 4.4 s):
# - box x2 at t = 4.5 s, upright vs free: measured 0.13 mm apart; END_PUSH_TOL.
# - box travel at 10 s: measured 0.380 m vs 0.369 m. After the push both boxes creep under
#   a spring force just below mu m g (MuJoCo's soft friction), the upright one 1.1 cm more
#   over 5.5 s: FINAL_TOL.
# - mean |f_ext| over the contact phase (1-4.5 s): measured within 2 %: FORCE_RTOL.
END_PUSH_TOL = 2e-3  # m
FINAL_TOL = 0.02  # m
FORCE_RTOL = 0.05
# MJX float64 against C on the upright model, 2 s with the box pushed 0.35 m: equal to
# rounding before contact (measured 7e-18 m), then MJX's sphere-box contact (not C's) lets
# them drift as on the free box (test_native: 5 mm): measured 7.3 mm (pusher and box).
PRE_CONTACT_TOL = 1e-9  # m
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
    np.testing.assert_allclose(m.geom_friction[foot, :2], [c.box_friction, c.box_friction * 0.1 / np.sqrt(2)])
    # the box geom meets the pusher but not the table; the foot meets the table only
    collide = lambda a, b: bool(m.geom_contype[a] & m.geom_conaffinity[b] or m.geom_contype[b] & m.geom_conaffinity[a])  # noqa: E731
    assert not collide(box, table) and collide(box, m.geom("pusher").id) and collide(foot, table)
    assert not collide(foot, m.geom("pusher").id)
    np.testing.assert_array_equal(m.body_ipos[m.body("box").id], 0.0)
    assert m.body_mass[m.body("box").id] == c.box_mass
    # the box centre and yaw read the same way for both joints at the start
    d = mujoco.MjData(m)
    centre, yaw = pushing.box_pose(m, d.qpos)
    mf = pushing.mj_model(pushing.PushingConfig())
    centre_f, yaw_f = pushing.box_pose(mf, mujoco.MjData(mf).qpos)
    np.testing.assert_allclose(centre, centre_f, atol=1e-12)
    assert yaw == yaw_f == 0.0


def test_upright_pushes_like_the_free_box_in_c():
    out = {}
    for joint in ("free", "upright"):
        cfg, env, basis, cost, params, w = _nominal(joint)
        res = native_batched_rollout(cfg.physics_config(), basis, cost, trace=True, nthread=1)(
            params, w, jax.random.split(jax.random.key(0), 1))
        out[joint] = (np.asarray(res.trace.obs.x_obj[0]), np.asarray(res.trace.obs.f_ext[0]))
    (bf, ff), (bu, fu) = out["free"], out["upright"]
    i45 = int(round(4.5 / 0.01)) - 1
    assert bf[-1, 1] - bf[0, 1] > 0.3  # the free box was pushed ~0.37 m
    assert abs(bf[i45, 1] - bu[i45, 1]) < END_PUSH_TOL
    assert np.linalg.norm(bf[-1, :2] - bu[-1, :2]) < FINAL_TOL
    contact = slice(100, i45)
    nf, nu = np.linalg.norm(ff[contact], axis=1).mean(), np.linalg.norm(fu[contact], axis=1).mean()
    assert abs(nf - nu) < FORCE_RTOL * nf


@pytest.mark.slow
def test_upright_mjx_matches_c():
    from saphari_jax.cdmp import cdmp_policy
    from saphari_jax.rollout import batched_rollout

    cfg, env, basis, cost, params, w = _nominal("upright", duration=2.0)
    keys = jax.random.split(jax.random.key(0), 1)
    m = batched_rollout(env, cdmp_policy(basis), cost, trace=True)(params, w, keys)
    n = native_batched_rollout(cfg.physics_config(), basis, cost, trace=True, nthread=1)(params, w, keys)
    xm, xn = np.asarray(m.trace.obs.x[0]), np.asarray(n.trace.obs.x[0])
    bm, bn = np.asarray(m.trace.obs.x_obj[0]), np.asarray(n.trace.obs.x_obj[0])
    assert np.abs(xm[:50] - xn[:50]).max() < PRE_CONTACT_TOL
    assert np.abs(xm - xn).max() < MJX_POS_TOL
    assert np.abs(bm - bn).max() < MJX_POS_TOL
    assert bn[-1, 1] - bn[0, 1] > 0.05
