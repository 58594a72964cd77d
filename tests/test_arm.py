"""7-DoF arm pushing env: DH kinematics, MJX vs native MuJoCo, tracking, T_ext, errors.

MJX on this CPU runs the arm at ~100-200 env-steps/s (benchmarks/probe_arm.py), so the
MJX oracle is one batch-1 rollout of 1.2 s through the engine; everything else runs in
native MuJoCo through `arm_twins.native_step`, the NumPy twin of the env's jnp controller.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import arm_twins
from saphari_jax.envs import arm
from saphari_jax.engine.rollout import Action, Cost, Policy, rollout

jax.config.update("jax_cpu_enable_async_dispatch", False)  # a first batched CPU compile once hung on a futex with async dispatch

K_INIT = 400.0  # N/m, the paper's initial isotropic stiffness
KAPPA_V = 40.0  # N s/m
V_PUSH = 0.1  # m/s
T_ORACLE = 1.2  # s compared against native MuJoCo (contact starts at ~0.6 s)
T_FREE = 0.5  # s, contact-free part of the oracle run
# Before contact MJX float64 and C MuJoCo run the same arithmetic up to summation order
# (measured 6e-16 m at 0.5 s).
TOL_FREE = 1e-9  # m
# In contact the box rocks and the pusher chatters, which amplifies round-off: measured
# 0.6 mm (pusher) and 0.6 mm (box) over 1.2 s; 3 mm bounds it.
TOL_POS = 3e-3  # m
# Contact forces chatter step to step (instantaneous differences up to ~12 N between MJX
# and C on a ~17 N push), so forces and torques are compared as 100 ms moving means of
# their norms: measured max 0.9 N and 0.63 N m.
TOL_F_SMOOTH = 3.0  # N
TOL_TAU_SMOOTH = 2.0  # N m
# T_ext estimate vs ground truth: the finite-difference qdd uses M at the end of the
# control period where the physics used M at every substep; under contact chatter that
# leaves single-step spikes. Measured over the 3 s native push (rms T_ext 5.0 N m,
# mean ||T_ext|| 13.6 N m): rms error 0.040 N m (0.8 %), max 0.32 N m, 100 ms means
# within 0.09 N m; MJX's own estimate within 0.04 N m (100 ms means) over 1.2 s. Over a
# 7 s push the single-step max reached 2.1 N m (rms 2.5 %).
TOL_EST_RMS = 0.05  # relative to the rms ground truth
TOL_EST_SMOOTH = 0.5  # N m, 100 ms moving means, every joint
# Tracking with no box: F = K (x_d - x) - kappa_v xdot damps the absolute velocity, so
# along a min-jerk reach the pusher lags x_d by about kappa_v v / K (1.8 cm at the
# 0.18 m/s peak); measured max 1.74 cm along the path, 0.8 mm across it, 1e-5 m at rest.
TOL_TRACK = 0.025  # m, max |x - x_d| during the reach
TOL_TRACK_CROSS = 2e-3  # m, max distance from the straight demonstrated path
TOL_TRACK_FINAL = 1e-3  # m, |x - x_goal| 1 s after the reach ends
TOL_ORIENT = 0.02  # rad, tool orientation error during the reach


def min_jerk(t, t0=0.5, t_move=4.5):
    """(n, 3) m: min-jerk reach from X_START to X_GOAL (the demonstration's shape)."""
    s = np.clip((np.asarray(t) - t0) / t_move, 0.0, 1.0)
    s = 10 * s**3 - 15 * s**4 + 6 * s**5
    return arm.X_START + s[:, None] * (arm.X_GOAL - arm.X_START)


def push_line(n, dt):
    """(n, 3) m: x_d at steps 1..n, 0.1 m/s along +x2 from X_START."""
    xd = np.tile(arm.X_START, (n, 1))
    xd[:, 1] += V_PUSH * dt * np.arange(1, n + 1)
    return xd


def native_run(config, x_d):
    """Native MuJoCo rollout under `arm_twins.native_step`; per-step arrays."""
    m = arm.mj_model(config)
    ix = arm.arm_indices(m)
    d = arm.native_data(m)
    k = K_INIT * np.eye(3)
    out = {n: [] for n in ("x", "f", "tau_est", "tau_true", "qpos", "rot_err")}
    for xd in x_d:
        f, te, tt = arm_twins.native_step(m, d, xd, k, KAPPA_V, config, ix)
        x, _ = arm_twins.native_observe(m, d, ix)
        r = d.site_xmat[ix.site].reshape(3, 3)
        for n, v in zip(out, (x, f, te, tt, d.qpos.copy(), np.linalg.norm(arm.rot_error(r, arm.R_DES)))):
            out[n].append(v)
    return {n: np.array(v) for n, v in out.items()}


def smooth(a, width=10):
    """100 ms moving mean along axis 0 (at dt = 10 ms)."""
    kern = np.ones(width) / width
    a = np.asarray(a)
    if a.ndim == 1:
        return np.convolve(a, kern, "valid")
    return np.stack([np.convolve(a[:, j], kern, "valid") for j in range(a.shape[1])], axis=1)


def dh_flange(q):
    """(4, 4) base -> flange transform from the DH table (standard convention, a_i = 0)."""
    d = [0.31, 0.0, 0.40, 0.0, 0.39, 0.0, 0.078]
    alpha = np.pi / 2 * np.array([1, -1, -1, 1, 1, -1, 0])
    t = np.eye(4)
    for qi, di, ai in zip(q, d, alpha):
        c, s, ca, sa = np.cos(qi), np.sin(qi), np.cos(ai), np.sin(ai)
        t = t @ np.array([[c, -s * ca, s * sa, 0], [s, c * ca, -c * sa, 0], [0, sa, ca, di], [0, 0, 0, 1]])
    return t


@pytest.fixture(scope="module")
def model():
    return arm.mj_model(arm.ArmConfig())


def test_mjcf_matches_dh_table(model):
    m, ix = model, arm.arm_indices(model)
    d = mujoco.MjData(m)
    site = m.site("flange").id
    rng = np.random.default_rng(0)
    for q in rng.uniform(ix.jnt_range[:, 0], ix.jnt_range[:, 1], (20, 7)):
        d.qpos[ix.qadr] = q
        mujoco.mj_kinematics(m, d)
        t = dh_flange(q)
        np.testing.assert_allclose(d.site_xpos[site], t[:3, 3], atol=1e-12)
        np.testing.assert_allclose(d.site_xmat[site].reshape(3, 3), t[:3, :3], atol=1e-12)


def test_model_limits_masses_and_collisions(model):
    m, ix = model, arm.arm_indices(model)
    limits = np.radians([170, 120, 170, 120, 170, 120, 170])
    np.testing.assert_allclose(ix.jnt_range[:, 1], limits, atol=1e-5)
    np.testing.assert_allclose(ix.jnt_range[:, 0], -limits, atol=1e-5)
    arm_bodies = [m.body(n).id for n in ["base"] + [f"link{i}" for i in range(1, 8)]]
    assert 15.0 <= m.body_mass[arm_bodies].sum() <= 17.0  # kg, LWR IV+ about 16 kg
    # only pusher-box and box-table can collide (no arm-table, no arm-self contacts)
    pairs = set()
    for g1 in range(m.ngeom):
        for g2 in range(g1 + 1, m.ngeom):
            if (m.geom_contype[g1] & m.geom_conaffinity[g2]) or (m.geom_contype[g2] & m.geom_conaffinity[g1]):
                pairs.add(frozenset((m.geom(g1).name, m.geom(g2).name)))
    fences = {frozenset((f"fence_box_{s}", "box")) for s in ("left", "right")}
    fences |= {frozenset((f"fence_pusher_{s}", p)) for s in ("left", "right") for p in ("pusher", "pusher_b")}
    fences |= {frozenset(("table", p)) for p in ("pusher", "pusher_b")}  # the pusher stands on the table
    assert pairs == {frozenset(p) for p in (("box", "table"), ("box", "pusher"), ("box", "pusher_b"))} | fences


def test_ik_start_pose(model):
    m, ix = model, arm.arm_indices(model)
    d = arm.native_data(m)
    np.testing.assert_allclose(d.site_xpos[ix.site], arm.X_START, atol=1e-4)
    np.testing.assert_allclose(d.site_xmat[ix.site].reshape(3, 3), arm.R_DES, atol=1e-4)
    q = d.qpos[ix.qadr]
    assert np.all(np.abs(q) < ix.jnt_range[:, 1] - 0.05)
    # face normal (link7 y) along +x2, box 5 cm ahead of the spheres' front
    box_y = d.xpos[m.body("box").id][1]
    half = arm.ArmConfig().scene_spec.box_half[1]
    assert box_y - half - (arm.X_START[1] + 0.02) == pytest.approx(0.05, abs=1e-9)


# The "actuators" controller (joint damping in place of null-space damping, no Coriolis
# compensation) lags a little more, strays a little more from the straight path (its joint
# damping is not isotropic in Cartesian space) and holds the tool a little less tightly:
# measured 2.08 cm max lag, 2.9 mm across the path and 0.025 rad orientation error.
TRACK_TOL = {"projected": (TOL_TRACK, TOL_TRACK_CROSS, TOL_ORIENT), "actuators": (0.025, 4e-3, 0.03)}


@pytest.mark.parametrize("controller", arm.CONTROLLERS)
def test_tracks_min_jerk_without_box(controller):
    config = arm.ArmConfig(with_box=False, controller=controller)
    tol_track, tol_cross, tol_orient = TRACK_TOL[controller]
    t = np.arange(1, 601) * config.dt  # 6 s: 0.5 s rest, 4.5 s reach, 1 s hold
    x_d = min_jerk(t)
    r = native_run(config, x_d)
    err = r["x"] - x_d
    assert np.abs(r["f"]).max() == 0.0  # no contact at all
    assert np.linalg.norm(err, axis=1).max() < tol_track
    u = (arm.X_GOAL - arm.X_START) / np.linalg.norm(arm.X_GOAL - arm.X_START)
    rel = r["x"] - arm.X_START
    cross = rel - (rel @ u)[:, None] * u
    assert np.linalg.norm(cross, axis=1).max() < tol_cross
    assert np.linalg.norm(r["x"][-1] - arm.X_GOAL) < TOL_TRACK_FINAL
    assert r["rot_err"].max() < tol_orient
    assert np.abs(r["tau_est"]).max() < 0.01  # free motion: the estimate sees no external torque


@pytest.fixture(scope="module")
def native_push():
    config = arm.ArmConfig()
    return native_run(config, push_line(int(round(3.0 / config.dt)), config.dt))


def test_ext_torque_estimate_in_contact(native_push):
    r = native_push
    tt, te = r["tau_true"], r["tau_est"]
    contact = np.linalg.norm(tt, axis=1) > 0
    assert contact.sum() > 150  # pushing for most of the 3 s
    rms_true = np.sqrt(np.mean(tt[contact] ** 2))
    assert rms_true > 0.5  # N m, a real push (mu m g = 2.5 N on levers of about 0.5 m)
    assert np.sqrt(np.mean((te - tt) ** 2)) < TOL_EST_RMS * rms_true
    assert np.abs(smooth(te) - smooth(tt)).max() < TOL_EST_SMOOTH


def test_cartesian_force_and_push(native_push):
    r = native_push
    push = slice(100, None)
    # the box pushes back on the pusher in -x2 with about its sliding friction mu m g
    assert r["f"][push, 1].mean() < -0.8 * arm.ArmConfig().scene_spec.sliding_force
    assert r["qpos"][-1, 1] - r["qpos"][0, 1] > 0.1  # m, box moved in +x2
    w, _, _, z = r["qpos"][:, 3:7].T
    assert np.abs(np.degrees(2 * np.arctan2(z, w))).max() < 5.0  # the flat face holds the yaw


def mjx_push_line(config):
    """One batch-1 MJX rollout through the engine of `push_line` under `config`, traced."""
    with jax.enable_x64(True):
        env = arm.make_env(config)
        k = K_INIT * jnp.eye(3)
        x0 = jnp.asarray(arm.X_START)

        def act(params, pstate, i, obs):
            x_d = x0 + params * (i + 1) * config.dt
            cmd = k @ (x_d - obs.x) - KAPPA_V * obs.xd
            return Action(x_d=x_d, k=k, command=cmd, kappa_v=jnp.asarray(KAPPA_V)), pstate

        policy = Policy(init=lambda p, key: (), act=act)
        # the cost a lead would wire for the arm: ||T_ext|| from the estimate
        cost = Cost(
            step=lambda cp, o, a: (jnp.linalg.norm(o.tau_ext), {"box": jnp.zeros(())}),
            terminal=lambda cp, o: jnp.zeros(()),
            control_weight=lambda cp: jnp.zeros((3, 3)),
        )
        run = jax.jit(lambda p, key: rollout(env, policy, cost, p, None, key, trace=True))
        return jax.block_until_ready(run(jnp.array([0.0, V_PUSH, 0.0]), jax.random.PRNGKey(0)))


@pytest.mark.slow
def test_mjx_matches_native_mujoco(native_push):
    """One batch-1 MJX rollout through the engine vs native MuJoCo, same controller."""
    config = arm.ArmConfig(duration=T_ORACLE)
    res = mjx_push_line(config)
    obs, n = res.trace.obs, config.n_steps
    b = {k: v[:n] for k, v in native_push.items()}
    x = np.asarray(obs.x)
    j = int(T_FREE / config.dt)
    assert not bool(res.diverged)
    assert np.abs(x[:j] - b["x"][:j]).max() < TOL_FREE
    assert np.abs(x - b["x"]).max() < TOL_POS
    # the window includes pushing: about the box's sliding friction mu m g
    assert np.linalg.norm(b["f"][-20:], axis=1).mean() > 0.8 * config.scene_spec.sliding_force
    f_mjx, t_true, t_est = (np.asarray(v) for v in (obs.f_ext, obs.tau_ext_true, obs.tau_ext))
    norm = lambda a: np.linalg.norm(a, axis=1)  # noqa: E731
    assert np.abs(smooth(norm(f_mjx)) - smooth(norm(b["f"]))).max() < TOL_F_SMOOTH
    assert np.abs(smooth(norm(t_true)) - smooth(norm(b["tau_true"]))).max() < TOL_TAU_SMOOTH
    assert np.abs(smooth(t_est) - smooth(t_true)).max() < TOL_EST_SMOOTH  # MJX's own estimate
    np.testing.assert_allclose(np.asarray(res.q), norm(t_est), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("x_goal", (-1.2, 0.0, 0.05), "wrist centre"),  # beyond the reach
        ("x_goal", (0.0, 0.0, 0.05), "IK residual"),  # at the base: the elbow cannot fold so far
        ("x_start", (0.0, 0.05, 0.05), "IK residual"),
        ("x_start", (0.9, 0.9, 0.05), "wrist centre"),
    ],
)
def test_unreachable_is_a_clear_error(field, value, match):
    config = dataclasses.replace(arm.ArmConfig(), **{field: value})
    with jax.enable_x64(True), pytest.raises(ValueError, match=rf"ArmConfig\.{field} .*workspace.*{match}"):
        arm.make_env(config)  # raises in construction, before any rollout or compile


def test_precision_mismatch_is_an_error():
    with jax.enable_x64(True):
        with pytest.raises(ValueError, match="precision"):
            arm.make_env(arm.ArmConfig(precision="float32"))


@pytest.mark.parametrize(
    "field,value",
    [
        ("box_mass", 0.0),
        ("box_friction", -0.1),
        ("with_box", 1),
        ("x_start", (0.0, 0.0)),
        ("x_goal", (0.0, float("nan"), 0.0)),
        ("kappa_v", -1.0),
        ("k_rot", 0.0),
        ("d_rot", -1.0),
        ("d_null", float("inf")),
        ("pinv_damping", 0.0),
        ("dt", 0.5),
        ("n_substeps", 0),
        ("duration", 0.0),
        ("solver", "pgs"),
        ("iterations", 0),
        ("ls_iterations", 1000),
        ("tolerance", 1.0),
        ("cone", "square"),
        ("precision", "float16"),
        ("bound", -1.0),
        ("unroll_substeps", "yes"),
        ("ik_tol", 0.1),
        ("limit_margin", -0.1),
    ],
)
def test_config_validation_names_the_field(field, value):
    config = dataclasses.replace(arm.ArmConfig(), **{field: value})
    with pytest.raises(ValueError, match=f"ArmConfig.{field} "):
        config.validate()
    with pytest.raises(ValueError, match=field):
        arm.make_env(config)


def test_missing_asset_names_the_path(tmp_path):
    missing = tmp_path / "nope" / "arm.xml"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        arm.mj_model(arm.ArmConfig(), path=missing)
    assert arm.asset_path().is_file()


def test_cartesian_force_is_contact_force():
    """f_ext's wrench solve J^T w = tau_c recovers the sum of mj_contactForce on the pusher."""
    config = arm.ArmConfig()
    m = arm.mj_model(config)
    ix = arm.arm_indices(m)
    d = arm.native_data(m)
    k = K_INIT * np.eye(3)
    pusher = {m.geom("pusher").id, m.geom("pusher_b").id}
    jp, jr, c6 = np.zeros((3, m.nv)), np.zeros((3, m.nv)), np.zeros(6)
    checked = 0
    for i, x_d in enumerate(push_line(150, config.dt)):
        arm_twins.native_step(m, d, x_d, k, KAPPA_V, config, ix)  # leaves d after an mj_step2
        if i < 80:
            continue
        tau_c = (d.qfrc_constraint - arm_twins.native_limit_torque(m, d))[ix.dadr]
        mujoco.mj_jacSite(m, d, jp, jr, ix.site)
        jac = np.vstack([jp[:, ix.dadr], jr[:, ix.dadr]])
        f = np.linalg.solve(jac @ jac.T + 1e-9 * np.eye(6), jac @ tau_c)[:3]
        fc = np.zeros(3)
        for j in range(d.ncon):
            con = d.contact[j]
            if con.efc_address < 0 or not ({con.geom1, con.geom2} & pusher):
                continue
            mujoco.mj_contactForce(m, d, j, c6)
            f_world = con.frame.reshape(3, 3).T @ c6[:3]  # on geom2 from geom1
            fc += f_world if con.geom2 in pusher else -f_world
        np.testing.assert_allclose(f, fc, atol=1e-6)
        checked += np.linalg.norm(fc) > 1.0
    assert checked > 30
