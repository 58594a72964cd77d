"""Float64 NumPy oracles written loop by loop from the paper (no vectorisation tricks)."""

import numpy as np


def path_cost(q, ctrl, phi):
    """Eq. (15) for one rollout: q (N,), ctrl (N,), phi () -> S (N,)."""
    n = len(q)
    s = np.zeros(n)
    for i in range(n):
        s[i] = phi
        for j in range(i, n):
            s[i] += q[j]
        for j in range(i + 1, n):
            s[i] += ctrl[j]
    return s


def cpi2_update(q, ctrl, phi, eps_x, eps_p, psi, h_lambda, per_step=False):
    """Algorithm 1, lines 12-22, noise constant over each rollout.

    q, ctrl (K, N); phi (K,); eps_x (K, p, m); eps_p (K, p, m, m); psi (N, p).
    With per_step=True the noise carries a time axis: eps_x (K, N, p, m), eps_p (K, N, p, m, m).
    Returns (delta_x (p, m), delta_p (p, m, m), prob (K, N)).
    """
    k_, n = q.shape
    p = psi.shape[1]
    s = np.array([path_cost(q[k], ctrl[k], phi[k]) for k in range(k_)])
    prob = np.zeros((k_, n))
    shape_x = eps_x.shape[2:] if per_step else eps_x.shape[1:]
    shape_p = eps_p.shape[2:] if per_step else eps_p.shape[1:]
    dtx = np.zeros((n,) + shape_x)
    dtp = np.zeros((n,) + shape_p)
    for i in range(n):
        lo, hi = s[:, i].min(), s[:, i].max()
        e = np.array([np.exp(-h_lambda * (s[k, i] - lo) / (hi - lo)) if hi > lo else 1.0
                      for k in range(k_)])
        prob[:, i] = e / e.sum()
        for k in range(k_):
            dtx[i] += prob[k, i] * (eps_x[k, i] if per_step else eps_x[k])
            dtp[i] += prob[k, i] * (eps_p[k, i] if per_step else eps_p[k])
    dx = np.zeros(shape_x)
    dp = np.zeros(shape_p)
    for j in range(p):
        num_x, num_p, den = 0.0, 0.0, 0.0
        for i in range(n):
            num_x = num_x + (n - i) * psi[i, j] * dtx[i, j]
            num_p = num_p + (n - i) * psi[i, j] * dtp[i, j]
            den += psi[i, j] * (n - i)
        dx[j] = num_x / den
        dp[j] = num_p / den
    return dx, dp, prob
