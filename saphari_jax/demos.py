"""Learning from demonstration: synthetic human-like demonstrations and the CDMP fit.

The paper initialises its policy from one kinesthetic demonstration recorded without the
object; that data is not public, so `synthetic_demos` generates human-like ones.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from saphari_jax import _checks as chk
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

    Raises:
      TypeError, ValueError: a wrong argument (shapes and dtypes always; values where concrete).
    """
    _check_demo_args(key, t, x_start, x_goal, n_demos, t_start, t_move, timing_jitter, lateral_std, tremor_std)
    if all(isinstance(v, (jax.Array, np.ndarray)) and not isinstance(v, jax.core.Tracer) for v in (t, x_start, x_goal)):
        # concrete inputs: one compiled program per distinct setting, not one per call (many random seeds)
        k = (np.asarray(t).tobytes(), np.asarray(t).dtype.str, t.shape, np.asarray(x_start).tobytes(),
             np.asarray(x_start).dtype.str, np.asarray(x_goal).tobytes(), np.asarray(x_goal).dtype.str,
             x_start.shape, n_demos, t_start, t_move, timing_jitter, lateral_std, tremor_std)
        if k not in _DEMO_PROGRAMS:
            if len(_DEMO_PROGRAMS) > 16:
                _DEMO_PROGRAMS.clear()
            _DEMO_PROGRAMS[k] = _demo_program(t, x_start, x_goal, n_demos, t_start, t_move, timing_jitter,
                                              lateral_std, tremor_std)
        return _DEMO_PROGRAMS[k](key)
    return _demo_program(t, x_start, x_goal, n_demos, t_start, t_move, timing_jitter, lateral_std, tremor_std)(key)


_DEMO_PROGRAMS: dict = {}  # setting -> jitted key -> demonstrations


def _demo_program(t, x_start, x_goal, n_demos, t_start, t_move, timing_jitter, lateral_std, tremor_std):
    """The jitted key -> (D, N, m) demonstrations of one setting (`synthetic_demos`)."""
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

    return jax.jit(lambda key: jax.vmap(one)(jax.random.split(key, n_demos)))  # jit: eager dispatch is slow


def _check_demo_args(key, t, x_start, x_goal, n_demos, t_start, t_move, timing_jitter, lateral_std,
                     tremor_std) -> None:
    """`synthetic_demos`'s argument checks."""
    where = "synthetic_demos"
    chk.prng_key(where, "key", key)
    n = chk.real_array(where, "t", t, shape=("N",), what="sample times (N,) in s")[0]
    if n < 1:
        chk.refuse(where, "t", t, "N >= 1 sample times in s")
    chk.real_values(where, "t", t, unit="s")
    xs = chk.real_array(where, "x_start", x_start, shape=("m",), what="a position (m,) in m")
    if xs[0] < 1:
        chk.refuse(where, "x_start", x_start, "a position (m,) in m with m >= 1")
    chk.real_array(where, "x_goal", x_goal, shape=xs, what=f"a position matching x_start {xs} in m")
    chk.real_values(where, "x_start", x_start, unit="m")
    chk.real_values(where, "x_goal", x_goal, unit="m")
    chk.integer(where, "n_demos", n_demos, 1)
    chk.real(where, "t_start", t_start, 0.0, unit="s")
    chk.real(where, "t_move", t_move, 0.0, lo_open=True, unit="s")
    chk.real(where, "timing_jitter", timing_jitter, 0.0)
    chk.real(where, "lateral_std", lateral_std, 0.0, unit="m")
    chk.real(where, "tremor_std", tremor_std, 0.0, unit="m")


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

    Raises:
      TypeError, ValueError: a wrong argument. fit_cdmp runs on the host (NumPy): demos
        must be concrete, not traced.
    """
    demos = _check_fit_args(demos, basis, kappa_init, kappa_range, kappa_v, ridge, cov_reg)
    n = basis.h.shape[0]
    kmin, kmax = kappa_range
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


def _check_fit_args(demos, basis, kappa_init, kappa_range, kappa_v, ridge, cov_reg) -> np.ndarray:
    """`fit_cdmp`'s argument checks; returns demos as a float64 (D, N, m) array."""
    where = "fit_cdmp"
    if not isinstance(basis, Basis):
        chk.refuse(where, "basis", basis, "a Basis (saphari_jax.make_basis(...))", TypeError)
    n = chk.real_array(where, "basis.h", basis.h, shape=("N", "p"), floating=True)[0]
    if chk.any_traced(demos):
        chk.refuse(where, "demos", demos, "a concrete array (fit_cdmp runs on the host, not under jit)", TypeError)
    shp = chk.real_array(where, "demos", demos, what=f"positions (D, N={n}, m) or (N={n}, m) in m")
    if len(shp) not in (2, 3) or shp[-2] != n or shp[-1] < 1 or (len(shp) == 3 and shp[0] < 1):
        chk.refuse(where, "demos", demos, f"shape (D, N={n}, m) or (N={n}, m) with D, m >= 1, sampled at basis.t")
    a = np.asarray(demos, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        chk.refuse(where, "demos", demos, "finite positions in m (no NaN or inf)")
    chk.real(where, "kappa_init", kappa_init, 0.0, unit="N/m")
    chk.real(where, "kappa_v", kappa_v, 0.0, unit="N s/m")
    chk.real(where, "ridge", ridge, 0.0)
    chk.real(where, "cov_reg", cov_reg, 0.0, unit="m^2")
    pair = "a pair (kappa_min, kappa_max) of finite numbers with 0 <= min <= max, N/m"
    if isinstance(kappa_range, (str, bytes)) or not hasattr(kappa_range, "__len__"):
        chk.refuse(where, "kappa_range", kappa_range, pair, TypeError)
    if len(kappa_range) != 2:
        chk.refuse(where, "kappa_range", kappa_range, pair)
    for v in kappa_range:
        try:
            chk.real(where, "kappa_range", v, 0.0)
        except (TypeError, ValueError) as e:
            raise type(e)(f"{where}: kappa_range={chk.describe(kappa_range)}; expected {pair}") from None
    if not kappa_range[0] <= kappa_range[1]:
        chk.refuse(where, "kappa_range", kappa_range, pair)
    return a if a.ndim == 3 else a[None]
