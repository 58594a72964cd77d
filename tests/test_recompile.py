"""A learner step or a rollout batch compiles once: new values of the same shapes never recompile.

Compiles are observed through JAX's public hooks while only the call under test runs:
the "Compiling ..." records that `jax.log_compiles()` writes to the "jax" logger, and the
'/jax/core/compile/backend_compile_duration' event of `jax.monitoring`. Every first call
must show both, so a hook that stopped reporting fails the test instead of passing it.
"""

import jax
import jax.numpy as jnp
import pytest

import saphari_jax as sj
from saphari_jax import envs
from compile_log import compiles

DURATION = 1.0  # s, toy rollout (N = 100 control steps)
DT = 0.01  # s


def _stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


@pytest.fixture(scope="module")
def toy():
    """(env, basis, cost, learner, theta, toy module) of a 1 s toy task."""
    mod = envs.module("toy")
    env = envs.make("toy", duration=DURATION, dt=DT)
    basis = sj.make_basis(8, DURATION, DT, 0.02)
    demo = sj.synthetic_demos(jax.random.key(0), basis.t, jnp.array(mod.X_START), jnp.array(mod.X_GOAL),
                              t_start=0.1, t_move=0.8, lateral_std=0.0, tremor_std=0.0)
    theta = sj.fit_cdmp(demo, basis, kappa_init=200.0, kappa_v=20.0)
    learner = sj.cpi2(basis, 6, 3)
    return env, basis, mod.toy_cost(), learner, theta, mod


def _block(tree):
    return jax.block_until_ready(tree)


def test_vmapped_update_compiles_once(toy):
    env, basis, cost, learner, theta, mod = toy
    update = jax.jit(jax.vmap(sj.make_update(learner, env, basis, cost)))

    def states(*hypers):
        return _stack([learner.init(theta, h) for h in hypers])

    s0 = states(sj.hyper(xi_x=0.05, p_factor=0.05), sj.hyper(xi_x=0.02, p_factor=0.05))
    w0 = _stack([mod.toy_weights(), mod.toy_weights(w_via=2e3)])
    k0, k1, k2 = (jax.random.split(jax.random.key(s), 2) for s in (1, 2, 3))
    with compiles() as first:
        s1, _ = _block(update(s0, w0, k0))
    assert first.logged and first.backend >= 1, (first.logged, first.backend)

    # the next state, other cost weights, a new key
    w1 = _stack([mod.toy_weights(w_via=5e2, w_goal=2e3, r=1e-5), mod.toy_weights(w_acc=1e-2)])
    with compiles() as again:
        s2, info = _block(update(s1, w1, k1))
    assert not again.logged and again.backend == 0, again.logged
    assert bool(jnp.all(s2.n_rollouts > s1.n_rollouts)) and bool(jnp.all(jnp.isfinite(info.eval_cost)))

    # other C-PI2 hyperparameters (arrays in the state)
    s_h = states(sj.hyper(xi_x=0.1, p_factor=0.01, decay=0.9, h_lambda=5.0),
                 sj.hyper(xi_x=0.01, p_factor=0.1, decay=0.95, h_lambda=20.0))
    with compiles() as hyp:
        _block(update(s_h, w1, k2))
    assert not hyp.logged and hyp.backend == 0, hyp.logged


def test_batched_rollout_compiles_once(toy):
    env, basis, cost, learner, theta, mod = toy
    roll = sj.batched_rollout(env, sj.cdmp_policy(basis), cost)
    state = learner.init(theta, sj.hyper(xi_x=0.05, p_factor=0.05))
    p0, _ = learner.ask(jax.random.key(2), state)
    p1, _ = learner.ask(jax.random.key(3), state)
    w0, w1 = mod.toy_weights(), mod.toy_weights(w_via=2e3, w_move=10.0)
    k0, k1 = (jax.random.split(jax.random.key(s), learner.n_new) for s in (4, 5))
    with compiles() as first:
        r0 = _block(roll(p0, w0, k0))
    assert first.logged and first.backend >= 1, (first.logged, first.backend)
    with compiles() as again:
        r1 = _block(roll(p1, w1, k1))
    assert not again.logged and again.backend == 0, again.logged
    assert r1.q.shape == r0.q.shape == (learner.n_new, env.n_steps)
    assert not bool(jnp.any(r1.diverged)) and not bool(jnp.allclose(r0.q, r1.q))
