"""The pushing scene (envs/scene.py): model constants, no bypass, and the cost it makes mean what it says."""

import mujoco
import numpy as np
import pytest

from saphari_jax.costs import planned_window
from saphari_jax.envs import arm, pushing, scene

G = 9.81  # m/s^2


@pytest.mark.parametrize("name", sorted(scene.SCENES))
@pytest.mark.parametrize("box_joint", ["free", "upright"])
def test_masses_and_derived_constants(name, box_joint):
    """Masses as the scene says, and MuJoCo's derived constants consistent with them."""
    c = pushing.PushingConfig(scene=name, box_joint=box_joint)
    m = pushing.mj_model(c)
    sc = scene.SCENES[name]
    assert m.body_mass[m.body("box").id] == pytest.approx(sc.box_mass)
    assert m.body_mass[m.body("pusher").id] == pytest.approx(c.pusher_mass)
    half = np.asarray(sc.box_half)
    inertia = sc.box_mass / 3.0 * (half[[1, 0, 0]] ** 2 + half[[2, 2, 1]] ** 2)  # solid box
    np.testing.assert_allclose(m.body_inertia[m.body("box").id], inertia, rtol=1e-12)
    ref = pushing.mj_model(c)
    mujoco.mj_setConst(ref, mujoco.MjData(ref))
    for field in ("body_invweight0", "dof_invweight0", "body_subtreemass"):
        np.testing.assert_allclose(getattr(m, field), getattr(ref, field), rtol=1e-12, err_msg=field)


def test_arm_scene_is_the_same_box():
    a, p = arm.mj_model(arm.ArmConfig()), pushing.mj_model(pushing.PushingConfig())
    for f in ("geom_size", "geom_friction"):
        np.testing.assert_allclose(getattr(a, f)[a.geom("box").id], getattr(p, f)[p.geom("box").id])
    assert a.body_mass[a.body("box").id] == p.body_mass[p.body("box").id]
    np.testing.assert_allclose(a.key_qpos[a.key("start").id, :3], p.body_pos[p.body("box").id], atol=1e-12)


def test_box_starts_at_rest():
    """The box starts at its resting height: it moves less than 0.05 mm in 0.5 s untouched."""
    m = pushing.mj_model(pushing.PushingConfig())
    d = mujoco.MjData(m)
    qa, da = pushing.pusher_indices(m)
    b0 = pushing.box_pose(m, d.qpos)[0]
    for _ in range(250):
        d.qfrc_applied[da] = [0.0, 0.0, G]  # the pusher's gravity compensation
        mujoco.mj_step(m, d)
    assert np.linalg.norm(pushing.box_pose(m, d.qpos)[0] - b0) < 5e-5


def _drive(m, path, k=400.0, kv=40.0, sub=5):
    """MuJoCo C: the pusher under impedance along path (n, 3); returns pusher x, box centre (n, 3)."""
    d = mujoco.MjData(m)
    qa, da = pushing.pusher_indices(m)
    x0 = m.body_pos[m.body("pusher").id].copy()
    xs, bs = [], []
    for xd in path:
        for _ in range(sub):
            x, v = x0 + d.qpos[qa], d.qvel[da]
            d.qfrc_applied[da] = k * (xd - x) - kv * v + np.array([0.0, 0.0, G])
            mujoco.mj_step(m, d)
        xs.append(x0 + d.qpos[qa])
        bs.append(pushing.box_pose(m, d.qpos)[0])
    return np.array(xs), np.array(bs)


@pytest.mark.parametrize("detour", [(0.15, 0.0), (-0.15, 0.0), (0.0, 0.12), (0.0, -0.12)])
def test_no_way_past_the_box(detour):
    """A pusher steered 15 cm aside, 12 cm up or 12 cm down (into the table) still meets the box
    and pushes it."""
    m = pushing.mj_model(pushing.PushingConfig())
    n = 600  # 6 s
    s = np.clip((np.arange(n) * 0.01 - 0.5) / 4.5, 0, 1)
    bump = np.sin(np.pi * s)  # out and back
    path = pushing.X_START + s[:, None] * (pushing.X_GOAL - pushing.X_START)
    path[:, 0] += detour[0] * bump
    path[:, 2] += detour[1] * bump
    x, box = _drive(m, path)
    travel = box[-1] - box[0]
    assert travel[1] > 0.3  # m, the box went ahead of the pusher
    assert np.all(x[:, 1] < box[:, 1] - 0.05)  # the pusher never got level with the box centre


def test_cost_means_what_it_says():
    """On the edge scene, under eqs. (22)-(24): the velocity term is the largest running term
    on the demonstrations, and a 0.1 m/s ramp costs less than the demonstrations and faster ramps."""
    from benchmarks import probe_scene
    from experiments import push

    rows = probe_scene.score(push.PushConfig(backend="native"), {"scene": "edge"})
    demos = [r for n, r in rows.items() if n.startswith("demo_")]
    for r in demos:
        assert r["vel"] > max(r["acc"], r["gain"], r["ext"])
    ramp = rows["ramp_0.1"]["total"]
    assert ramp < min(r["total"] for r in demos)
    assert ramp < min(rows[f"ramp_{v:g}"]["total"] for v in probe_scene.RAMPS if v > 0.1)
    assert all(r["box_travel"] > 0.35 for r in rows.values())  # every candidate pushes the box


def test_planned_window():
    """Eq. (24)'s window: 0.4376 m along x2 at 0.1 m/s from 0.5 s (float64 by hand)."""
    t_on, t_off = planned_window(pushing.X_START, pushing.X_GOAL, (0.0, 0.1, 0.0), 0.5)
    assert t_on == 0.5
    assert t_off == pytest.approx(0.5 + (0.4232 - -0.0144) / 0.1, abs=1e-12)
    assert planned_window(pushing.X_START, pushing.X_GOAL, (0.0, 0.0, 0.0), 0.5) == (0.5, 0.5)
