"""Tests of saphari_jax.modulation: float64 NumPy oracle, invariants over batches, edges."""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from saphari_jax import modulation as mod
from compile_log import compiles

# Two float64 implementations of the same closed forms differ only by rounding, amplified by
# the conditioning of the KKT denominators (|P g|^2 can be ~1e-3 |g|^2 at random points).
TOL_F64 = 1e-8
# float32 JAX against the float64 oracle: ~1e-7 relative rounding per operation, amplified
# by Gamma^(-1/rho) and the 1/|P g|^2 of u*, so a few 1e-4 relative.
TOL_F32 = 2e-3
# float32 rounding of V' relative to the cancelled |grad V . M f| (eps_32 ~ 6e-8, times ~d terms
# and the mu-denominator's conditioning).
TOL_VDOT_F32 = 1e-5
# Discrete V decrease per RK4 step vs -dt gamma, relative to V + 1 (see the test).
# measured with dt = 2e-3 s: q0.999 ~ 2e-3, max ~ 9e-3 (RK4 truncation where u* is large,
# close to the degenerate set); halving dt shrinks it.
TOL_VDECREASE_Q = 5e-3
R_CHATTER = 0.03  # m
TOL_VDECREASE_MAX = 3e-2
# Gamma may undershoot 1 by RK4 truncation on the surface only (exact flow: Gamma >= 1). A
# start on the surface is a solution with Gamma = 1 identically; RK4 with |f'| dt / r ~ 0.4
# drifts off it by O(1e-3) (the surface attracts from both sides where f points inward).
TOL_SURFACE = 2e-3

A = mod.SEED_A
DT = 2e-3  # s
N_STEPS = 5000  # 10 s


# ---------------------------------------------------------------- NumPy float64 oracle


def np_frame_ellipsoid(c, a, q, margin, rot, p):
    x = rot.T @ (p - c)
    gam, grad = 0.0, np.zeros(len(p))
    for i in range(len(p)):
        ai = a[i] + margin
        gam += abs(x[i] / ai) ** (2 * q[i])
        grad[i] = 2 * q[i] * abs(x[i] / ai) ** (2 * q[i] - 1) * np.sign(x[i]) / ai
    g = rot @ grad
    return gam, g / np.linalg.norm(g)


def np_frame_cloud(pts, radius, tau, p):
    d = np.array([np.linalg.norm(p - x) for x in pts])
    w = np.exp(-(d - d.min()) / tau)
    w /= w.sum()
    d_soft = d.min() - tau * np.log(np.sum(np.exp(-(d - d.min()) / tau)))
    g = sum(w[j] * (p - pts[j]) / d[j] for j in range(len(pts)))
    return (max(d_soft, 0.0) / radius) ** 2, g / np.linalg.norm(g)


def np_basis(n):
    """Gram-Schmidt of [n, e_1, ..., e_d], keeping the d best-conditioned vectors."""
    vecs = [n / np.linalg.norm(n)]
    for e in np.eye(len(n))[np.argsort(np.abs(n))]:
        v = e - sum((e @ b) * b for b in vecs)
        if np.linalg.norm(v) > 1e-6 and len(vecs) < len(n):
            vecs.append(v / np.linalg.norm(v))
    return np.stack(vecs, axis=1)


def np_modulation(frames, p):
    """frames: list of (gamma, n, rho, velocity). Returns (M, v_o)."""
    k_obs = len(frames)
    w = np.ones(k_obs)
    for k in range(k_obs):
        for i in range(k_obs):
            if i != k:
                gi, gk = frames[i][0] - 1, frames[k][0] - 1
                w[k] *= gi / (gk + gi)
    m = np.eye(len(p))
    v_o = np.zeros(len(p))
    for k, (gam, n, rho, vel) in enumerate(frames):
        e = np_basis(n)
        d = np.diag([1 - w[k] / abs(gam) ** (1 / rho)] + [1 + w[k] / abs(gam) ** (1 / rho)] * (len(p) - 1))
        m = m @ (e @ d @ np.linalg.inv(e))
        v_o += w[k] * vel
    return m, v_o, w


def np_u_star(mf, g, n, s, beta, constraint):
    """u* by solving the KKT linear system of the respective problem with np.linalg.solve."""
    d = len(g)
    if s <= 0 and constraint != "paper_eq5":
        return np.zeros(d)
    if s <= 0:
        return np.zeros(d)
    if constraint == "blended":  # min |u|^2 + c (n^T u)^2, c = beta/(1-beta), s.t. g^T u = -s
        w = np.eye(d) + beta / (1 - beta) * np.outer(n, n)
        kkt = np.block([[w, g[:, None]], [g[None, :], np.zeros((1, 1))]])
        return np.linalg.solve(kkt, np.concatenate([np.zeros(d), [-s]]))[:d]
    kkt = np.block([[np.eye(d), g[:, None], n[:, None]],
                    [g[None, :], np.zeros((1, 2))], [n[None, :], np.zeros((1, 2))]])
    rhs_n = 0.0 if constraint == "tangent_u" else -(n @ mf)  # paper_eq5: n^T f' = 0
    return np.linalg.solve(kkt, np.concatenate([np.zeros(d), [-s, rhs_n]]))[:d]


def _random_scene(rng):
    def rot(rng):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        return q
    ell = [dict(c=rng.uniform(-0.5, 0.5, 3), a=rng.uniform(0.05, 0.2, 3), q=rng.choice([1.0, 1.5, 2.0], 3),
                margin=rng.uniform(0, 0.02), rho=rng.uniform(0.5, 3.0), v=rng.normal(size=3) * 0.1, R=rot(rng))
           for _ in range(2)]
    cloud = dict(pts=rng.uniform(-0.1, 0.1, (20, 3)) + np.array([0.6, 0.6, 0.0]), radius=0.05, tau=0.01,
                 rho=1.5, v=np.array([0.0, 0.05, 0.0]))
    obstacles = (
        mod.stack([mod.ellipsoid(e["c"], e["a"], e["q"], e["rho"], e["margin"], e["v"], e["R"]) for e in ell]),
        mod.point_cloud(cloud["pts"], cloud["radius"], cloud["rho"], cloud["tau"], cloud["v"]),
    )
    return ell, cloud, obstacles


def _np_frames(ell, cloud, p):
    out = []
    for e in ell:
        gam, n = np_frame_ellipsoid(e["c"], e["a"], e["q"], e["margin"], e["R"], p)
        out.append((gam, n, e["rho"], e["v"]))
    gam, n = np_frame_cloud(cloud["pts"], cloud["radius"], cloud["tau"], p)
    out.append((gam, n, cloud["rho"], cloud["v"]))
    return out


def _sample_outside(rng, ell, cloud, n):
    pts = []
    while len(pts) < n:
        p = rng.uniform(-0.8, 0.9, 3)
        if all(fr[0] > 1.01 for fr in _np_frames(ell, cloud, p)):
            pts.append(p)
    return np.array(pts)


@pytest.mark.parametrize("x64", [True, False])
def test_modulation_and_u_star_match_numpy_oracle(x64):
    rng = np.random.default_rng(0)
    ell, cloud, _ = _random_scene(rng)
    pts = _sample_outside(rng, ell, cloud, 64)
    p_mat = np.linalg.solve(np.kron(A.T, np.eye(3)) + np.kron(np.eye(3), A.T), -np.eye(3).ravel()).reshape(3, 3)
    gp = dict(gamma1=0.5, a=1.0, b=1.0)
    with jax.enable_x64(x64):
        _, _, obstacles = _random_scene(np.random.default_rng(0))
        a_j = jnp.asarray(A)
        p_j = mod.solve_lyapunov(a_j)
        v = mod.quadratic_lyapunov(p_j, jnp.zeros(3))
        params = mod.gamma_params(**gp)
        m_fn = jax.jit(jax.vmap(lambda p: mod.modulation_matrix(obstacles, p)))
        m_j = np.asarray(m_fn(jnp.asarray(pts)))
        u_j = {}
        for c in mod.CONSTRAINTS:
            fn = jax.jit(jax.vmap(lambda p: mod.optimal_velocity(
                a_j @ p, obstacles, p, jax.grad(v)(p), jnp.zeros(3), params, constraint=c)[1].u))
            u_j[c] = np.asarray(fn(jnp.asarray(pts)))
    tol = TOL_F64 if x64 else TOL_F32
    np.testing.assert_allclose(np.asarray(p_j), p_mat, rtol=tol, atol=tol * np.abs(p_mat).max())
    n_active = 0
    for i, p in enumerate(pts):
        fr = _np_frames(ell, cloud, p)
        m, v_o, w = np_modulation(fr, p)
        np.testing.assert_allclose(m_j[i], m, rtol=tol, atol=tol)
        f = A @ p
        mf = m @ (f - v_o) + v_o
        g = 2 * p_mat @ p
        k = int(np.argmin([x[0] for x in fr]))
        gam_k, n, rho_k, vel_k = fr[k]
        beta = w[k] / gam_k ** (1 / rho_k)
        r = np.linalg.norm(p)
        s = min(gp["gamma1"], gp["a"] * (1 - np.exp(-gp["b"] * r))) + g @ mf
        n_active += s > 0
        for c in mod.CONSTRAINTS:
            mf_c = mf if c != "paper_eq5" else mf - vel_k  # eq. (5) in the obstacle frame
            u = np_u_star(mf_c, g, n, s, beta, c)
            scale = max(np.linalg.norm(u), np.linalg.norm(mf), 1e-3)
            np.testing.assert_allclose(u_j[c][i], u, rtol=0, atol=tol * scale * 10, err_msg=c)
    assert n_active >= 10  # the comparison exercises the active branch


def test_kkt_identities_eq5_versus_tangent():
    """Eq. (5) gives n^T f' = 0 (not n^T u = 0); tangent_u gives n^T u = 0; both V' = -gamma."""
    g = np.array([1.0, 2.0, -0.5])
    n = np.array([0.6, 0.0, 0.8])
    mf = np.array([0.3, -0.2, 0.4])
    gam = 0.7
    for c, check in (("paper_eq5", lambda u: n @ (mf + u)), ("tangent_u", lambda u: n @ u)):
        u, active, s, _ = mod.optimal_correction(jnp.asarray(mf), jnp.asarray(g), jnp.asarray(n),
                                                 jnp.asarray(gam), constraint=c)
        u = np.asarray(u)
        assert bool(active)
        assert abs(check(u)) < 1e-5, c
        assert abs(g @ (mf + u) + gam) < 1e-5, c
    with pytest.raises(ValueError, match="constraint"):
        mod.optimal_correction(jnp.asarray(mf), jnp.asarray(g), jnp.asarray(n), jnp.asarray(gam), constraint="x")


# ---------------------------------------------------------------- seed example over a batch


@pytest.fixture(scope="module")
def seed_batch():
    a = jnp.asarray(A)
    p_hat = jnp.zeros(3)
    obs = mod.sphere(mod.SEED_CENTER, mod.SEED_RADIUS)
    f = mod.linear_ds(a, p_hat)
    v = mod.quadratic_lyapunov(mod.solve_lyapunov(a), p_hat)
    params = mod.gamma_params()
    key = jax.random.PRNGKey(1)
    p0 = jax.random.uniform(key, (1400, 3), minval=-0.6, maxval=0.6)
    g0 = np.asarray(jax.vmap(lambda p: mod.frames(obs, p).gamma[0])(p0))
    p0 = np.asarray(p0)[g0 > 1.0][:1000]
    mod.check_outside(obs, p0)
    plain = jax.jit(jax.vmap(lambda x: mod.integrate(mod.modulated_field(f, obs), x, DT, N_STEPS)[1]))
    opt = jax.jit(jax.vmap(lambda x: mod.integrate(mod.optimal_field(f, obs, v, p_hat, params), x, DT, N_STEPS)[1]))
    ps_plain = plain(jnp.asarray(p0))
    ps_opt = opt(jnp.asarray(p0))
    info = jax.jit(jax.vmap(jax.vmap(lambda p: mod.optimal_velocity(f(p), obs, p, jax.grad(v)(p), p_hat, params)[1])))
    return dict(obs=obs, f=f, v=v, params=params, p0=p0, plain=ps_plain, opt=ps_opt, info=info(ps_opt))


def test_batch_never_crosses_surface(seed_batch):
    assert seed_batch["p0"].shape[0] >= 1000
    gam = jax.vmap(jax.vmap(lambda p: mod.frames(seed_batch["obs"], p).gamma[0]))
    for key in ("plain", "opt"):
        ps = seed_batch[key]
        assert np.all(np.isfinite(np.asarray(ps))), key
        assert float(jnp.min(gam(ps))) >= 1.0, key


def test_plain_does_not_converge_optimal_does(seed_batch):
    final_plain = np.linalg.norm(np.asarray(seed_batch["plain"][:, -1]), axis=1)
    tail_opt = np.linalg.norm(np.asarray(seed_batch["opt"][:, -500:]), axis=2).max(axis=1)  # last 1 s
    assert np.mean(final_plain > 5e-3) > 0.99  # on the periodic orbit (|p| >= 0.011 there)
    assert np.max(tail_opt) < 0.05
    assert np.median(tail_opt) < 2e-3


def test_equilibrium_unchanged():
    a = jnp.asarray(A)
    obs = mod.sphere(mod.SEED_CENTER, mod.SEED_RADIUS)
    f = mod.linear_ds(a, jnp.zeros(3))
    v = mod.quadratic_lyapunov(mod.solve_lyapunov(a), jnp.zeros(3))
    z = jnp.zeros(3)
    assert np.allclose(mod.modulated_velocity(f(z), obs, z), 0.0)
    fp, info = mod.optimal_velocity(f(z), obs, z, jax.grad(v)(z), z, mod.gamma_params())
    assert np.allclose(fp, 0.0) and not bool(info.active)


def test_lyapunov_decrease_where_active(seed_batch):
    info = seed_batch["info"]
    active = np.asarray(info.active) & ~np.asarray(info.degenerate)
    assert active.mean() > 0.05
    # the closed form meets V' <= -gamma exactly; float32 rounding of V' = grad V . f' is
    # relative to the cancelled products |grad V| (|M f| + |u|), |grad V| up to ~1e4 here
    viol = np.asarray(info.v_dot + info.gamma)[active]
    ps, f, obs = seed_batch["opt"], seed_batch["f"], seed_batch["obs"]
    g = np.linalg.norm(np.asarray(jax.vmap(jax.vmap(jax.grad(seed_batch["v"])))(ps)), axis=-1)
    mf = np.linalg.norm(np.asarray(jax.jit(jax.vmap(jax.vmap(lambda p: mod.modulated_velocity(f(p), obs, p))))(ps)), axis=-1)
    scale = (g * (mf + np.linalg.norm(np.asarray(info.u), axis=-1)))[active] + 1.0
    assert np.max(viol / scale) < TOL_VDOT_F32
    # along the integrated trajectories: V_{k+1} - V_k <= -dt gamma up to RK4 / chattering error
    vt = np.asarray(jax.vmap(jax.vmap(seed_batch["v"]))(seed_batch["opt"]))
    dv = np.diff(vt, axis=1)
    # at the goal gamma ~ |p| while V ~ |p|^2: the field is finite-time convergent (not
    # Lipschitz) and RK4 chatters in a ball of radius ~ |u| dt ~ 1e-2 m; judged outside it
    far = np.linalg.norm(np.asarray(ps), axis=-1) > R_CHATTER
    both = active[:, :-1] & active[:, 1:] & far[:, :-1]
    g = np.minimum(np.asarray(info.gamma)[:, :-1], np.asarray(info.gamma)[:, 1:])
    # relative to V: float32 rounding of V (~1e-7 V) plus RK4 truncation and the chattering
    # of the finite-time convergent gamma (linear in |p - p_hat|) at the goal
    err = ((dv + DT * g) / (vt[:, :-1] + 1.0))[both]
    print("relative V-decrease error: q0.999 %.3g max %.3g" % (np.quantile(err, 0.999), np.max(err)))
    assert np.quantile(err, 0.999) < TOL_VDECREASE_Q
    assert np.max(err) < TOL_VDECREASE_MAX
    assert np.all(vt[:, -1] < vt[:, 0])


# ---------------------------------------------------------------- edges


def _flows(obstacles, p0, t_final=2.0, dt=DT):
    a = jnp.asarray(A)
    f = mod.linear_ds(a, jnp.zeros(3))
    v = mod.quadratic_lyapunov(mod.solve_lyapunov(a), jnp.zeros(3))
    n = int(t_final / dt)
    plain = jax.vmap(lambda x: mod.integrate(mod.modulated_field(f, obstacles), x, dt, n))
    opt = jax.vmap(lambda x: mod.integrate(mod.optimal_field(f, obstacles, v, jnp.zeros(3), mod.gamma_params()), x, dt, n))
    return jax.jit(plain)(p0), jax.jit(opt)(p0)


def _min_gamma(obstacles, ts, ps):
    fn = jax.vmap(jax.vmap(lambda t, p: jnp.min(mod.frames(obstacles, p, t).gamma), in_axes=(0, 0)), in_axes=(0, 0))
    return float(jnp.min(fn(ts, ps)))


def test_start_on_surface_slides_on_it():
    obs = mod.sphere(mod.SEED_CENTER, mod.SEED_RADIUS)
    dirs = np.random.default_rng(2).normal(size=(50, 3))
    p0 = mod.SEED_CENTER + mod.SEED_RADIUS * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    mod.check_outside(obs, p0)  # on the surface is allowed
    # sliding on the curved surface is resolved with a finer step (|u| dt / r small)
    for ts, ps in _flows(obs, jnp.asarray(p0), t_final=1.0, dt=5e-4):
        assert np.all(np.isfinite(np.asarray(ps)))
        assert _min_gamma(obs, ts, ps) >= 1.0 - TOL_SURFACE


def test_start_inside_and_goal_inside_raise():
    obs = mod.sphere(mod.SEED_CENTER, mod.SEED_RADIUS)
    with pytest.raises(ValueError, match="inside obstacle 0"):
        mod.check_outside(obs, np.array([[0.5, 0.5, 0.5], mod.SEED_CENTER + 0.01]))
    with pytest.raises(ValueError, match="goal"):
        mod.check_goal(obs, mod.SEED_CENTER)
    with pytest.raises(ValueError, match="goal"):
        mod.check_goal(obs, mod.SEED_CENTER + np.array([mod.SEED_RADIUS, 0, 0]))  # on the surface
    mod.check_goal(obs, np.zeros(3))


def test_overlapping_and_moving_obstacles_not_penetrated():
    overl = mod.stack([mod.sphere([0.2, 0.01, 0.1], 0.1), mod.sphere([0.28, 0.05, 0.1], 0.08, rho=2.0)])
    moving = mod.sphere([0.5, 0.0, 0.1], 0.1, velocity=[-0.1, 0.0, 0.0])
    cloud = mod.point_cloud(np.random.default_rng(3).uniform(-0.05, 0.05, (30, 3)) + [0.2, 0.2, 0.0], 0.04)
    rng = np.random.default_rng(4)
    for obstacles in (overl, moving, (overl, cloud)):
        cand = rng.uniform(-0.6, 0.6, (400, 3))
        g = np.asarray(jax.vmap(lambda p: jnp.min(mod.frames(obstacles, p).gamma))(jnp.asarray(cand)))
        p0 = jnp.asarray(cand[g > 1.0][:100])
        mod.check_outside(obstacles, p0)
        for ts, ps in _flows(obstacles, p0, t_final=1.0):
            assert np.all(np.isfinite(np.asarray(ps)))
            assert _min_gamma(obstacles, ts, ps) >= 1.0 - TOL_SURFACE


def test_degenerate_grad_v_parallel_to_normal_is_finite():
    obs = mod.sphere([0.3, 0.0, 0.0], 0.1)
    p = jnp.array([0.2, 0.0, 0.0])  # on the surface, grad V = 2 p parallel to n = -e_x
    f_p = jnp.array([-1.0, 0.0, 0.0])
    fp, info = mod.optimal_velocity(f_p, obs, p, 2 * p, jnp.zeros(3), mod.gamma_params())
    assert bool(info.degenerate)
    assert np.all(np.isfinite(np.asarray(fp)))
    assert abs(float(fp[0])) < 1e-6  # normal velocity still vanishes: impenetrability kept
    with jax.enable_x64(True):  # close to the degenerate set |u| stays bounded
        p = jnp.array([0.2, 1e-4, 0.0])
        n = jnp.array([-1.0, 1e-3, 0.0]) / jnp.sqrt(1 + 1e-6)
        for c in mod.CONSTRAINTS:
            u, *_ = mod.optimal_correction(f_p, 2 * p, n, jnp.asarray(0.5), constraint=c)
            assert np.all(np.isfinite(np.asarray(u))) and float(jnp.linalg.norm(u)) < 1e4


@pytest.mark.parametrize(
    "make, field",
    [
        # a concrete wrong scalar is refused by the constructor already, naming its argument
        (lambda: mod.sphere([0, 0, 0], -0.1), "^sphere: radius="),
        (lambda: mod.sphere([0, 0, 0], 0.1, rho=0.0), "^sphere: rho="),
        (lambda: mod.sphere([0, 0, 0], 0.1, margin=-1.0), "^sphere: margin="),
        (lambda: mod.ellipsoid([0, 0, 0], 0.1, power=0.5), "^ellipsoid: power="),
        (lambda: mod.sphere([0, 0, 0], 0.1)._replace(radii=-0.1 * jnp.ones(3)), "Obstacle.radii"),
        (lambda: mod.sphere([0, 0, 0], 0.1)._replace(rho=jnp.asarray(0.0)), "Obstacle.rho"),
        (lambda: mod.sphere([0, 0, 0], 0.1)._replace(velocity=jnp.zeros(2)), "Obstacle.velocity"),
        (lambda: mod.sphere([0, 0, 0], 0.1)._replace(rotation=2 * jnp.eye(3)), "Obstacle.rotation"),
        (lambda: mod.point_cloud(np.zeros((4, 3)), -0.1), "^point_cloud: radius="),
        (lambda: mod.point_cloud(np.zeros((4, 3)), 0.1)._replace(radius=jnp.asarray(-0.1)), "PointCloud.radius"),
        (lambda: mod.point_cloud(np.zeros(3), 0.1), "PointCloud.points"),
    ],
)
def test_bad_inputs_raise(make, field):
    with pytest.raises(ValueError, match=field):
        mod.validate_obstacle(make(), 3)


def test_dimension_mismatch_and_hurwitz():
    with pytest.raises(ValueError, match="Obstacle.center"):
        mod.validate_obstacle(mod.sphere([0, 0], 0.1), 3)
    with pytest.raises(ValueError, match="Hurwitz"):
        mod.check_hurwitz(np.eye(3))
    mod.check_hurwitz(A)
    p_mat = np.asarray(mod.solve_lyapunov(jnp.asarray(A)))
    assert np.all(np.linalg.eigvalsh(p_mat) > 0)


def test_new_obstacle_data_does_not_recompile():
    fn = jax.jit(lambda obs, p: mod.modulated_velocity(-p, obs, p))
    with compiles() as first:
        jax.block_until_ready(fn(mod.sphere([0.2, 0.0, 0.0], 0.1), jnp.ones(3)))
    obs, p = mod.sphere([0.3, 0.1, 0.0], 0.05, rho=2.0, margin=0.01), jnp.ones(3) * 0.5
    with compiles() as again:
        jax.block_until_ready(fn(obs, p))
    assert first.backend >= 1 and again.backend == 0 and not again.logged, again.logged


def test_gamma_fn_footnote():
    params = mod.gamma_params(0.5, 1.0, 2.0)
    p_hat = jnp.array([0.1, 0.0, 0.0])
    assert float(mod.gamma_fn(p_hat, p_hat, params)) == 0.0
    p = jnp.array([0.4, 0.0, 0.0])
    assert np.isclose(float(mod.gamma_fn(p, p_hat, params)), min(0.5, 1 - np.exp(-0.6)), rtol=1e-6)


def test_experiment_smoke(tmp_path):
    from experiments import modulation as exp

    parser = argparse.ArgumentParser()
    exp.add_arguments(parser)
    args = parser.parse_args(["--out", str(tmp_path), "--t-final", "1.0", "--dt", "2e-3", "--start", "0.3", "0.1", "0.2"])
    assert exp.main(args) == 0
    for name in ("fig1a.png", "fig1b.png", "metrics.json"):
        assert (tmp_path / name).exists()
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["plain"]["min_distance_to_surface"] > 0 and len(m["optimal"]["V"]) > 10
