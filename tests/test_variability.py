"""Per-rollout variability of the pushing scene (`saphari_jax.envs.variability`) on the native and Warp engines.

Drawn models against models compiled with the drawn box mass and friction, the draws themselves,
the perturbing force against `qfrc_applied` in plain MuJoCo C, the shifted box start, the varied
update against the plain one in a nominal scene, common draws across twins, MuJoCo Warp against
MuJoCo C under the same draws, and one-line refusals of bad ranges.
"""

import dataclasses
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from experiments import push
from experiments.pushing_task import PushConfig, build
from saphari_jax import config
from saphari_jax.engine import native
from saphari_jax.envs import pushing, pushing_native
from saphari_jax.envs import scene as scenes
from saphari_jax.envs import variability as V
from saphari_jax.envs.pushing_config import X_GOAL, X_START, PushingConfig

ROOT = Path(__file__).resolve().parents[1]
STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS
# a varied 2 s scene, every family on
PHYS = {"duration": 2.0, "vary_friction": [-0.2, 0.3], "vary_mass": [-0.2, 0.5], "vary_along": [-0.01, 0.01],
        "vary_across": [-0.005, 0.005], "perturb_force": [2.0, 5.0]}
CFG = PushConfig(seeds=(0, 1), physics=PHYS, demo_t_start=0.1, demo_t_move=1.5, total_rollouts=20,
                 backend="native", ablation=False, control=False, n_draws=2)
NOMINAL = PushingConfig(duration=2.0)


@pytest.fixture(scope="module", autouse=True)
def x64():
    saved = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", saved)


@pytest.fixture(scope="module")
def built():
    cfg = CFG.validate()
    env, basis, cost, learner, states, theta, w = build(cfg)
    return dict(cfg=cfg, pc=cfg.physics_config(), basis=basis, cost=cost, learner=learner, states=states,
                theta=theta, w=w, var=push.variation(cfg))


def float_fields(m: mujoco.MjModel) -> dict:
    """Every float array of a model (its `stat` and `opt` structs aside)."""
    out = {}
    for name in dir(m):
        if name.startswith("_"):
            continue
        v = getattr(m, name, None)
        if isinstance(v, np.ndarray) and v.dtype.kind == "f":
            out[name] = v
    return out


# 1. drawn models


@pytest.mark.parametrize("kw", [dict(box_joint="free"), dict(box_joint="upright"),
                                dict(box_joint="free", friction_drop=0.3),
                                dict(box_joint="upright", friction_drop=0.3, perturb_force=(1.0, 2.0)),
                                dict(scene="cube", box_joint="free", perturb_on="box", perturb_force=(1.0, 2.0))])
def test_drawn_models_equal_compiled_models(kw):
    """Each drawn model is the model compiled with that box mass and friction, field by field."""
    base = PushingConfig(duration=1.0, **kw)
    m = pushing_native.native_model(base)
    frictions, masses = np.array([0.31, 0.5, 1.7]), np.array([0.8, 0.5, 0.2])
    models = V.drawn_models(m, base, frictions, masses)
    assert len(models) == 3
    for mi, mu, mass in zip(models, frictions, masses):
        ref = pushing_native.native_model(dataclasses.replace(base, box_mass=float(mass), box_friction=float(mu)))
        a, b = float_fields(mi), float_fields(ref)
        assert set(a) == set(b) and len(a) > 50
        bad = {k: float(np.max(np.abs(a[k] - b[k]))) for k in a
               if a[k].shape != b[k].shape or (a[k].size and np.max(np.abs(a[k] - b[k])) > 1e-12)}
        assert not bad, (kw, mu, mass, bad)
    # the base model is left as it was
    again = float_fields(pushing_native.native_model(base))
    for k, v in float_fields(m).items():
        np.testing.assert_array_equal(v, again[k])


# 2. draws


def _draw(cfg, n=2000, key=0, window=(0.5, 2.5), scale=1.0):
    return V.draw(jax.random.key(key), cfg, n, window, X_START, X_GOAL, scale)


VARIED = PushingConfig(duration=3.0, vary_friction=(-0.2, 0.3), vary_mass=(-0.1, 0.4), vary_along=(-0.01, 0.02),
                       vary_across=(-0.005, 0.008), perturb_force=(2.0, 6.0), perturb_duration=0.2)


def test_draw_reproducible_from_its_key():
    a, b, c = _draw(VARIED, 50), _draw(VARIED, 50), _draw(VARIED, 50, key=1)
    for x, y, z in zip(a, b, c):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert not np.array_equal(np.asarray(x), np.asarray(z))
    assert a.friction.dtype == jnp.float64 and a.force.shape == (50, VARIED.n_steps) and a.shift.shape == (50, 3)


@pytest.mark.parametrize("dist", ["uniform", "normal"])
def test_draw_respects_ranges(dist):
    cfg = dataclasses.replace(VARIED, vary_distribution=dist)
    d = _draw(cfg, 4000)
    s = cfg.scene_spec
    along, across = V.push_frame(X_START, X_GOAL)
    shift = np.asarray(d.shift)
    for name, v, base in (("vary_friction", np.asarray(d.friction), s.box_friction),
                          ("vary_mass", np.asarray(d.mass), s.box_mass),
                          ("vary_along", shift @ along, 0.0), ("vary_across", shift @ across, 0.0)):
        lo, hi = getattr(cfg, name)
        off = v - base
        assert off.min() >= lo - 1e-12 and off.max() <= hi + 1e-12, name
        width = hi - lo
        assert off.max() - off.min() > 0.9 * width, name  # the range is spread over, not one value
        if dist == "uniform":
            assert abs(off.mean() - 0.5 * (lo + hi)) < 0.03 * width, name
            assert abs(off.std() - width / np.sqrt(12)) < 0.03 * width, name
        else:  # centred, a quarter of the range a standard deviation (clipped at two)
            assert abs(off.mean() - 0.5 * (lo + hi)) < 0.02 * width, name
            assert 0.2 * width < off.std() < 0.25 * width, name
    np.testing.assert_allclose(shift[:, 2], 0.0, atol=1e-15)
    size = np.abs(np.asarray(d.force)).max(1)
    assert size.min() >= 2.0 - 1e-12 and size.max() <= 6.0 + 1e-12


def test_draw_scale_zero_is_the_nominal_scene():
    d = _draw(VARIED, 200, scale=0.0)
    s = VARIED.scene_spec
    assert np.all(np.asarray(d.friction) == s.box_friction)
    assert np.all(np.asarray(d.mass) == s.box_mass)
    assert np.all(np.asarray(d.shift) == 0.0) and np.all(np.asarray(d.force) == 0.0)
    # traced scale: the same program draws both
    f = jax.jit(lambda k, sc: V.draw(k, VARIED, 20, (0.5, 2.5), X_START, X_GOAL, sc))
    assert np.all(np.asarray(f(jax.random.key(3), 0.0).mass) == s.box_mass)
    assert np.any(np.asarray(f(jax.random.key(3), 1.0).mass) != s.box_mass)


def test_draw_force_pulse_inside_window():
    window = (0.5, 2.5)
    d = _draw(VARIED, 2000, window=window)
    f = np.asarray(d.force)
    on = f != 0
    n_pulse = round(VARIED.perturb_duration / VARIED.dt)
    assert np.all(on.sum(1) == n_pulse)
    first = on.argmax(1)
    last = f.shape[1] - 1 - on[:, ::-1].argmax(1)
    assert np.all(last - first == n_pulse - 1)  # one contiguous pulse
    t = np.arange(f.shape[1]) * VARIED.dt
    assert t[first].min() >= window[0] - 1e-12 and t[last].max() < window[1]
    assert t[first].min() < window[0] + 0.05 and t[last].max() > window[1] - 0.05  # onsets spread over the window
    for row, i in zip(f, first):
        assert np.all(row[i:i + n_pulse] == row[i])  # one size over the pulse
    sign = np.sign(f[np.arange(len(f)), first])
    assert 0.4 < np.mean(sign > 0) < 0.6 and set(np.unique(sign)) == {-1.0, 1.0}


# 3. the perturbing force


def _schedule(sim):
    """(ctrl, x_d, k, kappa_v) of one 1 s schedule: rest 0.3 s, then 15 cm towards the goal."""
    n = sim.n_steps
    t = np.arange(n) * sim.config.dt
    u = V.push_frame(X_START, X_GOAL)[0]
    x_d = sim.x0 + np.clip((t - 0.3) / 0.7, 0, 1)[:, None] * 0.15 * u
    k = np.broadcast_to(400.0 * np.eye(3), (n, 3, 3)).copy()
    kv = np.full(n, 40.0)
    ctrl = np.asarray(jax.vmap(sim.controls)(jnp.asarray(x_d), jnp.asarray(k), jnp.asarray(kv)))
    return ctrl, x_d, k, kv


def _nominal_draws(cfg, force):
    s = cfg.scene_spec
    return V.Draws(friction=np.array([s.box_friction]), mass=np.array([s.box_mass]), shift=np.zeros((1, 3)),
                   force=np.asarray(force, float)[None])


@pytest.mark.parametrize("on,joint", [("ee", "free"), ("ee", "upright"), ("box", "free"), ("box", "upright")])
def test_perturbation_equals_qfrc_applied(on, joint):
    """The PERTURB actuator's force is the same force applied as qfrc_applied in plain MuJoCo C."""
    cfg = PushingConfig(duration=1.0, perturb_force=(3.0, 3.0), perturb_on=on, box_joint=joint)
    sim = pushing_native.NativePushing(cfg, nthread=1)
    ctrl, x_d, k, kv = _schedule(sim)
    force = np.zeros(sim.n_steps)
    force[5:25] = -3.0  # a pulse before contact
    force[70:80] = 3.0  # and one in contact
    states, _ = sim.simulate(ctrl[None], _nominal_draws(cfg, force))
    states = states.copy()
    nominal = dataclasses.replace(cfg, perturb_force=(0.0, 0.0))
    m = pushing_native.native_model(nominal)
    assert m.nu == sim.model.nu - 1
    d = mujoco.MjData(m)
    u = V.force_direction(cfg, X_START, X_GOAL)
    if on == "ee":
        dofs = pushing.pusher_indices(m)[1][:2]
    elif joint == "free":
        a = m.jnt_dofadr[m.joint("box").id]
        dofs = [a, a + 1]
    else:
        dofs = [m.jnt_dofadr[m.joint(f"box_x{i}").id] for i in (1, 2)]
    ref, st = [], np.empty(mujoco.mj_stateSize(m, STATE))
    for i in range(sim.n_steps):
        d.ctrl[:] = np.delete(ctrl[i], sim.perturb_col)
        d.qfrc_applied[:] = 0.0
        d.qfrc_applied[dofs] = force[i] * u[:2]
        for _ in range(cfg.n_substeps):
            mujoco.mj_step(m, d)
            mujoco.mj_getState(m, d, st, STATE)
            ref.append(st.copy())
    np.testing.assert_allclose(states[0], np.array(ref), rtol=0, atol=1e-9)
    # the pulse moved something: without it the states differ
    free, _ = sim.simulate(ctrl[None], _nominal_draws(cfg, np.zeros(sim.n_steps)))
    assert np.abs(free[0] - states[0]).max() > 1e-4


def test_observations_exclude_the_perturbation():
    """With draws, f_ext is the contact force alone: 0 before contact, even during a pulse on the end-effector."""
    cfg = PushingConfig(duration=1.0, perturb_force=(3.0, 3.0), perturb_on="ee")
    sim = pushing_native.NativePushing(cfg, nthread=1)
    ctrl, x_d, k, kv = _schedule(sim)
    force = np.zeros(sim.n_steps)
    force[5:25] = -3.0
    draws = _nominal_draws(cfg, force)
    states, _ = sim.simulate(ctrl[None], draws)
    sched = native.Schedule(x_d[None], k[None], kv[None], ctrl[None], None, None)
    obs = sim.observations(states, None, sched, draws)
    raw = sim.trajectories(states, x_d[None], k[None], kv[None])[2]
    u = V.force_direction(cfg, X_START, X_GOAL)
    np.testing.assert_allclose(raw[0, 5:25], -3.0 * np.broadcast_to(u, (20, 3)), atol=1e-8)  # the pulse itself
    assert np.abs(obs["f_ext"][0, :40]).max() < 1e-8  # before contact
    contact = np.abs(obs["f_ext"][0]).max(1) > 1e-3
    assert contact.any() and contact.argmax() > 40  # the push itself is still sensed
    # without draws, the raw force; with an unperturbed scene the two agree
    np.testing.assert_array_equal(sim.observations(states, None, sched)["f_ext"], raw)
    calm = _nominal_draws(cfg, np.zeros(sim.n_steps))
    s0, _ = sim.simulate(ctrl[None], calm)
    np.testing.assert_allclose(sim.observations(s0, None, sched, calm)["f_ext"],
                               sim.trajectories(s0, x_d[None], k[None], kv[None])[2], atol=0)


# 4. the box's start shift


@pytest.mark.parametrize("joint", ["free", "upright"])
def test_start_states_shift_the_box(joint):
    cfg = PushingConfig(duration=0.2, box_joint=joint, vary_along=(-0.01, 0.02), vary_across=(-0.005, 0.005))
    sim = pushing_native.NativePushing(cfg, nthread=1)
    m = sim.model
    shift = np.asarray(_draw(cfg, 5, window=(0.0, 0.2)).shift)
    assert np.abs(shift).max() > 1e-3
    init = V.start_states(m, sim.state0, shift)
    idx, offset = scenes.box_centre_map(m)
    centre0 = offset + sim.state0[1 + idx]
    np.testing.assert_allclose(offset + init[:, 1 + idx] - centre0, shift, atol=1e-15)
    rest = np.ones(sim.state0.size, bool)
    rest[1 + idx] = False
    np.testing.assert_array_equal(init[:, rest], np.broadcast_to(sim.state0[rest], (5, rest.sum())))
    # the rollouts start there: the resting box stays at its shifted start
    ctrl = np.asarray(jax.vmap(sim.controls)(jnp.broadcast_to(jnp.asarray(sim.x0), (sim.n_steps, 3)),
                                             jnp.broadcast_to(400.0 * jnp.eye(3), (sim.n_steps, 3, 3)),
                                             jnp.full(sim.n_steps, 40.0)))
    s = cfg.scene_spec
    draws = V.Draws(np.full(5, s.box_friction), np.full(5, s.box_mass), shift, np.zeros((5, sim.n_steps)))
    states, _ = sim.simulate(np.broadcast_to(ctrl, (5,) + ctrl.shape), draws)
    x_obj = pushing.box_centres(m, states, sim.n_sub)
    np.testing.assert_allclose(x_obj[:, -1] - centre0, shift, atol=1e-3)
    assert np.abs(x_obj[:, -1, :2] - centre0[:2] - shift[:, :2]).max() < 1e-5


# 5-6. the varied update


def _assert_trees_close(a, b, rtol=1e-9, atol=1e-9):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype.kind in "biu" or x.dtype == object:
            np.testing.assert_array_equal(x, y)
        elif jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            np.testing.assert_array_equal(jax.random.key_data(x), jax.random.key_data(y))
        else:
            np.testing.assert_allclose(x, y, rtol=rtol, atol=atol)


@pytest.fixture(scope="module")
def updates(built):
    """The plain batched update in the nominal scene, and varied updates at scales (0, 0), (1, 1) and (1, 0)."""
    b = built
    out = {"plain": native.make_native_update(b["learner"], NOMINAL, b["basis"], b["cost"], batched=True, nthread=2)}
    for name, scale in (("zero", [0.0, 0.0]), ("one", [1.0, 1.0]), ("mixed", [1.0, 0.0])):
        var = b["var"]._replace(scale=np.array(scale))
        out[name] = native.make_varied_update(b["learner"], b["pc"], b["basis"], b["cost"], var, nthread=2)
    return out


class Spy:
    """Records the draws (and batch size) of every `simulate` call of a simulator."""

    def __init__(self, sim):
        self.sim, self.inner, self.seen = sim, sim.simulate, []

    def __enter__(self):
        def simulate(ctrl, draws=None):
            self.seen.append((np.shape(ctrl)[0], jax.tree.map(np.array, draws)))
            return self.inner(ctrl, draws)

        self.sim.simulate = simulate
        return self

    def __exit__(self, *exc):
        self.sim.simulate = self.inner


def test_varied_update_at_scale_zero_is_the_plain_update(built, updates):
    """Scale 0 (the deterministic control): the same learner states as make_native_update over 3 updates."""
    b = built
    s_v = s_p = b["states"]
    with Spy(updates["zero"].sim) as spy:
        for n in range(3):
            keys = jax.random.split(jax.random.key(10 + n), 2)
            s_v, i_v = updates["zero"](s_v, b["w"], keys)
            s_p, i_p = updates["plain"](s_p, b["w"], keys)
            _assert_trees_close(i_v, i_p)
            _assert_trees_close(s_v, s_p)
    assert np.abs(np.asarray(s_p.theta.theta_x) - np.asarray(b["states"].theta.theta_x)).max() > 1e-3
    s = b["pc"].scene_spec
    for _, d in spy.seen:  # nominal scenes only
        assert np.all(d.friction == s.box_friction) and np.all(d.mass == s.box_mass)
        assert np.all(d.shift == 0) and np.all(d.force == 0)


def test_twins_share_draws(built, updates):
    """Scale 1: learners given the same key see the same drawn scenes; other keys, other scenes."""
    b = built
    m, r = b["cfg"].n_draws, b["cfg"].n_rollouts + 1
    ka, kb = jax.random.key(5), jax.random.key(6)
    with Spy(updates["one"].sim) as spy:
        updates["one"](b["states"], b["w"], jnp.stack([ka, ka]))
        updates["one"](b["states"], b["w"], jnp.stack([ka, kb]))
    assert [n for n, _ in spy.seen] == [2 * r * m] * 2
    per = [jax.tree.map(lambda a: a.reshape((2, r, m) + a.shape[1:]), d) for _, d in spy.seen]
    draw = native.draws_fn(b["pc"], b["var"], jnp.float64)
    want_a = draw(jax.random.fold_in(ka, native.DRAW_SALT), 1.0)
    for d in per:  # every rollout of a learner meets the same M scenes
        for leaf in d:
            np.testing.assert_array_equal(leaf, np.broadcast_to(leaf[:, :1], leaf.shape))
    same, other = per
    for got, want in zip(same, want_a):  # learner 1 has other policies and its own state, yet the same scenes
        np.testing.assert_array_equal(got[1, 0], got[0, 0])
        np.testing.assert_allclose(got[0, 0], np.asarray(want), rtol=1e-14, atol=1e-15)  # the key's draws
    for got, prev in zip(other, same):  # learner 0's key is unchanged: so are its scenes
        np.testing.assert_array_equal(got[0, 0], prev[0, 0])
    assert np.all(other.friction[1, 0] != other.friction[0, 0]) and np.all(other.mass[1, 0] != other.mass[0, 0])
    s = b["pc"].scene_spec
    assert np.all(same.mass[0, 0] != s.box_mass) and np.any(same.force != 0)  # scale 1 did vary the scene


def test_mixed_scales_match_their_own_kind(built, updates):
    """Learners at scale 1 and 0 in one call: each as in a call of its own kind (varied, plain); the nominal
    learner's scene is simulated once, not M times."""
    b = built
    m, r = b["cfg"].n_draws, b["cfg"].n_rollouts + 1
    s_x = s_1 = s_p = b["states"]
    with Spy(updates["mixed"].sim) as spy:
        for n in range(2):
            keys = jax.random.split(jax.random.key(20 + n), 2)
            s_x, i_x = updates["mixed"](s_x, b["w"], keys)
            s_1, i_1 = updates["one"](s_1, b["w"], keys)
            s_p, i_p = updates["plain"](s_p, b["w"], keys)
            first = lambda t: jax.tree.map(lambda a: a[:1], t)  # noqa: E731
            second = lambda t: jax.tree.map(lambda a: a[1:], t)  # noqa: E731
            _assert_trees_close(first(s_x), first(s_1))
            _assert_trees_close(first(i_x), first(i_1))
            _assert_trees_close(second(s_x), second(s_p))
            _assert_trees_close(second(i_x), second(i_p))
    assert [n for n, _ in spy.seen] == [r * m + r] * 2
    draw = native.draws_fn(b["pc"], b["var"], jnp.float64)
    want = draw(jax.random.fold_in(keys[0], native.DRAW_SALT), 1.0)  # learner 0's M scenes in the last call
    got = spy.seen[-1][1]
    sc = b["pc"].scene_spec
    for g, w_ in zip(got, want):
        np.testing.assert_allclose(g[:r * m].reshape((r, m) + g.shape[1:]),
                                   np.broadcast_to(np.asarray(w_), (r,) + w_.shape), rtol=1e-14, atol=1e-15)
    assert np.all(got.friction[r * m:] == sc.box_friction) and np.all(got.force[r * m:] == 0)
    assert np.abs(np.asarray(i_1.eval_cost)[0] - np.asarray(i_p.eval_cost)[0]) > 1e-6 * abs(float(i_p.eval_cost[0]))


# 7. MuJoCo Warp against MuJoCo C


def test_warp_matches_native_under_draws(built):
    """One varied evaluation on MuJoCo Warp (CPU) and on MuJoCo C with the same draws."""
    pytest.importorskip("warp")
    pytest.importorskip("mujoco_warp")
    b = built
    draw = jax.vmap(native.draws_fn(b["pc"], b["var"], jnp.float64))
    draws = draw(jax.random.split(jax.random.key(7), 2), jnp.ones(2))
    assert np.any(np.asarray(draws.force) != 0) and np.abs(np.asarray(draws.shift)).max() > 1e-3
    nat = native.make_varied_eval(b["pc"], b["basis"], b["cost"], nthread=2)
    warp = native.make_varied_eval(dataclasses.replace(b["pc"], precision="float32"), b["basis"], b["cost"],
                                   engine="warp")
    assert warp.sim.stepper.device == "cpu"
    c_n, r_n = nat(b["theta"], b["w"], draws)
    c_w, r_w = warp(b["theta"], b["w"], draws)
    assert c_n.shape == c_w.shape == (2, 2)
    x_n, x_w = np.asarray(r_n.trace.obs.x_obj), np.asarray(r_w.trace.obs.x_obj)
    assert np.all(np.abs(x_n[..., -1, :2] - x_n[..., 0, :2]).max(-1) > 0.05)  # the box was pushed
    gap = np.linalg.norm(x_n - x_w, axis=-1)  # (S, M, N) m
    assert gap[..., 0].max() < 1e-5  # the same shifted start (float32 rounding)
    assert gap[..., -1].max() < 5e-3 and gap.max() < 5e-3
    np.testing.assert_allclose(np.asarray(c_w), np.asarray(c_n), rtol=0.01)
    # the draws matter: the scenes' costs differ by more than the engines do
    assert np.abs(np.asarray(c_n)[:, 0] - np.asarray(c_n)[:, 1]).max() > 0.01 * np.abs(np.asarray(c_n)).max()


# the report's claims


def test_varied_claims():
    from experiments import report

    def group(cost, err, rise):
        return {"expected_cost": cost, "expected_window_speed_err": err, "nominal_cost": cost,
                "k_rise_window": rise, "k_rise_window_along": rise, "k_rise_window_across": 0.0}

    v = {"n_eval_draws": 20, "c_pi2": group([90.0, 80.0], [0.01, 0.02], 100.0),
         "attractors_only": group([100.0, 100.0], [0.02, 0.02], 0.0),
         "control_c_pi2": group([90.0, 90.0], [0.01, 0.01], 50.0),
         "control_attractors_only": group([100.0, 100.0], [0.01, 0.01], 0.0)}
    a, b = report.varied_claims(v)
    assert a["pass"] and b["pass"] and "0.850x" in a["measured"] and "excess +50" in b["measured"]
    worse = {**v, "c_pi2": group([96.0, 96.0], [0.01, 0.02], 100.0)}  # 0.96x > 0.95x
    assert not report.varied_claims(worse)[0]["pass"]
    slower = {**v, "c_pi2": group([80.0, 80.0], [0.03, 0.03], 100.0)}  # cheaper, but a larger window error
    assert not report.varied_claims(slower)[0]["pass"]
    flat = {**v, "control_c_pi2": group([90.0, 90.0], [0.01, 0.01], 70.0)}  # excess 30 < 40 N/m
    assert not report.varied_claims(flat)[1]["pass"]
    alone = {k: v[k] for k in ("n_eval_draws", "c_pi2")}
    rows = report.varied_claims(alone)
    assert [r["pass"] for r in rows] == [False, False] and all("not run" in r["measured"] for r in rows)


# 8. bad input


@pytest.mark.parametrize("field,value", [
    ("vary_mass", (0.2, 0.1)),  # lo > hi
    ("perturb_force", (5.0, 2.0)),
    ("vary_mass", (-0.5, 0.1)),  # mass 0
    ("vary_mass", (-1.0, 0.0)),  # a negative mass
    ("vary_friction", (-0.6, 0.0)),  # friction below MuJoCo's smallest
    ("vary_friction", (0.0, 1.6)),  # above 2
    ("vary_across", (-0.01, 0.0)),  # into the box's fence
    ("vary_across", (0.0, 0.01)),
    ("vary_along", (-0.05, 0.0)),  # into the pusher
])
def test_bad_ranges_are_refused(field, value):
    with pytest.raises(config.InputError, match=rf"^PushingConfig\.{field} = .* out of range"):
        PushingConfig(**{field: value}).validate()
    with pytest.raises(config.InputError, match=rf"^physics\.{field} = .* out of range"):
        PushConfig(physics={field: list(value)}).validate()


def test_good_ranges_pass():
    PushingConfig(vary_mass=(-0.49, 0.0), vary_friction=(-0.4999, 1.5), vary_across=(-0.009, 0.009),
                  vary_along=(-0.049, 0.1)).validate()
    PushingConfig(scene="cube", vary_across=(-0.1, 0.1)).validate()  # no fences: no fence gap


def test_bad_push_settings_are_refused():
    varied = {"vary_mass": [0.0, 0.1]}
    with pytest.raises(config.InputError, match=r"^n_draws = 0 is out of range"):
        PushConfig(n_draws=0, physics=varied).validate()
    with pytest.raises(config.InputError, match=r"^n_eval_draws = 0 is out of range"):
        PushConfig(n_eval_draws=0, physics=varied).validate()
    with pytest.raises(config.InputError, match=r"^backend = 'mjx' is out of range"):
        PushConfig(backend="mjx", physics=varied).validate()
    PushConfig(backend="mjx").validate()  # mjx without variability is fine


def test_push_config_labels_and_scales():
    cfg = PushConfig(seeds=(0, 1), physics={"vary_mass": [0.0, 0.1]})
    assert cfg.varies and not PushConfig().varies
    labels = cfg.learner_labels()
    assert [lb["scene"] for lb in labels] == ["varied"] * 4 + ["deterministic"] * 4
    assert [lb["learner"] for lb in labels] == ["c_pi2", "c_pi2", "attractors_only", "attractors_only"] * 2
    np.testing.assert_array_equal(cfg.scene_scale(), [1, 1, 1, 1, 0, 0, 0, 0])
    assert cfg.batch() == 8 * (cfg.n_rollouts + 1) * cfg.n_draws
    assert len(dataclasses.replace(cfg, control=False).learner_labels()) == 4


def test_cli_refuses_a_negative_mass(tmp_path):
    out = tmp_path / "run"
    exe = Path(sys.executable).parent / "saphari-jax"
    r = subprocess.run([str(exe), "push", "--vary-mass", "-1", "0", "--out", str(out)], capture_output=True,
                       text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("saphari-jax push: error: physics.vary_mass = [-1.0, 0.0] is out of range")
    assert "Traceback" not in r.stderr and not out.exists()
