"""Symmetric 3x3 stiffness as six rank-one directions, for impedance laws run by MuJoCo actuators.

K = sum_a c_a u_a u_a^T with u_a in {e1, e2, e3, e1+e2, e1+e3, e2+e3}: c_ij = K_ij off the
diagonal and c_i = K_ii - sum_{j != i} K_ij. These six matrices span the symmetric 3x3
matrices, so six length-gain actuators along u_a (force -c_a u_a^T x) give -K x exactly.
Used by the native pusher (tendons on the slides) and the arm (site transmissions).
"""

import jax
import jax.numpy as jnp

DIRS = ((0,), (1,), (2,), (0, 1), (0, 2), (1, 2))  # u_a as sums of unit vectors e_i


def stiffness_controls(k: jax.Array, xp=jnp) -> jax.Array:
    """c (6,) of K = sum_a c_a u_a u_a^T for a symmetric k (3, 3) N/m (xp: jnp or np)."""
    off = xp.stack([k[0, 1], k[0, 2], k[1, 2]])
    diag = xp.diagonal(k) - xp.stack([k[0, 1] + k[0, 2], k[0, 1] + k[1, 2], k[0, 2] + k[1, 2]])
    return xp.concatenate([diag, off])
