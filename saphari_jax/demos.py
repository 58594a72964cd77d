"""Learning from demonstration: synthetic human-like demonstrations and the CDMP fit.

The paper initialises its policy from one kinesthetic demonstration recorded without the
object; that data is not public, so `synthetic_demos` generates human-like ones.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from saphari_jax.basis import Basis
from saphari_jax.cdmp import CDMPParams


def min_jerk(s: jax.Array) -> jax.Array:
    """Minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 of the phase s in [0, 1] (clipped)."""
    s = jnp.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def synthetic_demos(
    key: jax.Array,
    t: jax.Array,
    x_start: jax.Array,
    x_goal: jax.Array,
    n_demos: int = 1,
    t_start: float = 0.5,
    t_move: float = 4.5,
    timing_jitter: float = 0.1,
    lateral_std: float = 0.005,
    tremor_std: float = 0.0005,
) -> jax.Array:
    """Human-like reaching demonstrations from x_start to x_goal.

    Each demonstration is a minimum-jerk reach starting at about `t_start` and lasting
    about `t_move` seconds (each jittered by a relative `timing_jitter`), plus a smooth
    bell-shaped lateral deviation (std `lateral_std` m, zero at both ends) and a small
    smoothed tremor (std `tremor_std` m).

    Args:
      key: PRNG key.
      t: (N,) s, sample times.
      x_start, x_goal: (m,) m.
      n_demos: D >= 1.

    Returns:
      (D, N, m) positions in m.
    """
    if n_demos < 1:
        raise ValueError(f"synthetic_demos: n_demos={n_demos}; allowed: >= 1")
    if not (t_move > 0 and t_start >= 0):
        raise ValueError(f"synthetic_demos: t_move={t_move} must be > 0 s, t_start={t_start} >= 0 s")
    x_start = jnp.asarray(x_start)
    x_goal = jnp.asarray(x_goal)
    m = x_start.shape[0]

    def one(k):
        k1, k2, k3, k4 = jax.random.split(k, 4)
        jit = 1.0 + timing_jitter * jax.random.normal(k1, (2,))
        t0, dur = t_start * jit[0], t_move * jnp.clip(jit[1], 0.5, 1.5)
        s = (t - t0) / dur
        path = x_start + min_jerk(s)[:, None] * (x_goal - x_start)
        bell = jnp.sin(jnp.pi * jnp.clip(s, 0.0, 1.0)) ** 2
        lateral = bell[:, None] * lateral_std * jax.random.normal(k2, (m,))
        white = tremor_std * jax.random.normal(k3, (t.shape[0], m))
        kernel = jnp.exp(-0.5 * (jnp.arange(-25, 26) / 8.0) ** 2)
        kernel = kernel / jnp.sqrt(jnp.sum(kernel**2))
        # "full" then the centred N samples: the same as mode="same" for N >= 51, and still N
        # samples for shorter demonstrations (mode="same" would return max(N, 51))
        n = t.shape[0]
        tremor = jax.vmap(lambda w: jnp.convolve(w, kernel, mode="full")[25:25 + n], in_axes=1, out_axes=1)(white)
        del k4
        return path + lateral + bell[:, None] * tremor

    return jax.jit(jax.vmap(one))(jax.random.split(key, n_demos))  # jit: eager dispatch is slow


def fit_cdmp(
    demos: jax.Array,
    basis: Basis,
    kappa_init: float = 400.0,
    kappa_range: tuple[float, float] = (300.0, 500.0),
    kappa_v: float = 40.0,
    ridge: float = 1e-6,
    cov_reg: float = 1e-8,
) -> CDMPParams:
    """Fits CDMP parameters to demonstrations.

    Attractors: regularised least squares on eq. (7), min ||H theta_x - X||^2 +
    ridge ||theta_x||^2 over all demonstrations stacked. Stiffness in the manner of
    Calinon et al. 2010: per basis j, the h_j-weighted covariance of the demonstrations
    about the fitted path; K_j proportional to its inverse, with all eigenvalues mapped
    linearly into [kappa_min, kappa_max] (low variability -> stiff). A single
    demonstration (or no variability) gives K_j = kappa_init I.

    Args:
      demos: (D, N, m) or (N, m) positions in m, sampled at basis.t.
      basis: the temporal basis (N steps, p functions).
      kappa_init: N/m, stiffness for a single demonstration.
      kappa_range: N/m, (kappa_min, kappa_max) for several demonstrations.
      kappa_v: N s/m, damping.
      ridge: Tikhonov weight of the least squares (dimensionless, relative to H^T H).
      cov_reg: m^2, added to each covariance before inversion.

    Returns:
      `CDMPParams` with theta_x (p, m), theta_p (p, m, m).
    """
    demos = np.asarray(demos, dtype=np.float64)
    if demos.ndim == 2:
        demos = demos[None]
    n = basis.h.shape[0]
    if demos.ndim != 3 or demos.shape[1] != n:
        raise ValueError(f"fit_cdmp: demos shape {demos.shape}, expected (D, N={n}, m)")
    if not np.all(np.isfinite(demos)):
        raise ValueError("fit_cdmp: demos contain NaN or inf; every sample must be finite")
    kmin, kmax = kappa_range
    if not (0 <= kmin <= kmax) or kappa_init < 0 or kappa_v < 0:
        raise ValueError(f"fit_cdmp: kappa_range={kappa_range} must satisfy 0 <= min <= max; "
                         f"kappa_init={kappa_init} and kappa_v={kappa_v} must be >= 0")
    d, _, m = demos.shape
    h = np.asarray(basis.h, dtype=np.float64)
    p = h.shape[1]
    hh = np.tile(h, (d, 1))  # (D N, p)
    x = demos.reshape(d * n, m)
    a = hh.T @ hh
    theta_x = np.linalg.solve(a + ridge * np.trace(a) / p * np.eye(p), hh.T @ x)  # Eq. (7)

    if d == 1:
        theta_p = np.tile(kappa_init * np.eye(m), (p, 1, 1))
    else:
        dev = demos - (h @ theta_x)[None]  # (D, N, m)
        w = np.broadcast_to(h[None], (d, n, p))
        cov = np.einsum("dij,dia,dib->jab", w, dev, dev) / np.sum(w, axis=(0, 1))[:, None, None]
        prec = np.linalg.inv(cov + cov_reg * np.eye(m))
        lam, vec = np.linalg.eigh(0.5 * (prec + np.swapaxes(prec, -1, -2)))
        lo, hi = lam.min(), lam.max()
        if hi - lo <= 1e-12 * max(1.0, abs(hi)):
            lam_k = np.full_like(lam, kappa_init)
        else:
            lam_k = kmin + (lam - lo) / (hi - lo) * (kmax - kmin)
        theta_p = np.einsum("jab,jb,jcb->jac", vec, lam_k, vec)
        theta_p = 0.5 * (theta_p + np.swapaxes(theta_p, -1, -2))
    dtype = jnp.asarray(basis.h).dtype
    return CDMPParams(
        theta_x=jnp.asarray(theta_x, dtype=dtype),
        theta_p=jnp.asarray(theta_p, dtype=dtype),
        kappa_v=jnp.asarray(kappa_v, dtype=dtype),
    )
