"""Exploration noise for C-PI2: Gaussian attractor noise and symmetric PSD stiffness noise.

Three stiffness noise models (`NOISE_MODELS`):

* "psd" (the paper's, default): eps^P = s / sqrt(2m) G G^T with G ~ N(0, 1)^(m x m), a
  scaled Wishart draw, so that the diagonal entries have standard deviation s. Every
  sample is symmetric PSD, so theta^P + eps^P stays PSD, but its mean is
  s sqrt(m/2) I > 0: this model can only ever raise stiffness.
* "sym_proj": eps^P = s (G + G^T) / 2 (symmetric, zero mean, diagonal std s), and the
  perturbed matrix is projected onto the PSD cone, eps^P := proj(theta^P + eps^P) -
  theta^P. It can lower stiffness as well as raise it; every executed K(t) stays
  symmetric PSD and, because C-PI2's update is a convex combination of executed
  parameters, so does theta^P.
* "log_spd" (a diagnostic): log-Euclidean noise, theta^P + eps^P = K^{1/2} expm(S) K^{1/2}
  with K = theta^P_j (m, m) N/m and S = s_rel (G + G^T) / 2 dimensionless, s_rel = s / (mean
  eigenvalue of K), so for small s_rel entry ii has standard deviation s K_ii / mean
  eigenvalue (s where K is isotropic).
  Zero mean in log space (E[log det] unchanged): it can lower stiffness as well as raise
  it, and theta^P + eps^P stays SPD wherever K is, with no projection.

The standard deviation of stiffness noise for basis j is `p_factor * p_scale_j`, with
`p_scale_j` the mean eigenvalue of the initial theta^P_j (the paper: 2 % of the initial
stiffness). Both standard deviations decay as decay^n_updates.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from saphari_jax import _checks as chk

NOISE_MODELS = ("psd", "sym_proj", "log_spd")


def psd_project(k: jax.Array, floor: float = 0.0) -> jax.Array:
    """Nearest symmetric matrix with eigenvalues >= floor (Frobenius norm): (..., m, m)."""
    chk.square("psd_project", "k", k, floating=True, what="square float matrices (..., m, m) in N/m")
    chk.real_values("psd_project", "floor", floor, shape=(), unit="N/m")
    ks = 0.5 * (k + jnp.swapaxes(k, -1, -2))
    lam, vec = jnp.linalg.eigh(ks)
    lam = jnp.maximum(lam, floor)
    out = jnp.einsum("...ab,...b,...cb->...ac", vec, lam, vec)
    return 0.5 * (out + jnp.swapaxes(out, -1, -2))


def _sym_apply(a: jax.Array, f) -> jax.Array:
    """f applied to the eigenvalues of symmetric matrices a (..., m, m)."""
    lam, vec = jnp.linalg.eigh(a)
    return jnp.einsum("...ab,...b,...cb->...ac", vec, f(lam), vec)


def sample_x(key: jax.Array, shape: tuple, xi_x: jax.Array, dtype=None) -> jax.Array:
    """eps^X ~ N(0, xi_x^2 I), shape (..., p, m) in m, eq. (12)."""
    chk.prng_key("sample_x", "key", key)
    if not (isinstance(shape, tuple) and all(isinstance(n, int) and not isinstance(n, bool) and n >= 0
                                             for n in shape)):
        chk.refuse("sample_x", "shape", shape, "a tuple of ints >= 0, e.g. (p, m)", TypeError)
    chk.float_dtype("sample_x", "dtype", dtype)
    chk.real_values("sample_x", "xi_x", xi_x, lo=0.0, unit="m", dtype=dtype)
    return xi_x * jax.random.normal(key, shape, dtype=dtype)  # Eq. (12)


def sample_p(key: jax.Array, theta_p: jax.Array, std: jax.Array, model: str, n_time: int) -> jax.Array:
    """Stiffness noise eps^P for one rollout, eq. (13).

    Args:
      key: PRNG key.
      theta_p: (p, m, m) N/m, current stiffness parameters (symmetric PSD).
      std: (p,) N/m, standard deviation of the diagonal entries per basis function.
      model: one of NOISE_MODELS.
      n_time: T, 1 (constant over the rollout) or N (redrawn each step).

    Returns:
      (T, p, m, m) N/m symmetric perturbations with theta_p + eps PSD; exactly 0 where
      std is 0 (and, for "log_spd", where theta_p_j is 0).

    Raises:
      TypeError, ValueError: a wrong argument; shapes and dtypes are checked at trace time,
        and theta_p (symmetric PSD) and std (finite, >= 0) where they are concrete.
    """
    where = "sample_p"
    chk.prng_key(where, "key", key)
    shp = chk.real_array(where, "theta_p", theta_p, shape=("p", "m", "m"), floating=True,
                         what="an array of floats (p, m, m) in N/m")
    if shp[1] != shp[2]:
        chk.refuse(where, "theta_p", theta_p, "square stiffness matrices (p, m, m)")
    chk.real_array(where, "std", std, shape=(shp[0],), what="standard deviations in N/m, one per basis of theta_p")
    chk.real_values(where, "std", std, 0.0, unit="N/m")
    chk.choice(where, "model", model, NOISE_MODELS)
    chk.integer(where, "n_time", n_time, 1, what="an int >= 1 (T: 1, or N to redraw each step)")
    if not chk.is_traced(theta_p):
        chk.psd("sample_p: theta_p", theta_p)
    return _sample_p(key, theta_p, std, model, n_time)


def _sample_p(key, theta_p, std, model, n_time):
    """`sample_p` without its argument checks (the learner's hot path)."""
    p, m, _ = theta_p.shape
    g = jax.random.normal(key, (n_time, p, m, m), dtype=theta_p.dtype)
    s = std[None, :, None, None]
    if model == "psd":
        return s / jnp.sqrt(2.0 * m) * (g @ jnp.swapaxes(g, -1, -2))
    if model == "sym_proj":
        eps = s * 0.5 * (g + jnp.swapaxes(g, -1, -2))
        return psd_project(theta_p[None] + eps) - theta_p[None]
    if model == "log_spd":
        mean = jnp.trace(theta_p, axis1=-2, axis2=-1) / m  # (p,) N/m, mean eigenvalue
        on = (std > 0) & (mean > 0)
        s_rel = jnp.where(on, std / jnp.where(on, mean, 1.0), 0.0)[None, :, None, None]
        root = _sym_apply(theta_p, lambda lam: jnp.sqrt(jnp.maximum(lam, 0.0)))[None]  # K^{1/2}
        step = _sym_apply(s_rel * 0.5 * (g + jnp.swapaxes(g, -1, -2)), jnp.expm1)  # expm(S) - I
        eps = root @ step @ root  # Eq. (13): K^{1/2} expm(S) K^{1/2} - K
        eps = 0.5 * (eps + jnp.swapaxes(eps, -1, -2))
        return jnp.where(on[None, :, None, None], eps, 0.0)
    raise ValueError(f"noise model {model!r} unknown; allowed: {NOISE_MODELS}")
