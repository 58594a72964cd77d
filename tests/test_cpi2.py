"""C-PI2 against a loop-by-loop float64 oracle, plus its invariants."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import oracle
from saphari_jax.basis import make_basis
from saphari_jax.cdmp import CDMPParams
from saphari_jax.costs import path_cost
from saphari_jax.cpi2 import cpi2, hyper
from saphari_jax.noise import NOISE_MODELS

# float32 sums of N ~ 100 costs of magnitude ~1 and weights in [0, 1]: a few ulp per
# term; 1e-4 relative leaves room for the exp() of eq. (17) without hiding real errors.
RTOL = 1e-4
P, M, N = 6, 3, 100


def random_theta(key, p=P, m=M):
    k1, k2 = jax.random.split(key)
    a = jax.random.normal(k2, (p, m, m))
    theta_p = 50.0 * a @ jnp.swapaxes(a, -1, -2) + 300.0 * jnp.eye(m)
    return CDMPParams(jax.random.normal(k1, (p, m)), theta_p, jnp.asarray(20.0))


def random_costs(key, k):
    k1, k2, k3 = jax.random.split(key, 3)
    return (jax.random.uniform(k1, (k, N)), 0.1 * jax.random.uniform(k2, (k, N)),
            5.0 * jax.random.uniform(k3, (k,)))


@pytest.fixture(scope="module")
def basis():
    return make_basis(P, 1.0, 0.01, 0.02)


def test_path_cost_matches_oracle():
    q, c, phi = (np.asarray(a[0], np.float64) for a in random_costs(jax.random.key(0), 1))
    got = jax.jit(path_cost)(q.astype(np.float32), c.astype(np.float32), np.float32(phi))
    np.testing.assert_allclose(got, oracle.path_cost(q, c, phi), rtol=RTOL)


@pytest.mark.parametrize("noise_model", NOISE_MODELS)
def test_tell_matches_oracle(basis, noise_model):
    k = 8
    learner = cpi2(basis, n_rollouts=k, n_reuse=0, noise_model=noise_model, fixed_ends=False)
    theta = random_theta(jax.random.key(1))
    state = learner.init(theta, hyper(xi_x=0.1, p_factor=0.05, h_lambda=7.0))
    params, state = jax.jit(learner.ask)(jax.random.key(2), state)
    q, c, phi = random_costs(jax.random.key(3), k)
    new, info = jax.jit(learner.tell)(state, params, q, c, phi)
    eps_x = np.asarray(params.theta_x[:, 0] - theta.theta_x, np.float64)
    eps_p = np.asarray(params.theta_p[:, 0] - theta.theta_p, np.float64)
    dx, dp, prob = oracle.cpi2_update(np.asarray(q, np.float64), np.asarray(c, np.float64),
                                      np.asarray(phi, np.float64), eps_x, eps_p,
                                      np.asarray(basis.psi, np.float64), 7.0)
    np.testing.assert_allclose(info.prob, prob, rtol=RTOL, atol=1e-6)
    np.testing.assert_allclose(new.theta.theta_x - theta.theta_x, dx, rtol=RTOL, atol=1e-6)
    np.testing.assert_allclose(new.theta.theta_p - theta.theta_p, dp, rtol=RTOL, atol=1e-3)
    assert bool(info.updated)


def test_reuse_keeps_best_and_reexpresses_noise(basis):
    learner = cpi2(basis, n_rollouts=10, n_reuse=5, fixed_ends=False)
    theta = random_theta(jax.random.key(4))
    state = learner.init(theta, hyper(xi_x=0.1, p_factor=0.05))
    ask, tell = jax.jit(learner.ask), jax.jit(learner.tell)
    batches = []
    for it in range(3):
        params, state_a = ask(jax.random.key(10 + it), state)
        costs = random_costs(jax.random.key(20 + it), 5)
        theta_before = state.theta
        state, info = tell(state_a, params, *costs)
        batches.append((params, costs, theta_before, info))
    # first tell only fills the buffer; second and third update
    assert [bool(b[3].updated) for b in batches] == [False, True, True]
    # after the second tell the buffer holds the best 5 of the 10 rollouts of update 2
    p1, c1, _, _ = batches[0]
    p2, c2, theta2, info2 = batches[1]
    q_all = np.concatenate([np.asarray(c1[0]), np.asarray(c2[0])])
    ctrl_all = np.concatenate([np.asarray(c1[1]), np.asarray(c2[1])])
    phi_all = np.concatenate([np.asarray(c1[2]), np.asarray(c2[2])])
    totals = np.array([oracle.path_cost(q_all[k], ctrl_all[k], phi_all[k])[0] for k in range(10)])
    best = np.sort(np.argsort(totals)[:5])
    # the third update must equal the oracle on [best 5 of update 2, 5 new], noise
    # re-expressed relative to the parameters after update 2
    p3, c3, theta3, info3 = batches[2]
    ex_all = np.concatenate([np.asarray(p1.theta_x[:, 0]), np.asarray(p2.theta_x[:, 0])])
    ep_all = np.concatenate([np.asarray(p1.theta_p[:, 0]), np.asarray(p2.theta_p[:, 0])])
    order = np.argsort(totals)[:5]
    ex = np.concatenate([ex_all[order], np.asarray(p3.theta_x[:, 0])]) - np.asarray(theta3.theta_x)
    ep = np.concatenate([ep_all[order], np.asarray(p3.theta_p[:, 0])]) - np.asarray(theta3.theta_p)
    q = np.concatenate([q_all[order], np.asarray(c3[0])])
    ctrl = np.concatenate([ctrl_all[order], np.asarray(c3[1])])
    phi = np.concatenate([phi_all[order], np.asarray(c3[2])])
    dx, dp, _ = oracle.cpi2_update(q, ctrl, phi, ex, ep, np.asarray(basis.psi, np.float64), 10.0)
    np.testing.assert_allclose(state.theta.theta_x - theta3.theta_x, dx, rtol=RTOL, atol=1e-5)
    np.testing.assert_allclose(state.theta.theta_p - theta3.theta_p, dp, rtol=RTOL, atol=1e-3)
    assert len(set(best.tolist())) == 5


@pytest.mark.parametrize("noise_model", NOISE_MODELS)
def test_invariants_over_many_draws(basis, noise_model):
    learner = cpi2(basis, n_rollouts=10, n_reuse=5, noise_model=noise_model)
    theta = random_theta(jax.random.key(5))
    state0 = learner.init(theta, hyper(xi_x=0.05, p_factor=0.3, decay=0.9))

    def run(key):
        def body(state, k):
            ka, kc = jax.random.split(k)
            params, state = learner.ask(ka, state)
            k_t = jnp.einsum("ij,ktjab->ktiab", basis.h, params.theta_p)  # K(t) of every rollout
            state, info = learner.tell(state, params, *random_costs(kc, 5))
            return state, (info, jnp.min(jnp.linalg.eigvalsh(k_t)),
                           jnp.linalg.eigvalsh(params.theta_p - state0.theta.theta_p[None, None]))
        return jax.lax.scan(body, state0, jax.random.split(key, 40))

    state, (info, kmin, eps_eig) = jax.jit(run)(jax.random.key(6))
    np.testing.assert_allclose(jnp.sum(info.prob, axis=1)[1:], 1.0, rtol=1e-5)  # every step i
    assert float(jnp.min(kmin)) >= 0.0  # every executed K(t) is PSD
    assert float(jnp.min(jnp.linalg.eigvalsh(state.theta.theta_p))) >= 0.0
    assert bool(jnp.all(state.theta.theta_p == jnp.swapaxes(state.theta.theta_p, -1, -2)))
    for a, b in ((state.theta.theta_x, state0.theta.theta_x), (state.theta.theta_p, state0.theta.theta_p)):
        np.testing.assert_array_equal(a[0], b[0])  # first and last basis never change
        np.testing.assert_array_equal(a[-1], b[-1])
    n_upd = np.asarray(info.updated).cumsum()
    np.testing.assert_allclose(info.xi_x[1:], 0.05 * 0.9 ** n_upd[:-1], rtol=1e-5)  # decay
    assert int(state.n_updates) == 39 and int(state.n_rollouts) == 200
    if noise_model == "psd":
        # the paper's noise: every draw PSD, so the first update delta_p is PSD too
        assert float(jnp.min(eps_eig[0])) >= -1e-3
        assert float(jnp.min(jnp.linalg.eigvalsh(info.delta_p[1]))) >= -1e-3
    else:
        # sym_proj can lower stiffness: some draws have negative eigenvalues
        assert float(jnp.min(eps_eig)) < 0.0


def test_nan_costs_never_reach_theta(basis):
    learner = cpi2(basis, n_rollouts=6, n_reuse=0)
    state = learner.init(random_theta(jax.random.key(7)))
    params, state = learner.ask(jax.random.key(8), state)
    q, c, phi = random_costs(jax.random.key(9), 6)
    q = q.at[1, 3].set(jnp.nan)
    phi = phi.at[4].set(jnp.inf)
    new, info = jax.jit(learner.tell)(state, params, q, c, phi)
    assert int(info.n_bad) == 2
    np.testing.assert_array_equal(info.prob[1], 0.0)
    np.testing.assert_array_equal(info.prob[4], 0.0)
    assert bool(jnp.all(jnp.isfinite(new.theta.theta_x))) and bool(jnp.all(jnp.isfinite(new.theta.theta_p)))
    # all rollouts bad: no update at all
    new2, info2 = jax.jit(learner.tell)(state, params, q * jnp.nan, c, phi)
    np.testing.assert_array_equal(new2.theta.theta_x, state.theta.theta_x)


def test_equal_costs_give_uniform_weights(basis):
    learner = cpi2(basis, n_rollouts=4, n_reuse=0)
    state = learner.init(random_theta(jax.random.key(11)))
    params, state = learner.ask(jax.random.key(12), state)
    ones = jnp.ones((4, N))
    _, info = learner.tell(state, params, ones, ones, jnp.ones(4))
    np.testing.assert_allclose(info.prob, 0.25, rtol=1e-6)


def test_no_recompile_on_new_data_and_noise_scale(basis):
    learner = cpi2(basis, n_rollouts=10, n_reuse=5)
    traces = []

    @jax.jit
    def step(state, key):
        traces.append(1)
        params, state = learner.ask(key, state)
        return learner.tell(state, params, *random_costs(key, 5))[0]

    theta = random_theta(jax.random.key(13))
    s1 = step(learner.init(theta, hyper(xi_x=0.01)), jax.random.key(1))
    s2 = step(learner.init(theta, hyper(xi_x=0.05, p_factor=0.1, decay=0.5, h_lambda=3.0)), jax.random.key(2))
    step(s2, jax.random.key(3))
    assert len(traces) == 1
    del s1


def test_optax_chain_applies_delta(basis):
    """optax.scale(0.5) halves the identity update; momentum keeps theta_p PSD."""
    theta = random_theta(jax.random.key(14))
    out = {}
    for name, opt in (("id", None), ("half", optax.scale(0.5)), ("mom", optax.trace(0.9))):
        learner = cpi2(basis, n_rollouts=6, n_reuse=0, optimizer=opt)
        state = learner.init(theta, hyper(xi_x=0.1))
        params, state = learner.ask(jax.random.key(15), state)
        new, _ = learner.tell(state, params, *random_costs(jax.random.key(16), 6))
        out[name] = new.theta
    np.testing.assert_allclose(out["half"].theta_x - theta.theta_x,
                               0.5 * (out["id"].theta_x - theta.theta_x), rtol=1e-5, atol=1e-7)
    assert float(jnp.min(jnp.linalg.eigvalsh(out["mom"].theta_p))) >= 0.0


@pytest.mark.parametrize("field,bad", [
    ("theta_x", lambda t: t._replace(theta_x=t.theta_x[:, :2])),
    ("theta_x", lambda t: t._replace(theta_x=t.theta_x.astype(jnp.int32))),
    ("theta_p", lambda t: t._replace(theta_p=t.theta_p.at[1, 0, 1].add(10.0))),
    ("theta_p", lambda t: t._replace(theta_p=t.theta_p.at[2].set(-jnp.eye(3)))),
    ("theta_x", lambda t: t._replace(theta_x=t.theta_x.at[0, 0].set(jnp.nan))),
    ("kappa_v", lambda t: t._replace(kappa_v=jnp.asarray(-1.0))),
])
def test_bad_params_raise(basis, field, bad):
    learner = cpi2(basis)
    with pytest.raises(ValueError, match=field):
        learner.init(bad(random_theta(jax.random.key(17))))


@pytest.mark.parametrize("field,kw", [("xi_x", dict(xi_x=-0.01)), ("p_factor", dict(p_factor=float("nan"))),
                                      ("decay", dict(decay=1.5)), ("h_lambda", dict(h_lambda=0.0))])
def test_bad_hyper_raise(basis, field, kw):
    with pytest.raises(ValueError, match=field):
        cpi2(basis).init(random_theta(jax.random.key(18)), hyper(**kw))


def test_bad_structure_raise(basis):
    with pytest.raises(ValueError, match="n_reuse"):
        cpi2(basis, n_rollouts=4, n_reuse=5)
    with pytest.raises(ValueError, match="noise_model"):
        cpi2(basis, noise_model="gaussian")
    with pytest.raises(ValueError, match="n_rollouts"):
        cpi2(basis, n_rollouts=1, n_reuse=0)


def test_per_step_noise_matches_oracle(basis):
    """Noise redrawn every step (T = N): eps_{t_i, j}^k enters eq. (18) at its own i."""
    k = 4
    learner = cpi2(basis, n_rollouts=k, n_reuse=0, per_step_noise=True, fixed_ends=False)
    theta = random_theta(jax.random.key(21))
    state = learner.init(theta, hyper(xi_x=0.1, p_factor=0.05))
    params, state = learner.ask(jax.random.key(22), state)
    assert params.theta_x.shape == (k, N, P, M)
    q, c, phi = random_costs(jax.random.key(23), k)
    new, _ = jax.jit(learner.tell)(state, params, q, c, phi)
    ex = np.asarray(params.theta_x - theta.theta_x, np.float64)
    ep = np.asarray(params.theta_p - theta.theta_p, np.float64)
    dx, dp, _ = oracle.cpi2_update(*(np.asarray(a, np.float64) for a in (q, c, phi)), ex, ep,
                                   np.asarray(basis.psi, np.float64), 10.0, per_step=True)
    np.testing.assert_allclose(new.theta.theta_x - theta.theta_x, dx, rtol=RTOL, atol=1e-6)
    np.testing.assert_allclose(new.theta.theta_p - theta.theta_p, dp, rtol=RTOL, atol=1e-3)
