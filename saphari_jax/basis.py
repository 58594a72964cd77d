"""Canonical system and Gaussian temporal basis, eqs. (8)-(9)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from saphari_jax import _checks as chk


class Basis(NamedTuple):
    """Temporal basis sampled at the N control steps t_i = i dt.

    `psi` is needed unnormalised by the temporal averaging of eq. (19); `h` is the
    normalised weighting of eqs. (7), (10), (12), (13).
    """

    t: jax.Array  # (N,) s, time of each control step
    centers: jax.Array  # (p,) s, mu^T_j, equally spaced over [0, duration]
    variance: jax.Array  # () s^2, Sigma^T (shared by all basis functions)
    psi: jax.Array  # (N, p) unnormalised Gaussians psi_{t_i, j}, eq. (8)
    h: jax.Array  # (N, p) normalised weights h_{t_i, j}, eq. (8)


def canonical_phase(t: jax.Array, alpha_nu: float = 1.0, tau: float = 1.0) -> jax.Array:
    """Phase nu(t) of the canonical system (1/tau) nu_dot = -alpha_nu nu, nu(0) = 1, eq. (9)."""
    return jnp.exp(-alpha_nu * tau * t)  # Eq. (9)


def phase_to_time(nu: jax.Array, alpha_nu: float = 1.0, tau: float = 1.0) -> jax.Array:
    """Time t_i = -ln(nu_i) / (alpha_nu tau) at which the phase equals nu, eq. (9)."""
    return -jnp.log(nu) / (alpha_nu * tau)  # Eq. (9)


def gaussian_psi(t: jax.Array, centers: jax.Array, variance: jax.Array) -> jax.Array:
    """psi_j(t) = N(t; mu_j, Sigma) for every basis: t (...,) -> (..., p), eq. (8)."""
    d = t[..., None] - centers
    return jnp.exp(-0.5 * d**2 / variance) / jnp.sqrt(2.0 * jnp.pi * variance)  # Eq. (8)


def normalise(psi: jax.Array) -> jax.Array:
    """h_j = psi_j / sum_l psi_l over the last axis, eq. (8); safe where all psi underflow."""
    s = jnp.sum(psi, axis=-1, keepdims=True)
    p = psi.shape[-1]
    return jnp.where(s > 0, psi / jnp.where(s > 0, s, 1.0), 1.0 / p)  # Eq. (8)


# the most N x p entries of one basis array (psi and h each hold them, and a rollout's traces more): 1e8
# float64 entries are 0.8 GB, beyond what a learner of this package holds in memory
MAX_ENTRIES = 10**8


def make_basis(
    n_basis: int,
    duration: float,
    dt: float,
    variance: float,
    alpha_nu: float = 1.0,
    tau: float = 1.0,
) -> Basis:
    """Builds p Gaussians equally spaced over a movement of `duration` seconds.

    The steps are generated through the canonical system: nu_i = exp(-alpha tau i dt)
    and t_i = -ln(nu_i) / (alpha tau) (eq. 9), which is i dt; alpha_nu and tau only
    rescale the phase, the basis in time is the same.

    Args:
      n_basis: p >= 2, number of basis functions.
      duration: s, movement duration (centers at 0 and `duration` inclusive).
      dt: s, control period; N = round(duration / dt) steps.
      variance: s^2, Sigma^T of every Gaussian (0.3 in the paper).
      alpha_nu, tau: > 0, the canonical system's constants.

    Raises:
      TypeError, ValueError: a wrong argument (n_basis, duration and dt set shapes: concrete numbers).
    """
    where = "make_basis"
    chk.integer(where, "n_basis", n_basis, 2)
    chk.real(where, "duration", duration, 0.0, lo_open=True, unit="s", concrete=True)
    chk.real(where, "dt", dt, 0.0, float(duration), lo_open=True, unit="s (at most the duration)", concrete=True)
    chk.real(where, "variance", variance, 0.0, lo_open=True, unit="s^2")
    chk.real(where, "alpha_nu", alpha_nu, 0.0, lo_open=True)
    chk.real(where, "tau", tau, 0.0, lo_open=True)
    steps = float(duration) / float(dt)
    if not steps * int(n_basis) <= MAX_ENTRIES:
        chk.refuse(where, "dt", dt, f"a step that gives at most {MAX_ENTRIES:.0e} entries N p (N = duration / dt "
                   f"= {steps:.3g} steps of p = {int(n_basis)} functions here; each basis array holds N p floats)")
    n = int(round(duration / dt))
    nu = canonical_phase(jnp.arange(n) * dt, alpha_nu, tau)
    t = phase_to_time(nu, alpha_nu, tau)
    centers = jnp.linspace(0.0, duration, n_basis)
    var = jnp.asarray(variance, dtype=t.dtype)
    psi = gaussian_psi(t, centers, var)
    return Basis(t=t, centers=centers, variance=var, psi=psi, h=normalise(psi))
