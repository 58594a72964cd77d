"""The env registry: every registered env builds, jits, steps and observes finite arrays.

Each env runs its few control steps with its cheapest settings (float32, pyramidal friction
cones, one or two physics substeps; for the arm the "actuators" controller): compiling one
MJX step still takes ~10 s (pushing) and ~25 s (arm) of CPU.
"""

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import saphari_jax as sj
from saphari_jax import envs

K = 400.0  # N/m, isotropic stiffness of the test action
KAPPA_V = 40.0  # N s/m
SMALL = {  # name -> overrides of a short, cheap build (n_steps = 2-3)
    "toy": dict(duration=0.03),
    "reaching": dict(duration=0.03, n_substeps=2),
    "pushing": dict(duration=0.03, n_substeps=2, precision="float32", cone="pyramidal"),
    "arm": dict(duration=0.02, n_substeps=1, precision="float32", cone="pyramidal", controller="actuators"),
}
OBJ = {"toy": False, "reaching": False, "pushing": True, "arm": True}  # Obs.x_obj is set


def test_registry_lists_every_case():
    assert set(envs.names()) == set(SMALL) == set(OBJ)


def test_import_loads_no_mujoco():
    code = ("import sys, saphari_jax.envs as e; e.names(); e.REGISTRY; "
            "bad = [m for m in sys.modules if m.split('.')[0] == 'mujoco']; assert not bad, bad")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


def test_config_classes():
    assert envs.config_class("toy") is None and envs.config_class("reaching") is None
    assert envs.config_class("pushing") is envs.pushing.PushingConfig
    assert envs.config_class("arm") is envs.arm.ArmConfig


def test_bad_names_and_configs_are_refused():
    with pytest.raises(KeyError, match="unknown env 'nope'"):
        envs.make("nope")
    with pytest.raises(TypeError, match="mapping"):
        envs.make("toy", envs.pushing.PushingConfig())
    with pytest.raises(TypeError, match="PushingConfig"):
        envs.make("pushing", {"duration": 0.03})
    with pytest.raises(TypeError):
        envs.make("toy", bogus=1.0)


def _action(obs: sj.Obs, m: int) -> sj.Action:
    """Hold the observed position: x_d = x, K = 400 I, kappa_v = 40."""
    k = K * jnp.eye(m, dtype=obs.x.dtype)
    kappa_v = jnp.asarray(KAPPA_V, obs.x.dtype)
    return sj.Action(x_d=obs.x, k=k, command=k @ (obs.x - obs.x) - kappa_v * obs.xd, kappa_v=kappa_v)


def _check_obs(name: str, env: sj.Env, obs) -> None:
    dtype = jnp.zeros(()).dtype
    for field in ("x", "xd", "xdd", "f_ext"):
        assert getattr(obs, field).shape == (env.m,), (name, field)
    assert obs.t is None, name  # the engine fills it in
    assert (obs.x_obj is not None) == OBJ[name], name
    if OBJ[name]:
        assert obs.x_obj.shape == (3,), name
    for leaf in jax.tree.leaves(obs):
        assert leaf.dtype == dtype, (name, leaf.dtype)
        assert np.all(np.isfinite(np.asarray(leaf))), (name, leaf)


@pytest.mark.parametrize("name", envs.names())
def test_env_resets_steps_and_observes(name):
    with jax.enable_x64(False):
        env = envs.make(name, **SMALL[name])
        assert isinstance(env, sj.Env) and env.m in (2, 3) and 2 <= env.n_steps <= 3
        reset, step, observe = jax.jit(env.reset), jax.jit(env.step), jax.jit(env.observe)
        state = reset(jax.random.key(0))
        obs = observe(state)
        _check_obs(name, env, obs)
        x0 = np.asarray(obs.x)
        for _ in range(env.n_steps):
            state = step(state, _action(obs, env.m))
            obs = observe(state)
            _check_obs(name, env, obs)
        # holding x_d = x from rest moves the end-effector by much less than a millimetre
        assert np.max(np.abs(np.asarray(obs.x) - x0)) < 1e-3, (name, obs.x, x0)
