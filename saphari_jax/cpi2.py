"""C-PI2: Coordination Policy Improvement with Path Integrals (Sec. 2.2, Algorithm 1).

An ask/tell learner in the manner of evosax / optax::

    learner = cpi2(basis, n_rollouts=10, n_reuse=5)
    state = learner.init(theta, hyper)
    params, state = learner.ask(key, state)     # (K - sigma) perturbed CDMPs
    ... run the rollouts -> q (K-s, N), ctrl (K-s, N), phi (K-s,)
    state, info = learner.tell(state, params, q, ctrl, phi)

Rollout reuse (Sec. 2.4): every update uses K rollouts, the K - sigma new ones and the
best sigma (by total cost S(tau_0)) of the previous update's K. The learner keeps the
executed parameters theta + eps of those sigma rollouts, so their noise is re-expressed
relative to the current parameters as eps' = (theta_old + eps) - theta_new. Every call
of `tell` receives K - sigma rollouts, so shapes never change and one compile serves the
whole run; before the first update the buffer is empty, so the first `tell` only fills
it and the first update comes after 2 (K - sigma) rollouts, which for the paper's
K = 2 sigma = 10 is exactly its "first update after 10 rollouts".

Everything a sweep varies lives in `CPI2Hyper` (arrays in the state), so vmapping
learners over noise levels, decays or h_lambda never recompiles.

The update delta theta (eq. 19) is applied through an optax transformation (identity by
default: theta <- theta + delta theta, eq. 20), so schedules or momentum compose. The
chain receives delta theta as an update already pointing the right way (added to theta
by `optax.apply_updates`), not as a gradient: compose `optax.scale`, `optax.trace`,
`optax.scale_by_schedule`, ...; `optax.sgd` would flip its sign. With the identity transform
theta^P stays an exact convex combination of executed PSD matrices; for any other
transform theta^P is projected back onto the PSD cone after the update.
"""


from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from saphari_jax import _checks as chk
from saphari_jax.basis import Basis
from saphari_jax.cdmp import CDMPParams, check_param_shapes, validate_params
from saphari_jax.costs import path_cost
from saphari_jax.noise import NOISE_MODELS, _sample_p, psd_project, sample_x


class CPI2Hyper(NamedTuple):
    """Sweepable hyperparameters (arrays, so a sweep is a vmap, never a recompile)."""

    xi_x: jax.Array  # () m, std of attractor exploration xi^x (0.01 in the paper)
    p_factor: jax.Array  # () std of stiffness exploration / initial stiffness (0.02)
    decay: jax.Array  # () per-update noise decay gamma (0.99)
    h_lambda: jax.Array  # () sensitivity regulation constant h_lambda of eq. (17)


# name -> (lo, hi, lo_open, hi_open, unit) of each `CPI2Hyper` field; 0 turns exploration off
HYPER_RANGES = {
    "xi_x": (0.0, None, False, False, "m"),
    "p_factor": (0.0, None, False, False, ""),
    "decay": (0.0, 1.0, True, False, ""),
    "h_lambda": (0.0, None, True, False, ""),
}


def _check_hyper(where: str, fields: dict, dtype=None, scalar: bool = False, prefix: str = "") -> None:
    """Dtypes, ranges (where concrete) and shapes of the hyperparameters; scalar: each of shape ()."""
    shapes = {}
    for name, v in fields.items():
        lo, hi, lo_open, hi_open, unit = HYPER_RANGES[name]
        shapes[prefix + name] = chk.real_values(where, prefix + name, v, lo, hi, lo_open, hi_open, unit,
                                                dtype=dtype, shape=() if scalar else None)
    try:
        np.broadcast_shapes(*shapes.values())
    except ValueError:
        text = ", ".join(f"{k} {v}" for k, v in shapes.items())
        raise ValueError(f"{where}: shapes {text} do not broadcast; expected scalars or arrays of one "
                         "shape (one entry per learner of a sweep)") from None


def hyper(xi_x=0.01, p_factor=0.02, decay=0.99, h_lambda=10.0, dtype=None) -> CPI2Hyper:
    """Builds `CPI2Hyper` from numbers or arrays (the paper's values by default; h_lambda = 10 as in PI2).

    Ranges: xi_x >= 0 m and p_factor >= 0 (0 turns that exploration off), decay in (0, 1],
    h_lambda > 0. Arrays (a sweep to vmap over) must broadcast to one shape; traced values
    are checked by shape and dtype only. dtype: None or a float dtype.
    """
    chk.float_dtype("hyper", "dtype", dtype)
    _check_hyper("hyper", dict(xi_x=xi_x, p_factor=p_factor, decay=decay, h_lambda=h_lambda), dtype)
    a = lambda v: jnp.asarray(v, dtype=dtype)  # noqa: E731
    return CPI2Hyper(a(xi_x), a(p_factor), a(decay), a(h_lambda))


class Buffer(NamedTuple):
    """The sigma rollouts kept for reuse."""

    theta_x: jax.Array  # (sigma, T, p, m) m, executed attractors theta^X + eps^X
    theta_p: jax.Array  # (sigma, T, p, m, m) N/m, executed stiffness theta^P + eps^P
    q: jax.Array  # (sigma, N) state costs
    ctrl: jax.Array  # (sigma, N) control costs
    phi: jax.Array  # (sigma,) terminal costs
    valid: jax.Array  # (sigma,) bool, slot holds a finished rollout


class CPI2State(NamedTuple):
    """The learner's state."""

    theta: CDMPParams  # theta_x (p, m), theta_p (p, m, m), kappa_v ()
    opt_state: Any  # state of the optax transformation applied to delta theta
    hyper: CPI2Hyper  # sweepable hyperparameters
    p_scale: jax.Array  # (p,) N/m, mean eigenvalue of the initial theta^P_j
    n_updates: jax.Array  # () int, number of parameter updates so far (theta in decay^theta)
    n_rollouts: jax.Array  # () int, rollouts told so far
    buffer: Buffer  # reusable rollouts


class CPI2Info(NamedTuple):
    """Diagnostics of one `tell`."""

    updated: jax.Array  # () bool, a parameter update happened
    cost: jax.Array  # (K - sigma,) total cost S(tau_0) of the new rollouts (inf if bad)
    n_bad: jax.Array  # () int, new rollouts with a non-finite cost (given zero weight)
    prob: jax.Array  # (K, N) P(tau_i^k), eq. (16), over [buffer, new]
    delta_x: jax.Array  # (p, m) delta theta^X, eq. (19)
    delta_p: jax.Array  # (p, m, m) delta theta^P, eq. (19)
    xi_x: jax.Array  # () m, attractor noise std used by the rollouts just told
    std_p: jax.Array  # (p,) N/m, stiffness noise std used by the rollouts just told


class CPI2(NamedTuple):
    """C-PI2 as pure functions; see the module docstring."""

    init: Callable[..., CPI2State]
    ask: Callable[[jax.Array, CPI2State], tuple[CDMPParams, CPI2State]]
    tell: Callable[..., tuple[CPI2State, CPI2Info]]
    n_new: int  # K - sigma rollouts per ask
    n_rollouts: int  # K
    n_reuse: int  # sigma


def probabilities(s: jax.Array, ok: jax.Array, h_lambda: jax.Array) -> jax.Array:
    """P(tau_i^k) of eqs. (16)-(17): s (K, N) path costs, ok (K,) usable rows -> (K, N).

    Rows that are not ok (non-finite cost, empty buffer slot) get probability 0 and are
    left out of min/max. Where max S = min S every usable row gets the same weight.
    If no row is usable the probabilities are all zero (no update).
    """
    k, _ = chk.real_array("probabilities", "s", s, shape=("K", "N"), floating=True, what="path costs (K, N)")
    shp, dt = chk.spec("probabilities", "ok", ok, "a bool array (K,)")
    if shp != (k,) or np.dtype(dt) != np.bool_:
        chk.refuse("probabilities", "ok", ok, f"a bool array ({k},), one per row of s")
    chk.real_values("probabilities", "h_lambda", h_lambda, lo=0.0, lo_open=True, shape=())
    ok = ok[:, None] & jnp.isfinite(s)
    big = jnp.finfo(s.dtype).max
    s_min = jnp.min(jnp.where(ok, s, big), axis=0)
    s_max = jnp.max(jnp.where(ok, s, -big), axis=0)
    span = s_max - s_min
    z = jnp.where(ok, s - s_min, 0.0) / jnp.where(span > 0, span, 1.0)
    e = jnp.where(ok, jnp.exp(-h_lambda * z), 0.0)  # Eq. (17)
    tot = jnp.sum(e, axis=0)
    return e / jnp.where(tot > 0, tot, 1.0)  # Eq. (16)


def temporal_weights(psi: jax.Array) -> jax.Array:
    """w_ij = (N - i) psi_ij / sum_i (N - i) psi_ij: (N, p) -> (N, p), eq. (19)."""
    n = psi.shape[0]
    a = (n - jnp.arange(n))[:, None] * psi
    return a / jnp.sum(a, axis=0)  # Eq. (19)


def parameter_update(prob, eps_x, eps_p, w):
    """delta theta_j = sum_i w_ij sum_k P_ik eps_{k,t_i,j}, eqs. (18)-(19).

    Args:
      prob: (K, N) path probabilities.
      eps_x: (K, T, p, m), eps_p: (K, T, p, m, m) noise (T = 1 or N).
      w: (N, p) temporal weights.
    """
    if eps_x.shape[1] == 1:
        a = jnp.einsum("ki,ij->kj", prob, w)  # (K, p): T = 1 lets the time sum go first
        dx = jnp.einsum("kj,kja->ja", a, eps_x[:, 0])
        dp = jnp.einsum("kj,kjab->jab", a, eps_p[:, 0])
    else:
        dx = jnp.einsum("ki,ij,kija->ja", prob, w, eps_x)  # Eqs. (18)-(19)
        dp = jnp.einsum("ki,ij,kijab->jab", prob, w, eps_p)
    return dx, dp


def validate_hyper(h: CPI2Hyper) -> None:
    """Host-side check of `CPI2Hyper` values (scalars or arrays): ranges as `hyper`'s; raises ValueError.

    TypeError if h is not a `CPI2Hyper`; traced fields are checked by dtype only.
    """
    if not isinstance(h, CPI2Hyper):
        chk.refuse("validate_hyper", "h", h, "a CPI2Hyper (saphari_jax.hyper(...))", TypeError)
    _check_hyper("CPI2Hyper", h._asdict())


def cpi2(
    basis: Basis,
    n_rollouts: int = 10,
    n_reuse: int = 5,
    noise_model: str = "psd",
    per_step_noise: bool = False,
    optimizer: optax.GradientTransformation | None = None,
    fixed_ends: bool = True,
) -> CPI2:
    """Builds the C-PI2 learner for a CDMP on `basis`.

    Args:
      basis: temporal basis (N steps, p functions).
      n_rollouts: K, rollouts per update (10 in the paper).
      n_reuse: sigma, best rollouts of the previous update reused (5); 0 <= sigma <= K/2.
      noise_model: stiffness noise, one of `noise.NOISE_MODELS`.
      per_step_noise: redraw noise every step (T = N) instead of once per rollout.
      optimizer: optax transformation applied to delta theta; identity by default.
      fixed_ends: no noise on, and no update of, the first and last basis functions.
    """
    _check_builder(basis, n_rollouts, n_reuse, noise_model, per_step_noise, optimizer, fixed_ends)
    tx = optimizer if optimizer is not None else optax.identity()
    identity_tx = optimizer is None
    n_steps, p = basis.psi.shape
    n_time = n_steps if per_step_noise else 1
    n_new = n_rollouts - n_reuse
    w = temporal_weights(basis.psi)
    mask = jnp.ones((p,), basis.psi.dtype)
    if fixed_ends:
        mask = mask.at[jnp.array([0, p - 1])].set(0.0)

    def init(theta: CDMPParams, hyp: CPI2Hyper | None = None) -> CPI2State:
        """The learner's state at theta (p, m), (p, m, m), () with hyperparameters hyp (default `hyper()`).

        Shapes and dtypes are checked at trace time; values where concrete (theta: finite,
        symmetric PSD stiffness; hyp: `hyper`'s ranges). Each hyp field is a scalar: vmap
        init over a stacked `CPI2Hyper` for a sweep.
        """
        check_param_shapes("CPI2.init", theta, n_basis=p, name="theta")
        if hyp is not None and not isinstance(hyp, CPI2Hyper):
            chk.refuse("CPI2.init", "hyp", hyp, "a CPI2Hyper (saphari_jax.hyper(...)) or None", TypeError)
        hyp = hyper(dtype=theta.theta_x.dtype) if hyp is None else hyp
        _check_hyper("CPI2.init", hyp._asdict(), scalar=True, prefix="hyp.")
        if not chk.any_traced(theta):
            validate_params(theta, n_basis=p)
        # exact symmetry from here on (validation tolerates rounding-level asymmetry)
        theta = theta._replace(theta_p=0.5 * (theta.theta_p + jnp.swapaxes(theta.theta_p, -1, -2)))
        m = theta.theta_x.shape[-1]
        dt = theta.theta_x.dtype
        p_scale = jnp.trace(theta.theta_p, axis1=-2, axis2=-1) / m
        buf = Buffer(
            theta_x=jnp.zeros((n_reuse, n_time, p, m), dt),
            theta_p=jnp.zeros((n_reuse, n_time, p, m, m), dt),
            q=jnp.zeros((n_reuse, n_steps), dt),
            ctrl=jnp.zeros((n_reuse, n_steps), dt),
            phi=jnp.zeros((n_reuse,), dt),
            valid=jnp.zeros((n_reuse,), bool),
        )
        hyp = CPI2Hyper(*(jnp.asarray(v, dt) for v in hyp))
        return CPI2State(theta=theta, opt_state=tx.init((theta.theta_x, theta.theta_p)),
                         hyper=hyp, p_scale=p_scale, n_updates=jnp.zeros((), jnp.int32),
                         n_rollouts=jnp.zeros((), jnp.int32), buffer=buf)

    def check_state(where: str, state) -> None:
        """The shapes and dtypes of a state `init` made for this learner (trace time, no values)."""
        if not isinstance(state, CPI2State):
            chk.refuse(where, "state", state, "a CPI2State (learner.init(...))", TypeError)
        check_param_shapes(where, state.theta, n_basis=p, name="state.theta")
        m_ = state.theta.theta_x.shape[-1]
        for name, v in state.hyper._asdict().items():
            chk.real_array(where, f"state.hyper.{name}", v, shape=(), floating=True,
                           what="a float scalar (vmap over learners for a sweep)")
        chk.real_array(where, "state.p_scale", state.p_scale, shape=(p,), floating=True)
        for name in ("n_updates", "n_rollouts"):
            shp, dt = chk.spec(where, f"state.{name}", getattr(state, name), "an int ()")
            if shp != () or np.dtype(dt).kind not in "iu":
                chk.refuse(where, f"state.{name}", getattr(state, name), "an int ()")
        chk.real_array(where, "state.buffer.theta_x", state.buffer.theta_x, shape=(n_reuse, n_time, p, m_),
                       floating=True, what=f"the reused rollouts' attractors (sigma = {n_reuse}, T = {n_time}, p, m)")

    def noise_std(state: CPI2State):
        dec = state.hyper.decay ** state.n_updates.astype(state.hyper.decay.dtype)
        return state.hyper.xi_x * dec, state.hyper.p_factor * state.p_scale * dec * mask

    def ask(key: jax.Array, state: CPI2State) -> tuple[CDMPParams, CPI2State]:
        """(K - sigma) perturbed parameter sets: theta_x (K-s, T, p, m), theta_p (K-s, T, p, m, m)."""
        chk.prng_key("CPI2.ask", "key", key)
        check_state("CPI2.ask", state)
        xi, std_p = noise_std(state)
        th = state.theta

        def one(k):
            kx, kp = jax.random.split(k)
            ex = sample_x(kx, (n_time,) + th.theta_x.shape, xi, th.theta_x.dtype)
            ex = ex * mask[None, :, None]
            ep = _sample_p(kp, th.theta_p, std_p, noise_model, n_time)  # masked through std_p
            return th.theta_x[None] + ex, th.theta_p[None] + ep

        tx_, tp_ = jax.vmap(one)(jax.random.split(key, n_new))
        kv = jnp.broadcast_to(th.kappa_v, (n_new,))
        return CDMPParams(theta_x=tx_, theta_p=tp_, kappa_v=kv), state

    def tell(state: CPI2State, params: CDMPParams, q, ctrl, phi) -> tuple[CPI2State, CPI2Info]:
        """Algorithm 1 lines 12-22 on [buffer, new rollouts].

        Args:
          state: learner state.
          params: the executed parameters returned by `ask` (leading axis K - sigma).
          q: (K - sigma, N) state costs, ctrl: (K - sigma, N) control costs,
          phi: (K - sigma,) terminal costs (inf / NaN mark a failed rollout).
        """
        check_state("CPI2.tell", state)
        if not isinstance(params, CDMPParams):
            chk.refuse("CPI2.tell", "params", params, "the CDMPParams `ask` returned", TypeError)
        m_ = state.theta.theta_x.shape[-1]
        chk.real_array("CPI2.tell", "params.theta_x", params.theta_x, shape=(n_new, n_time, p, m_), floating=True,
                       what=f"the asked attractors (K - sigma = {n_new}, T = {n_time}, p, m)")
        chk.real_array("CPI2.tell", "params.theta_p", params.theta_p, shape=(n_new, n_time, p, m_, m_),
                       floating=True, what=f"the asked stiffness (K - sigma = {n_new}, T = {n_time}, p, m, m)")
        for name, v, shape in (("q", q, (n_new, n_steps)), ("ctrl", ctrl, (n_new, n_steps)), ("phi", phi, (n_new,))):
            chk.real_array("CPI2.tell", name, v, shape=shape, floating=True,
                           what=f"K - sigma = {n_new} rollouts' costs")
        th, buf = state.theta, state.buffer
        all_x = jnp.concatenate([buf.theta_x, params.theta_x])
        all_p = jnp.concatenate([buf.theta_p, params.theta_p])
        all_q = jnp.concatenate([buf.q, q])
        all_c = jnp.concatenate([buf.ctrl, ctrl])
        all_phi = jnp.concatenate([buf.phi, phi])
        s = jax.vmap(path_cost)(all_q, all_c, all_phi)  # (K, N), eq. (15)
        finite = jnp.all(jnp.isfinite(s), axis=1)
        ok = jnp.concatenate([buf.valid, jnp.ones((n_new,), bool)]) & finite
        prob = probabilities(s, ok, state.hyper.h_lambda)
        eps_x = jnp.where(ok[:, None, None, None], all_x - th.theta_x, 0.0)
        eps_p = jnp.where(ok[:, None, None, None, None], all_p - th.theta_p, 0.0)
        dx, dp = parameter_update(prob, eps_x, eps_p, w)
        dx = dx * mask[:, None]
        dp = dp * mask[:, None, None]
        dp = 0.5 * (dp + jnp.swapaxes(dp, -1, -2))

        do_update = jnp.all(buf.valid) & jnp.any(ok)
        upd, new_opt = tx.update((dx, dp), state.opt_state, (th.theta_x, th.theta_p))
        new_x, new_p = optax.apply_updates((th.theta_x, th.theta_p), upd)  # Eq. (20)
        if not identity_tx:
            new_p = psd_project(new_p)
        pick = lambda a, b: jnp.where(do_update, a, b)  # noqa: E731
        theta = CDMPParams(theta_x=pick(new_x, th.theta_x), theta_p=pick(new_p, th.theta_p),
                           kappa_v=th.kappa_v)
        opt_state = jax.tree.map(pick, new_opt, state.opt_state)

        total = jnp.where(ok, s[:, 0], jnp.inf)
        order = jnp.argsort(total)[:n_reuse]  # the best sigma rollouts are kept
        new_buf = Buffer(theta_x=all_x[order], theta_p=all_p[order], q=all_q[order],
                         ctrl=all_c[order], phi=all_phi[order], valid=ok[order])
        xi, std_p = noise_std(state)
        info = CPI2Info(updated=do_update, cost=total[n_reuse:],
                        n_bad=jnp.sum(~finite[n_reuse:]).astype(jnp.int32), prob=prob,
                        delta_x=dx, delta_p=dp, xi_x=xi, std_p=std_p)
        new_state = state._replace(
            theta=theta, opt_state=opt_state, buffer=new_buf,
            n_updates=state.n_updates + do_update.astype(jnp.int32),
            n_rollouts=state.n_rollouts + n_new)
        return new_state, info

    return CPI2(init=init, ask=ask, tell=tell, n_new=n_new, n_rollouts=n_rollouts, n_reuse=n_reuse)


def _check_builder(basis, n_rollouts, n_reuse, noise_model, per_step_noise, optimizer, fixed_ends) -> None:
    """`cpi2`'s argument checks."""
    if not isinstance(basis, Basis):
        chk.refuse("cpi2", "basis", basis, "a Basis (saphari_jax.make_basis(...))", TypeError)
    shp = chk.real_array("cpi2", "basis.psi", basis.psi, shape=("N", "p"), floating=True)
    if shp[0] < 1 or shp[1] < 2:
        chk.refuse("cpi2", "basis.psi", basis.psi, "N >= 1 steps of p >= 2 basis functions")
    chk.real_array("cpi2", "basis.h", basis.h, shape=shp, floating=True)
    k = chk.integer("cpi2", "n_rollouts", n_rollouts, 2, what="an int >= 2 (K, rollouts per update)")
    chk.integer("cpi2", "n_reuse", n_reuse, 0, k // 2,
                what=f"an int in [0, K/2 = {k // 2}] (sigma, rollouts reused; K < 2 sigma is not supported)")
    chk.choice("cpi2", "noise_model", noise_model, NOISE_MODELS)
    chk.boolean("cpi2", "per_step_noise", per_step_noise)
    chk.boolean("cpi2", "fixed_ends", fixed_ends)
    if optimizer is not None and not (callable(getattr(optimizer, "init", None))
                                      and callable(getattr(optimizer, "update", None))):
        chk.refuse("cpi2", "optimizer", optimizer, "None or an optax.GradientTransformation", TypeError)
