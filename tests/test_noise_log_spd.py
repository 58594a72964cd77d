"""The "log_spd" stiffness noise against a float64 SciPy oracle, plus its invariants."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saphari_jax.basis import make_basis
from saphari_jax.cdmp import CDMPParams
from saphari_jax.cpi2 import cpi2, hyper
from saphari_jax.noise import NOISE_MODELS, _sample_p, sample_p

try:
    from scipy.linalg import expm, sqrtm
except ImportError:  # numpy eigh instead
    def _fn(a, f):
        lam, vec = np.linalg.eigh(0.5 * (a + a.T))
        return (vec * f(lam)) @ vec.T

    def expm(a):
        return _fn(a, np.exp)

    def sqrtm(a):
        return _fn(a, lambda lam: np.sqrt(np.maximum(lam, 0.0)))

P, M, T = 6, 3, 4


def spd(key, p=P, m=M, dtype=jnp.float32):
    a = jax.random.normal(key, (p, m, m), dtype)
    return 50.0 * a @ jnp.swapaxes(a, -1, -2) + 300.0 * jnp.eye(m, dtype=dtype)


def oracle(key, theta_p, std, n_time):
    """K^{1/2} expm(S) K^{1/2} - K in float64, S = std / mean eig(K) (G + G^T) / 2, loop by loop."""
    g = np.asarray(jax.random.normal(key, (n_time,) + theta_p.shape, jnp.float64))
    k, std = np.asarray(theta_p, np.float64), np.asarray(std, np.float64)
    out = np.zeros_like(g)
    for t in range(n_time):
        for j in range(k.shape[0]):
            mean = np.trace(k[j]) / k.shape[1]
            if std[j] == 0.0 or mean == 0.0:
                continue
            r = np.real(sqrtm(k[j]))
            out[t, j] = r @ expm(std[j] / mean * 0.5 * (g[t, j] + g[t, j].T)) @ r - k[j]
    return out


def test_log_spd_is_a_noise_model():
    assert "log_spd" in NOISE_MODELS


def test_matches_float64_oracle():
    with jax.enable_x64(True):
        key = jax.random.key(3)
        theta_p = spd(jax.random.key(1), dtype=jnp.float64).at[2].set(0.0)  # basis 2: no stiffness
        std = jnp.array([0.0, 6.0, 6.0, 30.0, 120.0, 0.0])  # 2 % to 40 % of ~300 N/m
        eps = jax.jit(lambda k: sample_p(k, theta_p, std, "log_spd", T))(key)
        ref = oracle(key, theta_p, std, T)
        assert eps.shape == (T, P, M, M) and eps.dtype == jnp.float64
        np.testing.assert_allclose(eps, ref, rtol=1e-10, atol=1e-10)
        assert float(jnp.max(jnp.abs(eps[:, 4]))) > 10.0  # the oracle is not compared with zeros
        np.testing.assert_array_equal(eps[:, [0, 2, 5]], 0.0)  # std 0 or stiffness 0: exactly 0


@pytest.mark.parametrize("rel", [0.02, 0.3, 1.0])
def test_symmetric_spd_and_exact_zeros(rel):
    theta_p = spd(jax.random.key(2))
    std = rel * jnp.trace(theta_p, axis1=-2, axis2=-1) / M
    std = std.at[0].set(0.0).at[-1].set(0.0)  # masked ends, as cpi2's fixed_ends
    eps = jax.jit(jax.vmap(lambda k: _sample_p(k, theta_p, std, "log_spd", T)))(
        jax.random.split(jax.random.key(4), 200))
    np.testing.assert_array_equal(eps, jnp.swapaxes(eps, -1, -2))
    np.testing.assert_array_equal(eps[:, :, [0, P - 1]], 0.0)
    lam = np.linalg.eigvalsh(np.asarray(theta_p[None, None] + eps, np.float64))
    lam0 = np.linalg.eigvalsh(np.asarray(theta_p, np.float64))
    assert lam.min() > 1e-3 * lam0.min() * np.exp(-6 * rel)  # SPD, far from rounding


def test_zero_mean_in_log_space_and_diagonal_std():
    """E[log det K'] = log det K (trace S has mean 0): stiffness falls about as often as it rises."""
    theta_p = spd(jax.random.key(5))
    mean = jnp.trace(theta_p, axis1=-2, axis2=-1) / M
    rel = 0.2
    eps = jax.jit(jax.vmap(lambda k: _sample_p(k, theta_p, rel * mean, "log_spd", 1)))(
        jax.random.split(jax.random.key(6), 4000))[:, 0]  # (draws, p, m, m)
    k0 = np.asarray(theta_p, np.float64)
    lam = np.linalg.eigvalsh(k0[None] + np.asarray(eps, np.float64))
    log_ratio = np.log(lam).sum(-1) - np.log(np.linalg.eigvalsh(k0)).sum(-1)  # = trace S
    se = rel * np.sqrt(M) / np.sqrt(log_ratio.shape[0])
    assert np.all(np.abs(log_ratio.mean(0)) < 4 * se)
    np.testing.assert_allclose(log_ratio.std(0), rel * np.sqrt(M), rtol=0.08)
    falls = np.trace(np.asarray(eps), axis1=-2, axis2=-1) < 0
    assert 0.35 < falls.mean() < 0.5  # it lowers stiffness; lognormal: raises slightly more often
    assert (lam.min(-1) < np.linalg.eigvalsh(k0).min(-1)).mean() > 0.5  # smallest eigenvalue falls
    small = jax.vmap(lambda k: _sample_p(k, theta_p, 0.01 * mean, "log_spd", 1))(
        jax.random.split(jax.random.key(7), 4000))[:, 0]
    diag_std = np.asarray(small[..., 0, 0]).std(0)
    np.testing.assert_allclose(diag_std, 0.01 * np.asarray(theta_p[:, 0, 0]), rtol=0.06)  # s_rel K_00


def test_cpi2_ask_tell_keeps_theta_p_symmetric_spd():
    """float32 whatever an earlier test left jax_enable_x64 at (the draws, and so the thresholds, follow it)."""
    with jax.enable_x64(False):
        basis = make_basis(P, 1.0, 0.01, 0.02)
        n = basis.psi.shape[0]
        theta0 = CDMPParams(jax.random.normal(jax.random.key(8), (P, M)), spd(jax.random.key(9)), jnp.asarray(20.0))
        learner = cpi2(basis, n_rollouts=8, n_reuse=4, noise_model="log_spd")
        state = learner.init(theta0, hyper(xi_x=0.02, p_factor=0.3, decay=0.99))
        ask, tell = jax.jit(learner.ask), jax.jit(learner.tell)
        for it in range(6):
            params, state = ask(jax.random.key(100 + it), state)
            k_exec = np.asarray(params.theta_p, np.float64)
            np.testing.assert_array_equal(params.theta_p, jnp.swapaxes(params.theta_p, -1, -2))
            assert np.linalg.eigvalsh(k_exec).min() > 0.0
            np.testing.assert_array_equal(params.theta_p[:, :, [0, P - 1]],
                                          jnp.broadcast_to(state.theta.theta_p[jnp.array([0, P - 1])], (4, 1, 2, M, M)))
            # cost: the trace of the executed stiffness, so learning lowers it
            tr = jnp.trace(params.theta_p[:, 0], axis1=-2, axis2=-1).sum(-1)
            q = jnp.broadcast_to(tr[:, None] / n, (4, n))
            state, info = tell(state, params, q, jnp.zeros((4, n)), jnp.zeros(4))
            tp = state.theta.theta_p
            np.testing.assert_array_equal(tp, jnp.swapaxes(tp, -1, -2))
            assert float(jnp.min(jnp.linalg.eigvalsh(tp))) > 0.0
        assert int(state.n_updates) == 5
        tr0 = float(jnp.trace(theta0.theta_p, axis1=-2, axis2=-1).sum())
        assert float(jnp.trace(state.theta.theta_p, axis1=-2, axis2=-1).sum()) < 0.97 * tr0


def test_push_config_offers_every_noise_model():
    """`PushConfig.noise_model`'s choices are the learner's models (declared apart: the config imports no JAX)."""
    from experiments.pushing_task import NOISE_CHOICES
    from saphari_jax.noise import NOISE_MODELS

    assert NOISE_CHOICES == NOISE_MODELS
