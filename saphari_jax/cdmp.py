"""Correlated DMPs: attractors and full stiffness per basis function, eqs. (6)-(13).

Eq. (6) blends per-basis spring laws, sum_j h_j [K_j (mu_j - x) - kappa_v xd]; eq. (11)
blends the attractors and the stiffness first and applies one spring,
K(t) (x_d(t) - x) - kappa_v xd with x_d = sum_j h_j mu_j and K(t) = sum_j h_j K_j. The two
agree only when all K_j are equal. Algorithm 1 (lines 8-9) uses eq. (11), and so does
this package (`command`); `command_eq6` is kept for comparison.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from saphari_jax import _checks as chk
from saphari_jax.basis import Basis
from saphari_jax.types import Action, Obs, Policy


class CDMPParams(NamedTuple):
    """Policy parameters (a pytree). A rollout may carry a time axis T (1 or N) in front
    of p for noise that is constant over the rollout or redrawn each step."""

    theta_x: jax.Array  # (p, m) or (T, p, m) m, attractors theta^X_j = mu^X_j
    theta_p: jax.Array  # (p, m, m) or (T, p, m, m) N/m, stiffness theta^P_j = K^P_j
    kappa_v: jax.Array  # () N s/m, damping kappa^V (not learned)


def desired_position(h: jax.Array, theta_x: jax.Array) -> jax.Array:
    """x_d = sum_j h_j theta^X_j: h (p,), theta_x (p, m) -> (m,), eqs. (7), (12)."""
    (p,) = chk.real_array("desired_position", "h", h, shape=("p",), what="basis activations (p,)")
    chk.real_array("desired_position", "theta_x", theta_x, shape=(p, "m"),
                   what=f"attractors (p, m) in m matching h's p = {p}")
    return h @ theta_x  # Eq. (12)


def stiffness(h: jax.Array, theta_p: jax.Array) -> jax.Array:
    """K(t) = sum_j h_j theta^P_j: h (p,), theta_p (p, m, m) -> (m, m), eqs. (10), (13)."""
    return jnp.tensordot(h, theta_p, axes=1)  # Eq. (13)


def command(x_d, k, kappa_v, x, xd) -> jax.Array:
    """Impedance command K (x_d - x) - kappa_v xd, (m,) N, eq. (11)."""
    (m,) = chk.real_array("command", "x_d", x_d, shape=("m",), what="a desired position (m,) in m")
    chk.real_array("command", "k", k, shape=(m, m), what=f"a stiffness (m, m) in N/m with m = {m} as x_d")
    chk.real_array("command", "kappa_v", kappa_v, shape=(), what="a damping () in N s/m")
    for name, v in (("x", x), ("xd", xd)):
        chk.real_array("command", name, v, shape=(m,), what=f"(m,) with m = {m} as x_d")
    return k @ (x_d - x) - kappa_v * xd  # Eq. (11)


def command_eq6(h, theta_x, theta_p, kappa_v, x, xd) -> jax.Array:
    """sum_j h_j [K_j (mu_j - x) - kappa_v xd], eq. (6); differs from eq. (11) unless all K_j agree."""
    per_basis = jnp.einsum("jab,jb->ja", theta_p, theta_x - x)
    return h @ per_basis - kappa_v * xd  # Eq. (6)


def cdmp_policy(basis: Basis) -> Policy:
    """The CDMP as a `rollout.Policy` over `CDMPParams` with a leading time axis T.

    T = 1: one exploration sample held over the rollout (the paper's choice);
    T = N: a sample per control step. Step i reads h_{t_i} from the basis.
    """
    h_table = basis.h

    def init(params, key):
        del params, key
        return ()

    def act(params: CDMPParams, pstate, i, obs: Obs):
        h = h_table[i]
        ti = 0 if params.theta_x.shape[0] == 1 else i
        x_d = desired_position(h, params.theta_x[ti])
        k = stiffness(h, params.theta_p[ti])
        u = command(x_d, k, params.kappa_v, obs.x, obs.xd)
        return Action(x_d=x_d, k=k, command=u, kappa_v=jnp.asarray(params.kappa_v)), pstate

    return Policy(init=init, act=act)


def desired_path(basis: Basis, params: CDMPParams) -> tuple[jax.Array, jax.Array]:
    """x_d(t_i) (N, m) and K(t_i) (N, m, m) of unperturbed parameters (p, ...)."""
    x_d = basis.h @ params.theta_x
    k = jnp.einsum("ij,jab->iab", basis.h, params.theta_p)
    return x_d, k


def check_param_shapes(where: str, params: CDMPParams, n_basis: int | None = None, m: int | None = None,
                       name: str = "params") -> None:
    """Static check of unperturbed parameters: float arrays theta_x (p, m), theta_p (p, m, m) of one
    dtype and a real kappa_v (); raises TypeError or ValueError. Works on traced parameters."""
    if not isinstance(params, CDMPParams):
        chk.refuse(where, name, params, "a CDMPParams (saphari_jax.fit_cdmp(...))", TypeError)
    shape = ("p" if n_basis is None else n_basis, "m" if m is None else m)
    p_, m_ = chk.real_array(where, f"{name}.theta_x", params.theta_x, shape=shape, floating=True,
                            what="an array of floats (p, m) in m")
    if m_ < 1:
        chk.refuse(where, f"{name}.theta_x", params.theta_x, "m >= 1 dimensions")
    chk.real_array(where, f"{name}.theta_p", params.theta_p, shape=(p_, m_, m_), floating=True,
                   what=f"an array of floats in N/m matching {name}.theta_x {(p_, m_)}")
    if params.theta_p.dtype != params.theta_x.dtype:
        chk.refuse(where, f"{name}.theta_p", params.theta_p, f"the dtype of {name}.theta_x, {params.theta_x.dtype}")
    chk.real_array(where, f"{name}.kappa_v", params.kappa_v, shape=(), what="a real number (N s/m)")


def validate_params(params: CDMPParams, n_basis: int | None = None, m: int | None = None,
                    psd_tol: float = 1e-6) -> None:
    """Host-side check of unperturbed parameters (p, m), (p, m, m); raises ValueError.

    Shapes and dtypes as `check_param_shapes`; all entries finite, kappa_v >= 0, and
    theta_p symmetric and positive-semidefinite per basis function, within a relative
    tolerance `psd_tol` of its largest eigenvalue. TypeError if params is not a `CDMPParams`.
    """
    check_param_shapes("validate_params", params, n_basis, m, name="CDMPParams")
    if chk.any_traced(params):
        raise TypeError("validate_params: params are traced; expected concrete arrays (it runs on the host)")
    tx, tp, kv = (np.asarray(a) for a in params)
    for name, a in (("theta_x", tx), ("theta_p", tp), ("kappa_v", kv)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"CDMPParams.{name}: contains NaN or inf; expected finite entries")
    if kv < 0:
        raise ValueError(f"CDMPParams.kappa_v: {chk.describe(params.kappa_v)}; expected a scalar >= 0 N s/m")
    chk.psd("CDMPParams.theta_p", tp, psd_tol)
