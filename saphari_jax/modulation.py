"""DS modulation for reactive obstacle avoidance and the Lyapunov-optimal modulated velocity.

Sec. 1 and 1.1 of SAPHARI D6.2.1. A first-order DS p' = f(p) is modulated as
p' = M(p) f(p) (Khansari-Zadeh & Billard 2012, ref. [3]) so that obstacle surfaces are
never penetrated; because M(p) depends on p the modulated DS can end on a periodic orbit
(Fig. 1a, the paper's eq. (1)). The optimal modulated velocity f' = M f + u*, eqs. (2)-(5),
restores the Lyapunov decrease V' <= -gamma(p) while keeping impenetrability (Fig. 1b).

Everything is written for one point p: (d,) and batched with `jax.vmap` at the call site.
Obstacles are NamedTuples of arrays (so a sweep over radii, rho, ... is a vmap, never a
recompile) carrying a leading axis K when several obstacles of a kind are combined:

* `Obstacle`: generalised ellipsoid (sphere as a special case), Gamma of ref. [3].
* `PointCloud`: an obstacle known only as points; distance-based modulation from the
  nearest points (Saveriano & Lee 2013/2014, refs. [1], [2]).

Choice of the closed form (eqs. (3)-(5)). Write f' = M f + u, g = grad V^T, s = gamma +
g^T M f (s > 0 iff M f violates V' <= -gamma) and P_n = I - n n^T. On the obstacle surface
lambda_n = 0, so n^T M f = 0 and the constraint n^T f' = 0 of (2) is n^T u = 0: the KKT
system (3) as written gives u* = -mu P_n g, mu = s / (|g|^2 - (g^T n)^2), i.e.
u* = -mu g - delta n with delta = -mu g^T n. Eq. (5) as printed, delta = n^T M f - mu g^T n,
gives n^T u = -n^T M f, i.e. n^T f' = 0: it is the KKT solution of a stricter problem whose
normal constraint holds at every p. Both coincide on the surface (n^T M f = 0 there); off the
surface eq. (5) cancels the whole normal velocity wherever the decrease constraint is active
(Gamma frozen, normal velocity jumping when the constraint switches) and (2) itself imposes
no normal constraint at all. Three closed forms are selectable by `constraint`:

* ``"blended"`` (default): u* = -mu (g - beta (g^T n) n), mu = s+ / (|g|^2 - beta (g^T n)^2),
  beta = 1 - lambda_n = omega / Gamma^(1/rho) in [0, 1] of the nearest obstacle. This is the
  minimiser of |u|^2 + beta/(1 - beta) (n^T u)^2 s.t. V' <= -gamma: on the surface (beta = 1)
  exactly the solution of (2) (n^T u = 0); far from obstacles (beta -> 0) the unconstrained
  minimum-norm u* = -s g / |g|^2 of (2). n^T u = -mu lambda_n g^T n carries the factor
  lambda_n, so d Gamma/dt = |grad Gamma| lambda_n (n^T f - mu g^T n) still vanishes
  linearly as Gamma -> 1 and M's impenetrability is kept. Its denominator is >= lambda_n |g|^2,
  so it degenerates (grad V parallel to n) only on the surface.
* ``"tangent_u"``: n^T u = 0 at every p (the spec's "n^T u = 0, forall p", KKT (3) verbatim):
  the normal velocity stays exactly lambda_n n^T f. Correct on the surface, but the far-away
  obstacle's normal also constrains u in free space, where the curve g // n makes u diverge;
  on the paper's example RK4 then jumps across V levels (measured in tests/experiment).
* ``"paper_eq5"``: eq. (5) verbatim (u = 0 when inactive, eq. (4)).
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence, Union

import jax
import jax.numpy as jnp
import numpy as np

from saphari_jax import _checks as chk

# Numerical guards (documented where used).
_EPS = 1e-12  # floor for norms / divisions that can hit an exact zero
_GAMMA_EPS = 1e-9  # floor on Gamma - 1 in the multi-obstacle weights (0/0 when two surfaces meet)

CONSTRAINTS = ("tangent_u", "paper_eq5", "blended")


class Obstacle(NamedTuple):
    """A generalised ellipsoid, Gamma(p) = sum_i |(R^T (p - c))_i / (a_i + margin)|^(2 q_i).

    A leading axis K on every field stacks K obstacles of this kind.
    """

    center: jax.Array  # (d,) m, c at t = 0
    radii: jax.Array  # (d,) m, semi-axes a_i > 0 (a sphere: all equal)
    power: jax.Array  # (d,) exponent q_i >= 1 (1: ellipsoid, larger: boxier)
    rho: jax.Array  # () reactivity rho > 0, larger reacts from further away
    margin: jax.Array  # () m, safety margin >= 0 added to every semi-axis
    velocity: jax.Array  # (d,) m/s, linear velocity; the center at time t is c + t v
    rotation: jax.Array  # (d, d) orientation R (columns: body axes in world frame)


class PointCloud(NamedTuple):
    """An obstacle known as a point cloud: the union of balls of `radius` around `points`.

    Gamma = (d_soft / radius)^2 with d_soft = -tau log sum_j exp(-|p - x_j| / tau) a
    smooth lower bound on the nearest-point distance (d_min - tau log P <= d_soft <= d_min),
    so Gamma >= 1 implies a clearance >= radius from every point; the normal is
    grad d_soft = sum_j w_j (p - x_j)/|p - x_j| with softmin weights w_j, i.e. the
    nearest-point direction of refs. [1], [2], smoothed across Voronoi boundaries.
    A leading axis K on every field stacks K clouds with the same number of points.
    """

    points: jax.Array  # (P, d) m, cloud at t = 0
    radius: jax.Array  # () m, clearance kept from every point (> 0)
    rho: jax.Array  # () reactivity > 0
    tau: jax.Array  # () m, softmin temperature > 0 (-> 0: hard nearest point)
    velocity: jax.Array  # (d,) m/s, rigid translation of the cloud


class GammaParams(NamedTuple):
    """gamma(p) = min(gamma_1, a (1 - exp(-b |p - p_hat|))), Sec. 1.1 and footnote 1."""

    gamma1: jax.Array  # () bound gamma_1 > 0, in units of V per s
    a: jax.Array  # () > 0, units of V per s
    b: jax.Array  # () > 0, 1/m


class Frames(NamedTuple):
    """All obstacles seen from one point p, concatenated over kinds (K obstacles)."""

    gamma: jax.Array  # (K,) Gamma_k(p); 1 on the surface, > 1 outside
    normal: jax.Array  # (K, d) unit normal n_k = grad Gamma_k / |grad Gamma_k|
    rho: jax.Array  # (K,) reactivity
    velocity: jax.Array  # (K, d) m/s, obstacle velocity


Obstacles = Union[Obstacle, PointCloud, Sequence[Union[Obstacle, PointCloud]]]


# ---------------------------------------------------------------- constructors


def sphere(center, radius, rho=1.0, margin=0.0, velocity=None) -> Obstacle:
    """A sphere of `radius` (m) at `center` (d,), see `Obstacle`."""
    chk.real_values("sphere", "radius", radius, lo=0.0, lo_open=True, unit="m")
    _check_shape_args("sphere", rho, margin)
    center = jnp.asarray(center, dtype=float)
    d = center.shape[-1]
    return ellipsoid(center, jnp.full((d,), radius, dtype=float), 1.0, rho, margin, velocity)


def ellipsoid(center, radii, power=1.0, rho=1.0, margin=0.0, velocity=None, rotation=None) -> Obstacle:
    """A (generalised) ellipsoid; scalars broadcast to (d,). Validate with `validate_obstacle`."""
    chk.real_values("ellipsoid", "radii", radii, lo=0.0, lo_open=True, unit="m")
    chk.real_values("ellipsoid", "power", power, lo=1.0)
    _check_shape_args("ellipsoid", rho, margin)
    center = jnp.asarray(center, dtype=float)
    d = center.shape[-1]
    return Obstacle(
        center=center,
        radii=jnp.broadcast_to(jnp.asarray(radii, dtype=float), (d,)),
        power=jnp.broadcast_to(jnp.asarray(power, dtype=float), (d,)),
        rho=jnp.asarray(rho, dtype=float),
        margin=jnp.asarray(margin, dtype=float),
        velocity=jnp.zeros(d) if velocity is None else jnp.asarray(velocity, dtype=float),
        rotation=jnp.eye(d) if rotation is None else jnp.asarray(rotation, dtype=float),
    )


def point_cloud(points, radius, rho=1.0, tau=0.005, velocity=None) -> PointCloud:
    """A point-cloud obstacle (see `PointCloud`); points: (P, d)."""
    chk.real_values("point_cloud", "radius", radius, lo=0.0, lo_open=True, unit="m")
    chk.real_values("point_cloud", "rho", rho, lo=0.0, lo_open=True)
    chk.real_values("point_cloud", "tau", tau, lo=0.0, lo_open=True)
    points = jnp.asarray(points, dtype=float)
    d = points.shape[-1]
    return PointCloud(
        points=points,
        radius=jnp.asarray(radius, dtype=float),
        rho=jnp.asarray(rho, dtype=float),
        tau=jnp.asarray(tau, dtype=float),
        velocity=jnp.zeros(d) if velocity is None else jnp.asarray(velocity, dtype=float),
    )


def _check_shape_args(where: str, rho, margin) -> None:
    """The reactivity (> 0) and safety margin (>= 0 m) of a constructor, where concrete."""
    chk.real_values(where, "rho", rho, lo=0.0, lo_open=True)
    chk.real_values(where, "margin", margin, lo=0.0, unit="m")


def _check_point(where: str, obstacles, named: dict) -> int:
    """`obstacles` a collection of Obstacle / PointCloud, and every array of `named` a point (d,) of
    their dimension; returns d. Shapes and dtypes only (trace time)."""
    groups = _as_groups(obstacles) if isinstance(obstacles, (Obstacle, PointCloud, list, tuple)) else None
    if not groups or not all(isinstance(g, (Obstacle, PointCloud)) for g in groups):
        chk.refuse(where, "obstacles", obstacles, "an Obstacle, a PointCloud or a non-empty list of them", TypeError)
    g = groups[0]
    d = (g.center if isinstance(g, Obstacle) else g.points).shape[-1]
    for name, v in named.items():
        chk.real_array(where, name, v, shape=(d,), what=f"a point or vector (d,) with the obstacles' d = {d}")
    return d


def stack(obstacles: Sequence[Obstacle]) -> Obstacle:
    """Stacks same-kind obstacles along a new leading axis K."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *obstacles)


def gamma_params(gamma1=0.5, a=1.0, b=1.0) -> GammaParams:
    """`GammaParams` from scalars (kept as arrays so a sweep never recompiles); each > 0."""
    for name, v in (("gamma1", gamma1), ("a", a), ("b", b)):
        chk.real_values("gamma_params", name, v, lo=0.0, lo_open=True)
    return GammaParams(*(jnp.asarray(v, dtype=float) for v in (gamma1, a, b)))


# ---------------------------------------------------------------- host-side validation


def _fail(field: str, allowed: str, got) -> None:
    raise ValueError(f"{field} must be {allowed} (got {np.asarray(got).tolist()})")


def validate_obstacle(obs: Union[Obstacle, PointCloud], d: int | None = None) -> None:
    """Host-side check of an (optionally stacked) obstacle; raises ValueError naming the field.

    Args:
      obs: `Obstacle` or `PointCloud`, unbatched or with a leading K axis.
      d: expected spatial dimension, or None to take it from the obstacle.
    """
    if isinstance(obs, PointCloud):
        pts = np.asarray(obs.points)
        if pts.ndim not in (2, 3) or pts.shape[-2] < 1:
            _fail("PointCloud.points", "of shape (P, d) or (K, P, d) with P >= 1", pts.shape)
        dd = pts.shape[-1]
        batch = pts.shape[:-2]
        if d is not None and dd != d:
            _fail("PointCloud.points", f"of dimension d = {d} in its last axis", pts.shape)
        for name in ("radius", "rho", "tau"):
            v = np.asarray(getattr(obs, name))
            if v.shape != batch:
                _fail(f"PointCloud.{name}", f"of shape {batch}", v.shape)
            if not np.all(np.isfinite(v)) or np.any(v <= 0):
                _fail(f"PointCloud.{name}", "finite and > 0", v)
        if np.asarray(obs.velocity).shape != batch + (dd,):
            _fail("PointCloud.velocity", f"of shape {batch + (dd,)}", np.asarray(obs.velocity).shape)
        if not np.all(np.isfinite(pts)):
            _fail("PointCloud.points", "finite", pts)
        return
    if not isinstance(obs, Obstacle):
        raise ValueError(f"obstacle must be an Obstacle or a PointCloud (got {type(obs).__name__})")
    c = np.asarray(obs.center)
    if c.ndim not in (1, 2):
        _fail("Obstacle.center", "of shape (d,) or (K, d)", c.shape)
    dd = c.shape[-1]
    batch = c.shape[:-1]
    if d is not None and dd != d:
        _fail("Obstacle.center", f"of dimension d = {d}", c.shape)
    shapes = {"radii": batch + (dd,), "power": batch + (dd,), "rho": batch, "margin": batch,
              "velocity": batch + (dd,), "rotation": batch + (dd, dd)}
    for name, shp in shapes.items():
        v = np.asarray(getattr(obs, name))
        if v.shape != shp:
            _fail(f"Obstacle.{name}", f"of shape {shp}", v.shape)
        if not np.all(np.isfinite(v)):
            _fail(f"Obstacle.{name}", "finite", v)
    if not np.all(np.isfinite(c)):
        _fail("Obstacle.center", "finite", c)
    if np.any(np.asarray(obs.radii) <= 0):
        _fail("Obstacle.radii", "> 0 (m)", obs.radii)
    if np.any(np.asarray(obs.power) < 1):
        _fail("Obstacle.power", ">= 1", obs.power)
    if np.any(np.asarray(obs.rho) <= 0):
        _fail("Obstacle.rho", "> 0", obs.rho)
    if np.any(np.asarray(obs.margin) < 0):
        _fail("Obstacle.margin", ">= 0 (m)", obs.margin)
    r = np.asarray(obs.rotation).reshape(-1, dd, dd)
    eye = np.eye(dd)
    if not all(np.allclose(ri.T @ ri, eye, atol=1e-5) for ri in r):
        _fail("Obstacle.rotation", "orthonormal (R^T R = I)", obs.rotation)


def _as_groups(obstacles: Obstacles) -> list:
    if isinstance(obstacles, (Obstacle, PointCloud)):
        return [obstacles]
    return list(obstacles)


def validate_obstacles(obstacles: Obstacles, d: int | None = None) -> None:
    """`validate_obstacle` on every group of a collection."""
    groups = _as_groups(obstacles)
    if not groups:
        raise ValueError("obstacles must hold at least one Obstacle or PointCloud (got none)")
    for g in groups:
        validate_obstacle(g, d)


def check_outside(obstacles: Obstacles, points, what: str = "start", t: float = 0.0, tol: float = 1e-6) -> None:
    """Host-side: raises ValueError if any point lies inside an obstacle (Gamma < 1 - tol).

    The jitted maths never raises; inside an obstacle Gamma is clamped to 1 (zero normal
    velocity, see `eigenvalues`), so there is no push-out and starts must be checked here. A point on the surface (Gamma = 1) is allowed: it then slides on the surface.

    Args:
      obstacles: obstacle collection.
      points: (d,) or (B, d) m.
      what: name used in the message ("start", "goal").
      t: s, time at which the obstacles are placed.
      tol: accepted undershoot of Gamma below 1.
    """
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    validate_obstacles(obstacles, pts.shape[-1])
    g = np.asarray(jax.vmap(lambda p: frames(obstacles, p, t).gamma)(jnp.asarray(pts)))
    bad = np.argwhere(g < 1.0 - tol)
    if bad.size:
        i, k = bad[0]
        raise ValueError(
            f"{what} {pts[i].tolist()} (index {i}) lies inside obstacle {k}: Gamma = {g[i, k]:.6g}, "
            f"allowed range Gamma >= 1 ({len(bad)} point/obstacle pairs inside)")


def check_goal(obstacles: Obstacles, p_hat, margin: float = 1e-6) -> None:
    """Host-side: raises ValueError if the goal p_hat is inside or on an obstacle.

    A goal on the surface is rejected as well: there the decrease constraint and the
    impenetrability constraint cannot both be met (grad V parallel to n).
    """
    check_outside(obstacles, p_hat, what="goal p_hat", tol=-margin)


# ---------------------------------------------------------------- geometry


def _safe_norm(x: jax.Array) -> jax.Array:
    return jnp.sqrt(jnp.maximum(jnp.sum(x * x, axis=-1), _EPS**2))


def at_time(obs, t):
    """The obstacle moved rigidly to time t (center / points + t * velocity)."""
    if isinstance(obs, PointCloud):
        return obs._replace(points=obs.points + t * obs.velocity[..., None, :])
    return obs._replace(center=obs.center + t * obs.velocity)


def gamma_ellipsoid(obs: Obstacle, p: jax.Array) -> jax.Array:
    """Gamma(p) of one unbatched `Obstacle`, ref. [3]: 1 on the surface, > 1 outside.

    Args:
      obs: unbatched obstacle.
      p: (d,) m.

    Returns:
      () Gamma.
    """
    x = obs.rotation.T @ (p - obs.center)
    a = obs.radii + obs.margin
    return jnp.sum(jnp.abs(x / a) ** (2.0 * obs.power))


def frame_ellipsoid(obs: Obstacle, p: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(Gamma, unit normal n = grad Gamma / |grad Gamma|) of one unbatched `Obstacle` at p: (d,)."""
    x = obs.rotation.T @ (p - obs.center)
    a = obs.radii + obs.margin
    z = jnp.abs(x / a)
    gam = jnp.sum(z ** (2.0 * obs.power))
    # d/dx |x/a|^(2q) = 2q |x/a|^(2q-1) sign(x) / a; q >= 1 keeps it finite at x = 0
    grad_local = 2.0 * obs.power * z ** (2.0 * obs.power - 1.0) * jnp.sign(x) / a
    g = obs.rotation @ grad_local
    n = g / _safe_norm(g)
    # at the center itself grad Gamma = 0: any direction is a valid normal
    n = jnp.where(_safe_norm(g) > _EPS, n, jnp.eye(p.shape[-1])[0])
    return gam, n


def frame_point_cloud(pc: PointCloud, p: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(Gamma, unit normal) of one unbatched `PointCloud` at p: (d,), see `PointCloud`."""
    diff = p - pc.points  # (P, d)
    dist = _safe_norm(diff)  # (P,)
    w = jax.nn.softmax(-dist / pc.tau)
    d_soft = -pc.tau * jax.nn.logsumexp(-dist / pc.tau)
    g = jnp.sum(w[:, None] * diff / dist[:, None], axis=0)  # grad d_soft
    n = g / _safe_norm(g)
    n = jnp.where(_safe_norm(g) > _EPS, n, jnp.eye(p.shape[-1])[0])
    gam = (jnp.maximum(d_soft, 0.0) / pc.radius) ** 2
    return gam, n


def frames(obstacles: Obstacles, p: jax.Array, t=0.0) -> Frames:
    """Gamma, normal, rho and velocity of every obstacle at point p: (d,) and time t (s)."""
    gs, ns, rs, vs = [], [], [], []
    for grp in _as_groups(obstacles):
        grp = at_time(grp, t)
        if isinstance(grp, PointCloud):
            fn, batched = frame_point_cloud, grp.points.ndim == 3
        else:
            fn, batched = frame_ellipsoid, grp.center.ndim == 2
        if batched:
            gam, n = jax.vmap(fn, in_axes=(0, None))(grp, p)
            rho, vel = grp.rho, grp.velocity
        else:
            gam, n = fn(grp, p)
            gam, n, rho, vel = gam[None], n[None], grp.rho[None], grp.velocity[None]
        gs.append(gam), ns.append(n), rs.append(rho), vs.append(vel)
    return Frames(jnp.concatenate(gs), jnp.concatenate(ns), jnp.concatenate(rs), jnp.concatenate(vs))


# ---------------------------------------------------------------- modulation matrix


def orthonormal_basis(n: jax.Array) -> jax.Array:
    """E = [n, e_1, ..., e_{d-1}]: (d, d) orthonormal, first column the unit normal n: (d,).

    Built from a Householder reflection, valid in any dimension and smooth in n except
    where n_0 changes sign. E^-1 = E^T, so M = E D E^T.
    """
    d = n.shape[-1]
    e0 = jnp.eye(d)[0]
    s = jnp.where(n[0] >= 0, 1.0, -1.0)
    v = n + s * e0
    h = jnp.eye(d) - 2.0 * jnp.outer(v, v) / jnp.maximum(v @ v, _EPS)  # H e0 = -s n
    return h.at[:, 0].set(n)  # columns 1.. are orthonormal and orthogonal to n


def eigenvalues(gamma: jax.Array, rho: jax.Array, weight=1.0) -> tuple[jax.Array, jax.Array]:
    """(lambda_n, lambda_e) of ref. [3]: 1 -/+ weight / Gamma^(1/rho).

    Gamma is clamped at 1: inside an obstacle (reached only by rounding or integration
    error from the surface) lambda_n = 0 instead of ref. [3]'s negative value, which would
    turn an outward f into an inward velocity and let the state sink into the obstacle.
    """
    r = weight / jnp.maximum(gamma, 1.0) ** (1.0 / rho)
    return 1.0 - r, 1.0 + r


def modulation_matrix_single(gamma, n, rho, weight=1.0) -> jax.Array:
    """M = E D E^-1 of one obstacle, ref. [3]; gamma: (), n: (d,) unit, rho: (); returns (d, d)."""
    lam_n, lam_e = eigenvalues(gamma, rho, weight)
    d = n.shape[-1]
    e = orthonormal_basis(n)
    diag = jnp.full((d,), lam_e).at[0].set(lam_n)
    return (e * diag) @ e.T  # E D E^T, E orthonormal


def obstacle_weights(gamma: jax.Array) -> jax.Array:
    """omega_k = prod_{i != k} (Gamma_i - 1) / ((Gamma_k - 1) + (Gamma_i - 1)), ref. [3]; (K,) -> (K,).

    Gamma - 1 is floored at a tiny positive value so two surfaces touching at p give
    finite (equal) weights instead of 0/0. One obstacle: omega = 1.
    """
    g = jnp.maximum(gamma - 1.0, _GAMMA_EPS)
    ratio = g[None, :] / (g[:, None] + g[None, :])
    ratio = jnp.where(jnp.eye(g.shape[0], dtype=bool), 1.0, ratio)
    return jnp.prod(ratio, axis=1)


def modulation_matrix(obstacles: Obstacles, p: jax.Array, t=0.0) -> jax.Array:
    """M(p) = prod_k M_k(p) with the weights of ref. [3]; p: (d,) m; returns (d, d)."""
    _check_point("modulation_matrix", obstacles, {"p": p})
    chk.real_array("modulation_matrix", "t", t, shape=(), what="a time () in s")
    return _modulation_from_frames(frames(obstacles, p, t))[0]


def _modulation_from_frames(fr: Frames) -> tuple[jax.Array, jax.Array]:
    w = obstacle_weights(fr.gamma)
    ms = jax.vmap(modulation_matrix_single)(fr.gamma, fr.normal, fr.rho, w)  # (K, d, d)
    m = ms[0]
    for k in range(1, ms.shape[0]):  # K is static; ordered product as in ref. [3]
        m = m @ ms[k]
    v_o = w @ fr.velocity  # weighted obstacle velocity, ref. [3] / [2]
    return m, v_o


def modulated_velocity(f_p: jax.Array, obstacles: Obstacles, p: jax.Array, t=0.0) -> jax.Array:
    """p' = M(p) (f(p) - v_o) + v_o: the plain modulated DS (moving obstacles, ref. [2]).

    Args:
      f_p: (d,) m/s, f(p) of the original DS.
      obstacles: obstacle collection.
      p: (d,) m.
      t: s, time (obstacles move with their velocity).

    Returns:
      (d,) m/s.
    """
    m, v_o = _modulation_from_frames(frames(obstacles, p, t))
    return m @ (f_p - v_o) + v_o


# ---------------------------------------------------------------- Lyapunov function


def solve_lyapunov(a: jax.Array, q: jax.Array | None = None) -> jax.Array:
    """P solving A^T P + P A = -Q by a Kronecker linear solve; a, q: (d, d) -> P: (d, d).

    With row-major vec, vec(A^T P) = (A^T kron I) vec(P) and vec(P A) = (I kron A^T) vec(P).
    P is positive definite iff A is Hurwitz (and Q > 0): a concrete `a` that is not is refused.
    """
    (d, _) = chk.square("solve_lyapunov", "a", a, stacked=False, floating=True, what="a float matrix (d, d)")
    if q is not None:
        chk.real_array("solve_lyapunov", "q", q, shape=(d, d), floating=True, what=f"a float matrix (d, d), d = {d}")
    av = chk.values(a)
    if av is not None and (not np.all(np.isfinite(av)) or np.any(np.linalg.eigvals(av).real >= 0)):
        chk.refuse("solve_lyapunov", "a", a, "a finite Hurwitz matrix (every eigenvalue with a negative real part); "
                   "else P is not positive definite")
    d = a.shape[-1]
    q = jnp.eye(d, dtype=a.dtype) if q is None else q
    eye = jnp.eye(d, dtype=a.dtype)
    big = jnp.kron(a.T, eye) + jnp.kron(eye, a.T)
    p = jnp.linalg.solve(big, -q.reshape(-1)).reshape(d, d)
    return 0.5 * (p + p.T)


def check_hurwitz(a) -> None:
    """Host-side: raises ValueError unless the linear DS p' = A (p - p_hat) is GAS."""
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        _fail("A", "a square (d, d) matrix", a.shape)
    ev = np.linalg.eigvals(a)
    if np.any(ev.real >= 0):
        _fail("A", "Hurwitz (all eigenvalues with negative real part)", ev)


def quadratic_lyapunov(p_mat: jax.Array, p_hat: jax.Array) -> Callable[[jax.Array], jax.Array]:
    """V(p) = (p - p_hat)^T P (p - p_hat); returns a function (d,) -> ()."""
    (d, _) = chk.square("quadratic_lyapunov", "p_mat", p_mat, stacked=False, what="a matrix (d, d)")
    chk.real_array("quadratic_lyapunov", "p_hat", p_hat, shape=(d,), what=f"a goal (d,) with d = {d} as p_mat")

    def v(p):
        e = p - p_hat
        return e @ p_mat @ e

    return v


def gamma_fn(p: jax.Array, p_hat: jax.Array, params: GammaParams) -> jax.Array:
    """gamma(p) = min(gamma_1, a (1 - exp(-b |p - p_hat|))), Sec. 1.1 and footnote 1."""
    r = jnp.sqrt(jnp.sum((p - p_hat) ** 2))
    return jnp.minimum(params.gamma1, params.a * (1.0 - jnp.exp(-params.b * r)))


# ---------------------------------------------------------------- optimal modulated velocity


class OptimalInfo(NamedTuple):
    """Diagnostics of one `optimal_velocity` evaluation."""

    u: jax.Array  # (d,) m/s, u* of eq. (4)
    active: jax.Array  # () bool, decrease constraint active (s > 0)
    s: jax.Array  # () V-units/s, gamma + grad V . (M f): the violation of plain modulation
    degenerate: jax.Array  # () bool, |P grad V|^2 below eps_deg |grad V|^2 (grad V // n)
    v_dot: jax.Array  # () grad V . f', V' along f'
    gamma: jax.Array  # () gamma(p)
    min_gamma: jax.Array  # () min_k Gamma_k(p)


def optimal_correction(
    mf: jax.Array,
    grad_v: jax.Array,
    n: jax.Array,
    gam: jax.Array,
    normal_residual: jax.Array | None = None,
    constraint: str = "blended",
    eps_deg: float = 1e-2,
    beta: jax.Array | float = 1.0,
):
    """u* of eqs. (4)-(5) given M f, grad V, the unit normal n and gamma(p) (not the p = p_hat case).

    Args:
      mf: (d,) the modulated velocity M f (moving obstacles: M (f - v_o) + v_o).
      grad_v: (d,) grad V at p.
      n: (d,) unit obstacle normal (of the obstacle with the smallest Gamma).
      gam: () gamma(p).
      normal_residual: () n^T (mf - v_o), the normal velocity relative to the obstacle that
        ``paper_eq5`` removes; defaults to n^T mf (static obstacle).
      constraint: "blended" (default), "tangent_u" (n^T u = 0 at every p, KKT (3)) or
        "paper_eq5" (eq. (5) verbatim: n^T f' = 0 where active). See the module docstring.
      beta: () in [0, 1], weight of the normal constraint for "blended" (1 - lambda_n).
      eps_deg: relative floor of the denominator |g|^2 - (g^T n)^2 = |P g|^2. Where grad V
        is (nearly) parallel to n no tangential u can lower V'; the floor turns the exact
        solution, whose norm s/|P g| diverges there, into a bounded one of norm at most
        s / (sqrt(eps_deg) |g|) along P g, and below the floor (`degenerate`) the fallback is
        u = 0, i.e. f' = M f: the decrease constraint is then not met at that point (it
        cannot be, by any u keeping the normal velocity), impenetrability is kept.

    Returns:
      (u, active, s, degenerate).
    """
    if constraint not in CONSTRAINTS:
        raise ValueError(f"constraint must be one of {CONSTRAINTS} (got {constraint!r})")
    gn = grad_v @ n
    gg = grad_v @ grad_v
    if constraint != "blended":
        beta = 1.0
    denom = gg - beta * gn**2  # Eq. (5) denominator, = |P g|^2 for beta = 1
    floor = eps_deg * gg + _EPS
    degenerate = denom < floor
    denom = jnp.maximum(denom, floor)
    s = gam + grad_v @ mf  # > 0: V' <= -gamma violated by M f
    active = s > 0
    if constraint in ("tangent_u", "blended"):
        mu = jnp.maximum(s, 0.0) / denom  # KKT (3) with n^T u = 0 (beta = 1)
        delta = -mu * beta * gn
    else:
        r = n @ mf if normal_residual is None else normal_residual
        mu = (s - gn * r) / denom  # Eq. (5)
        delta = r - mu * gn  # Eq. (5)
        mu = jnp.where(active, mu, 0.0)
        delta = jnp.where(active, delta, 0.0)
    u = -mu * grad_v - delta * n  # Eq. (4), third case
    # on the degenerate set itself no admissible u lowers V'; rounding of the (almost zero)
    # projected direction times the floored 1/denom would leak a normal velocity there
    u = jnp.where(degenerate, 0.0, u)
    return u, active, s, degenerate


def optimal_velocity(
    f_p: jax.Array,
    obstacles: Obstacles,
    p: jax.Array,
    grad_v: jax.Array,
    p_hat: jax.Array,
    params: GammaParams,
    t=0.0,
    constraint: str = "blended",
    eps_deg: float = 1e-2,
    goal_tol: float = 1e-9,
) -> tuple[jax.Array, OptimalInfo]:
    """The optimal modulated velocity f' = M f + u*, eqs. (2)-(5), in closed form.

    Args:
      f_p: (d,) m/s, f(p) of the original DS (GAS at p_hat).
      obstacles: obstacle collection.
      p: (d,) m.
      grad_v: (d,) grad V_f at p (e.g. `jax.grad(V)(p)`).
      p_hat: (d,) m, the goal (equilibrium of f).
      params: `GammaParams`.
      t: s, time (moving obstacles).
      constraint: "blended" (default), "tangent_u" or "paper_eq5"; see the module docstring.
      eps_deg: degenerate-case floor, see `optimal_correction`.
      goal_tol: m, |p - p_hat| below which p counts as the goal: f' = 0 (Eq. (4), u = -M f).

    Returns:
      (f', info): (d,) m/s and an `OptimalInfo`.
    """
    where = "optimal_velocity"
    _check_point(where, obstacles, {"f_p": f_p, "p": p, "grad_v": grad_v, "p_hat": p_hat})
    if not isinstance(params, GammaParams):
        chk.refuse(where, "params", params, "a GammaParams (gamma_params(...))", TypeError)
    chk.choice(where, "constraint", constraint, CONSTRAINTS)
    chk.real_values(where, "eps_deg", eps_deg, lo=0.0, lo_open=True, shape=())
    chk.real_values(where, "goal_tol", goal_tol, lo=0.0, unit="m", shape=())
    fr = frames(obstacles, p, t)
    m, v_o = _modulation_from_frames(fr)
    mf = m @ (f_p - v_o) + v_o
    k = jnp.argmin(fr.gamma)  # the obstacle whose surface is nearest decides n
    n = fr.normal[k]
    gam = gamma_fn(p, p_hat, params)
    w = obstacle_weights(fr.gamma)[k]
    beta = jnp.clip(1.0 - eigenvalues(fr.gamma[k], fr.rho[k], w)[0], 0.0, 1.0)  # 1 - lambda_n
    u, active, s, degenerate = optimal_correction(
        mf, grad_v, n, gam, n @ (mf - fr.velocity[k]), constraint, eps_deg, beta)
    at_goal = jnp.sum((p - p_hat) ** 2) <= goal_tol**2
    u = jnp.where(at_goal, -mf, u)  # Eq. (4), first case
    fp = mf + u
    info = OptimalInfo(u=u, active=active & ~at_goal, s=s, degenerate=degenerate & ~at_goal,
                       v_dot=grad_v @ fp, gamma=gam, min_gamma=fr.gamma[k])
    return fp, info


# ---------------------------------------------------------------- vector fields and integration


def linear_ds(a: jax.Array, p_hat: jax.Array) -> Callable[[jax.Array], jax.Array]:
    """f(p) = A (p - p_hat), e.g. eq. (1) with p_hat = 0."""
    return lambda p: a @ (p - p_hat)


def modulated_field(f: Callable, obstacles: Obstacles) -> Callable[[jax.Array, jax.Array], jax.Array]:
    """(t, p) -> M(p, t) (f(p) - v_o) + v_o: the plain modulated DS as an ODE right-hand side."""
    return lambda t, p: modulated_velocity(f(p), obstacles, p, t)


def optimal_field(
    f: Callable,
    obstacles: Obstacles,
    v: Callable[[jax.Array], jax.Array],
    p_hat: jax.Array,
    params: GammaParams,
    constraint: str = "blended",
    eps_deg: float = 1e-2,
) -> Callable[[jax.Array, jax.Array], jax.Array]:
    """(t, p) -> f'(p): the optimal modulated DS; V: (d,) -> () with gradient by `jax.grad`."""
    grad = jax.grad(v)
    return lambda t, p: optimal_velocity(f(p), obstacles, p, grad(p), p_hat, params, t, constraint, eps_deg)[0]


def rk4_step(field: Callable, t: jax.Array, p: jax.Array, dt: jax.Array) -> jax.Array:
    """One classical fourth-order Runge-Kutta step of p' = field(t, p)."""
    k1 = field(t, p)
    k2 = field(t + 0.5 * dt, p + 0.5 * dt * k1)
    k3 = field(t + 0.5 * dt, p + 0.5 * dt * k2)
    k4 = field(t + dt, p + dt * k3)
    return p + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def integrate(field: Callable, p0: jax.Array, dt, n_steps: int, t0=0.0) -> tuple[jax.Array, jax.Array]:
    """Fixed-step RK4 with `lax.scan`; vmap over p0 for many initial conditions.

    Args:
      field: (t, p) -> p'.
      p0: (d,) m, initial condition.
      dt: s, step (array or float; traced, so changing it does not recompile under jit).
      n_steps: number of steps (static).
      t0: s, initial time.

    Returns:
      (ts, ps): (n_steps + 1,) s and (n_steps + 1, d) m, including the start.
    """
    if not callable(field):
        chk.refuse("integrate", "field", field, "a function (t, p) -> p'", TypeError)
    chk.real_array("integrate", "p0", p0, shape=("d",), floating=True, what="an initial point (d,) of floats in m")
    chk.real_values("integrate", "dt", dt, lo=0.0, lo_open=True, unit="s", shape=())
    chk.integer("integrate", "n_steps", n_steps, 0, what="an int >= 0 (RK4 steps; it sets a shape)")
    chk.real_values("integrate", "t0", t0, unit="s", shape=())
    dt = jnp.asarray(dt, dtype=p0.dtype)
    t0 = jnp.asarray(t0, dtype=p0.dtype)

    def body(p, i):
        t = t0 + i * dt
        p_next = rk4_step(field, t, p, dt)
        return p_next, p_next

    _, ps = jax.lax.scan(body, p0, jnp.arange(n_steps, dtype=p0.dtype))
    ts = t0 + dt * jnp.arange(n_steps + 1, dtype=p0.dtype)
    return ts, jnp.concatenate([p0[None], ps])


# ---------------------------------------------------------------- the paper's example


SEED_A = np.array([[-8.2, 1.0, 1.0], [-45.0, -3.0, 0.0], [0.0, 8.3, 5.3]])  # Eq. (1)
SEED_CENTER = np.array([0.2, 0.01, 0.1])  # m, Sec. 1
SEED_RADIUS = 0.1  # m, Sec. 1
