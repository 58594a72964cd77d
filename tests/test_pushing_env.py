"""MJX pushing env: physics oracle against native MuJoCo, force sign, config errors."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from saphari_jax.engine.rollout import Action, Cost, Policy, batched_rollout
from saphari_jax.envs import pushing
from compile_log import compiles

jax.config.update("jax_cpu_enable_async_dispatch", False)  # a first batched CPU compile once hung on a futex with async dispatch

K_INIT = 400.0  # N/m, the paper's initial isotropic stiffness
V_PUSH = 0.1  # m/s, the paper's target speed
T_ORACLE = 3.0  # s compared against native MuJoCo
T_FREE = 0.5  # s, the pusher reaches the box at ~0.55 s: before that, contact-free
# Before contact MJX float64 and C MuJoCo run the same arithmetic up to summation order
# (measured ~1e-6 m at 0.5 s; the box starts at its resting depth in the table).
TOL_FREE = 1e-5  # m
# Once pushing, the box rocks on its four corner contacts and the pusher chatters
# (velocity std ~0.015 m/s at 0.1 m/s, also at 2 kHz): the contact dynamics amplify
# round-off, so MJX and C drift apart at the chatter's amplitude. Measured max 2.3 mm
# (pusher) and 1.8 mm (box) over 3 s, i.e. < 1 % of the 0.2 m pushed; 5 mm bounds it.
TOL_POS = 5e-3  # m
# Instantaneous contact forces chatter too, so forces are compared as 100 ms moving means
# of |f_ext| and as the mean over the pushing phase. On the edge scene (mu m g = 2.5 N)
# the chatter is a larger share of the push: the phase means of MJX and C differ by
# 0.18 N (6 %); bound it by a tenth of the sliding force.
TOL_F_SMOOTH = 4.0  # N
TOL_F_MEAN = 0.1  # of the sliding force mu m g


def x_desired(t):
    """(n, 3) m: 0.1 m/s along the start->goal line, then holding at the goal."""
    u = pushing.X_GOAL - pushing.X_START
    length = np.linalg.norm(u)
    return pushing.X_START + u / length * np.minimum(V_PUSH * np.asarray(t), length)[:, None]


def native_rollout(config, n_steps):
    """Native MuJoCo (C, float64), the same impedance law in NumPy at the same rates."""
    m = pushing.mj_model(config)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    qa, da = pushing.pusher_indices(m)
    x0 = m.body_pos[m.body("pusher").id].copy()
    g = np.array([0.0, 0.0, config.pusher_mass * -m.opt.gravity[2]])
    pusher_geoms = {m.geom("pusher").id, m.geom("pusher_b").id}
    xd_all = x_desired(np.arange(n_steps) * config.dt)
    x, box, f, f_check = [], [], [], []
    c6 = np.zeros(6)
    for i in range(n_steps):
        f_sum = np.zeros(3)
        for _ in range(config.n_substeps):
            p, v = x0 + d.qpos[qa], d.qvel[da]
            d.qfrc_applied[da] = K_INIT * (xd_all[i] - p) - config.kappa_v * v + g
            mujoco.mj_step(m, d)
            f_sum += d.qfrc_constraint[da]
        # mj_contactForce at the last substep's contacts (same forward pass as
        # qfrc_constraint): force on geom2 from geom1 in the contact frame.
        fc = np.zeros(3)
        for j in range(d.ncon):
            con = d.contact[j]
            if con.efc_address < 0 or not ({con.geom1, con.geom2} & pusher_geoms):
                continue
            mujoco.mj_contactForce(m, d, j, c6)
            f_world = con.frame.reshape(3, 3).T @ c6[:3]
            fc += f_world if con.geom2 in pusher_geoms else -f_world
        x.append(x0 + d.qpos[qa])
        box.append(d.qpos[:7].copy())
        f.append(f_sum / config.n_substeps)
        f_check.append((fc, d.qfrc_constraint[da].copy()))
    return dict(x=np.array(x), box=np.array(box), f=np.array(f), f_check=f_check)


def make_rollout(env, dtype):
    """jit(scan(env.step)) of the fixed policy, as the engine runs it."""
    k = K_INIT * jnp.eye(3, dtype=dtype)

    @jax.jit
    def run(state, xd_all, kappa_v):
        def body(s, x_d):
            o = env.observe(s)
            cmd = k @ (x_d - o.x) - kappa_v * o.xd
            s = env.step(s, Action(x_d=x_d, k=k, command=cmd, kappa_v=kappa_v))
            o = env.observe(s)
            return s, (o.x, s.data.qpos[:7], o.f_ext)

        return jax.lax.scan(body, state, xd_all)[1]

    return run


@pytest.fixture(scope="module")
def x64():
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="module")
def oracle(x64):
    config = pushing.PushingConfig()
    n = int(round(T_ORACLE / config.dt))
    env = pushing.make_env(config)
    run = make_rollout(env, jnp.float64)
    xd_all = jnp.asarray(x_desired(np.arange(n) * config.dt))
    x, box, f = jax.block_until_ready(run(env.reset(jax.random.PRNGKey(0)), xd_all, config.kappa_v))
    mjx_res = dict(x=np.asarray(x), box=np.asarray(box), f=np.asarray(f))
    return dict(config=config, mjx=mjx_res, native=native_rollout(config, n), run=run, env=env, xd=xd_all)


def _smooth_norm(f, width=10):
    return np.convolve(np.linalg.norm(f, axis=1), np.ones(width) / width, "valid")


@pytest.mark.slow
def test_mjx_matches_native_mujoco(oracle):
    a, b, dt = oracle["mjx"], oracle["native"], oracle["config"].dt
    j = int(T_FREE / dt)
    assert np.abs(a["x"][:j] - b["x"][:j]).max() < TOL_FREE
    assert np.abs(a["box"][:j, :3] - b["box"][:j, :3]).max() < TOL_FREE
    assert np.abs(a["x"] - b["x"]).max() < TOL_POS
    assert np.abs(a["box"][:, :3] - b["box"][:, :3]).max() < TOL_POS
    assert np.abs(_smooth_norm(a["f"]) - _smooth_norm(b["f"])).max() < TOL_F_SMOOTH
    push = slice(int(1.0 / dt), None)
    fa, fb = np.linalg.norm(a["f"][push], axis=1).mean(), np.linalg.norm(b["f"][push], axis=1).mean()
    assert abs(fa - fb) < TOL_F_MEAN * oracle["config"].scene_spec.sliding_force


def test_native_force_is_contact_force(oracle):
    """qfrc_constraint on the slide dofs == sum of mj_contactForce on the pusher (world)."""
    for fc, qfrc in oracle["native"]["f_check"]:
        np.testing.assert_allclose(qfrc, fc, atol=1e-8)


def test_f_ext_sign_and_box_moves_forward(oracle):
    a, dt = oracle["mjx"], oracle["config"].dt
    push = slice(int(1.0 / dt), None)
    assert np.all(a["f"][: int(T_FREE / dt)] == 0.0)  # no contact before reaching the box
    # the box pushes back on the pusher in -x2 with about its sliding friction mu m g
    assert a["f"][push, 1].mean() < -0.8 * oracle["config"].scene_spec.sliding_force
    assert np.all(a["f"][push, 1] <= 1e-9)  # contacts only push
    assert a["box"][-1, 1] - a["box"][0, 1] > 0.1  # m moved in +x2 in 3 s
    w, _, _, z = a["box"][:, 3:7].T
    assert np.abs(np.degrees(2 * np.arctan2(z, w))).max() < 5.0  # the flat face holds the yaw


def test_no_recompile_on_new_data(oracle):
    run = oracle["run"]
    state = oracle["env"].reset(jax.random.PRNGKey(1))
    xd = oracle["xd"] + 1e-3
    with compiles() as c:
        jax.block_until_ready(run(state, xd, 30.0))  # new values, same shapes
    assert c.backend == 0 and not c.logged, c.logged


@pytest.mark.slow
def test_runs_in_rollout_engine(x64):
    config = dataclasses.replace(pushing.PushingConfig(), duration=0.2)
    env = pushing.make_env(config)
    k = K_INIT * jnp.eye(3)

    def act(params, pstate, i, obs):
        x_d = jnp.asarray(pushing.X_START) + params * i * config.dt
        cmd = k @ (x_d - obs.x) - config.kappa_v * obs.xd
        return Action(x_d=x_d, k=k, command=cmd, kappa_v=jnp.asarray(config.kappa_v)), pstate

    policy = Policy(init=lambda p, key: (), act=act)
    cost = Cost(
        step=lambda cp, o, a: (jnp.sum((o.xd - cp) ** 2), {"f": jnp.linalg.norm(o.f_ext)}),
        terminal=lambda cp, o: jnp.sum(o.xd**2),
        control_weight=lambda cp: jnp.eye(3) * 1e-6,
    )
    run = batched_rollout(env, policy, cost, trace=True)
    params = jnp.tile(jnp.array([0.0, V_PUSH, 0.0]), (2, 1))
    res = run(params, jnp.array([0.0, V_PUSH, 0.0]), jax.random.split(jax.random.PRNGKey(0), 2))
    assert res.q.shape == (2, config.n_steps)
    assert not bool(res.diverged.any())
    assert np.all(np.diff(np.asarray(res.trace.obs.x[0, :, 1])) > 0)  # the pusher advances


def test_precision_mismatch_is_an_error(x64):
    with pytest.raises(ValueError, match="precision"):
        pushing.make_env(pushing.PushingConfig(precision="float32"))


@pytest.mark.parametrize(
    "field,value",
    [
        ("box_mass", 0.0),
        ("box_friction", -0.1),
        ("pusher_mass", float("nan")),
        ("kappa_v", -1.0),
        ("dt", 0.5),
        ("n_substeps", 0),
        ("n_substeps", 2.5),
        ("duration", 0.0),
        ("solver", "pgs"),
        ("iterations", 0),
        ("ls_iterations", 1000),
        ("tolerance", 1.0),
        ("cone", "square"),
        ("precision", "float16"),
        ("bound", -1.0),
        ("box_joint", "planar"),
    ],
)
def test_config_validation_names_the_field(field, value):
    config = dataclasses.replace(pushing.PushingConfig(), **{field: value})
    with pytest.raises(ValueError, match=f"PushingConfig.{field} "):
        config.validate()
    with pytest.raises(ValueError, match=field):
        pushing.make_env(config)


def test_missing_asset_names_the_path(tmp_path):
    missing = tmp_path / "nope" / "pushing.xml"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        pushing.mj_model(pushing.PushingConfig(), path=missing)
    assert pushing.asset_path().is_file()


def test_model_applies_config():
    config = dataclasses.replace(
        pushing.PushingConfig(), box_mass=3.0, box_friction=0.6, n_substeps=10, solver="cg", cone="pyramidal"
    )
    m = pushing.mj_model(config)
    assert m.body_mass[m.body("box").id] == 3.0
    assert m.geom_friction[m.geom("box").id, 0] == 0.6
    assert m.opt.timestep == pytest.approx(0.001)
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_CG
    assert m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    np.testing.assert_allclose(m.body_pos[m.body("pusher").id], pushing.X_START)


@pytest.mark.slow
def test_one_compiled_rollout_sweeps_batched_models():
    """vmap over two box masses through `make_env_from_model` equals two separately built envs."""
    import dataclasses

    from mujoco import mjx

    import saphari_jax as sj

    cfg = pushing.PushingConfig(duration=0.6)
    pushing.enable_precision(cfg)
    heavy = dataclasses.replace(cfg, box_mass=2.0)
    m, m2 = pushing.mj_model(cfg), pushing.mj_model(heavy)
    mxs = jax.tree.map(lambda a, b: jnp.stack([a, b]), mjx.put_model(m), mjx.put_model(m2))
    x_d = jnp.asarray(pushing.X_START + np.array([0.0, 0.25, 0.0]))

    def run(env):
        def body(s, _):
            return env.step(s, sj.Action(x_d=x_d, k=400.0 * jnp.eye(3), command=jnp.zeros(3), kappa_v=40.0)), None
        s, _ = jax.lax.scan(body, env.reset(jax.random.key(0)), None, length=env.n_steps)
        return env.observe(s).x_obj

    sweep = jax.jit(jax.vmap(lambda mx: run(pushing.make_env_from_model(cfg, m, mx))))
    batched = np.asarray(sweep(mxs))
    swapped = np.asarray(sweep(jax.tree.map(lambda a: a[::-1], mxs)))  # same program, lanes independent
    np.testing.assert_array_equal(batched, swapped[::-1])
    one = np.asarray(jax.jit(lambda: run(pushing.make_env(cfg)))())
    np.testing.assert_allclose(batched[0], one, atol=1e-6)  # float64: rounding, not chaos
    assert np.linalg.norm(batched[0] - batched[1]) > 1e-3  # the masses made a difference
    assert pushing.make_env(cfg).model is not None
