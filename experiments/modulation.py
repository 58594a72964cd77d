"""`saphari-jax modulation`: DS modulation and the optimal modulated velocity (Sec. 1, Fig. 1).

For the paper's A (eq. 1) and sphere (r = 0.1, c = [0.2, 0.01, 0.1]) writes into --out:
fig1a.png (the plain modulated flow: the periodic orbit), fig1b.png (the optimal modulated
velocity: convergence) and metrics.json. Each figure shows the trajectory near the obstacle in
3-D to equal scale (start, goal, obstacle, the transient with arrows where it leaves the view
and comes back, the rest of the run), its distance to the goal and the Lyapunov function V
over time.

Why every start shows the orbit: at the goal M(0) != I (Gamma(0) = 5 for the paper's
sphere), and M(0) A has eigenvalues with positive real part, so the equilibrium of the
modulated DS is unstable and the flow settles on a periodic orbit. Among a few candidate
starts the one whose trajectory is periodic soonest (smallest return distance) is plotted.
"""

from __future__ import annotations

import argparse
import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np

from experiments import inputs, report
from saphari_jax import config
from saphari_jax.config import setting
from saphari_jax import modulation as mod

OUTPUTS = ("fig1a.png", "fig1b.png", "metrics.json")
MAX_STEPS = 1_000_000  # RK4 steps t_final / dt (each trajectory is kept in memory)
MAX_START = 100.0  # m, largest |coordinate| of --start

CANDIDATE_STARTS = np.array(
    [[0.3, 0.1, 0.2], [0.4, -0.2, 0.1], [-0.3, 0.2, 0.3], [0.2, 0.2, -0.2], [0.35, 0.0, 0.1]]
)


@dataclasses.dataclass(frozen=True)
class ModulationConfig:
    """The Fig. 1 run: every field declares its unit, range and help (`saphari_jax.config.setting`)."""

    t_final: float = setting(60.0, "how long to follow each trajectory", unit="s", lo=0, hi=1e5, lo_open=True)
    dt: float = setting(1e-3, "time step of the integration (Runge-Kutta, 4th order)", unit="s", lo=0, hi=1,
                        lo_open=True)
    # the obstacle and the goal lie within 1 m of the origin; far beyond MAX_START, V = p^T P p overflows
    # the float type the flow is integrated in, and every figure would be NaN
    start: tuple | None = setting(None, "start point x y z (default: the one of a few candidates that settles on "
                                  "its orbit soonest)", kind="reals", size=3, unit="m", optional=True,
                                  lo=-MAX_START, hi=MAX_START)
    constraint: str = setting("blended", "how the optimal correction u* treats the obstacle (eqs. 3-5): blended "
                              "(exact on its surface, free far from it), tangent_u (never pushes along its "
                              "normal) or paper_eq5 (eq. (5) as printed)", choices=mod.CONSTRAINTS)
    gamma1: float = setting(0.5, "the optimal velocity lowers the Lyapunov function V at least at the rate "
                            "gamma(p) = min(gamma_1, a (1 - exp(-b |p|))), p from the goal: its gamma_1, in V per s",
                            lo=0, hi=1e6, lo_open=True)
    a: float = setting(1.0, "a of gamma(p), in V per s", lo=0, hi=1e6, lo_open=True)
    b: float = setting(1.0, "b of gamma(p), in 1/m", lo=0, hi=1e6, lo_open=True)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="results/modulation", help="results folder (default: %(default)s)")
    config.add_flags(parser, ModulationConfig)
    parser.add_argument("--overwrite", action="store_true", help="replace the outputs of an earlier run in --out")
    parser.epilog = ("examples:\n  saphari-jax modulation\n      Fig. 1 into results/modulation (about a "
                     "minute)\n  saphari-jax modulation --start 0.3 0.1 0.2 --t-final 30 --out results/mod2\n"
                     "  saphari-jax modulation --constraint paper_eq5 --out results/mod_eq5\n")
    parser.formatter_class = argparse.RawDescriptionHelpFormatter


def check_args(args) -> ModulationConfig:
    """The config of the flags, checked (an RK4 step count, a start outside the obstacle), and the folder
    refused if it holds earlier outputs (without --overwrite), before any compile."""
    cfg = ModulationConfig(**config.given(args, ModulationConfig))
    config.check(cfg)
    if cfg.t_final < 2 * cfg.dt:
        config.refuse("t_final", cfg.t_final, f"at least two RK4 steps of dt = {cfg.dt:g} s")
    if cfg.t_final / cfg.dt > MAX_STEPS:
        config.refuse("t_final", cfg.t_final, f"at most {MAX_STEPS} RK4 steps of dt {cfg.dt}")
    if cfg.start is not None:
        mod.check_outside(mod.sphere(mod.SEED_CENTER, mod.SEED_RADIUS), np.asarray([cfg.start]))
    inputs.guard_outputs(args.out, OUTPUTS, args.overwrite)
    return cfg


def detect_period(ts: np.ndarray, ps: np.ndarray, rel_tol: float = 1e-2):
    """Period of a trajectory's end: the latest earlier time it returns to its final point.

    Args:
      ts: (T,) s; ps: (T, d) m.
      rel_tol: a return counts if |p(t) - p_end| < rel_tol * (orbit diameter).

    Returns:
      (period in s or None, return distance in m or None).
    """
    half = len(ts) // 2
    seg, tseg = ps[half:], ts[half:]
    size = np.max(np.linalg.norm(seg - seg.mean(0), axis=1))
    if size < 1e-6:
        return None, None
    dist = np.linalg.norm(seg - seg[-1], axis=1)
    # local minima of the distance, excluding the end itself and its neighbourhood
    interior = (dist[1:-1] < dist[:-2]) & (dist[1:-1] <= dist[2:])
    idx = np.nonzero(interior)[0] + 1
    idx = idx[(dist[idx] < rel_tol * size) & (tseg[-1] - tseg[idx] > 10 * (ts[1] - ts[0]))]
    if idx.size == 0:
        return None, None
    k = idx[-1]
    return float(tseg[-1] - tseg[k]), float(dist[k])


def _surface_distance(ps, c, r):
    return np.linalg.norm(ps - c, axis=-1) - r


def _cube(pts: np.ndarray, margin: float = 0.08) -> tuple[np.ndarray, np.ndarray]:
    """Equal limits (lo, hi) (3,) m around pts (n, 3) m: a cube centred on their range, its
    side the largest span plus `margin` of it each way."""
    lo, hi = pts.min(0), pts.max(0)
    mid, half = 0.5 * (lo + hi), (0.5 + margin) * float((hi - lo).max())
    return mid - half, mid + half


def _crossings(traj: np.ndarray, inside: np.ndarray, most: int = 3) -> tuple[list[int], list[int]]:
    """Indices i where traj leaves the view (inside[i], not inside[i + 1]) and where it comes
    back (not inside[i], inside[i + 1]), the first `most` of each."""
    step = np.diff(inside.astype(int))
    return list(np.nonzero(step < 0)[0][:most]), list(np.nonzero(step > 0)[0][:most])


def _scene(ax, ts, traj, half: int, tail_label: str, c, r, start, goal, lo, hi) -> None:
    """The obstacle (sphere: centre c, radius r, m), start, goal and the trajectory traj (T, 3) m
    inside the cube lo, hi (3,) m, to equal scale: the transient (before index `half`) in grey,
    arrows where it leaves the view and comes back, the rest in blue."""
    from matplotlib.ticker import MaxNLocator

    u, w = np.mgrid[0:2 * np.pi:24j, 0:np.pi:12j]
    ax.plot_surface(c[0] + r * np.cos(u) * np.sin(w), c[1] + r * np.sin(u) * np.sin(w), c[2] + r * np.cos(w),
                    color="tab:red", alpha=0.35, linewidth=0, label=f"obstacle (sphere, r = {r:g} m)")
    inside = np.all((traj >= lo) & (traj <= hi), axis=1)
    shown = np.where(inside[:, None], traj, np.nan)
    ax.plot(*shown[:half + 1].T, lw=0.7, color="0.45", label=f"transient (t < {ts[half]:.0f} s)")
    ax.plot(*shown[half:].T, lw=1.2, color="tab:blue", label=tail_label)
    out, back = _crossings(traj[:half + 1], inside[:half + 1])
    size = 0.15 * float(np.max(hi - lo))
    far = float(np.max(np.linalg.norm(traj[:half + 1], axis=1)))
    label = f"arrows: the transient leaves the view (out to |p| = {far:.2g} m)" + (
        f" and comes back (t = {ts[back[0] + 1]:.1f} s)" if back else "")
    for j, (i, leaving) in enumerate([(i, True) for i in out] + [(i, False) for i in back]):
        d = traj[i + 1] - traj[i]
        d = size * d / max(np.linalg.norm(d), 1e-12)
        ax.quiver(*(traj[i] if leaving else traj[i + 1] - d), *d, color="0.15", lw=1.6, arrow_length_ratio=0.35,
                  label=label if j == 0 else "_nolegend_")
    ax.scatter(*start, color="k", marker="o", s=30, depthshade=False, label="start", zorder=5)
    ax.scatter(*goal, color="tab:green", marker="*", s=90, depthshade=False, label="goal", zorder=5)
    ax.set_xlim(lo[0], hi[0]), ax.set_ylim(lo[1], hi[1]), ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect((1.0, 1.0, 1.0))
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(4))
    ax.tick_params(labelsize=7, pad=0)
    ax.set_xlabel("x [m]", fontsize=8, labelpad=-2), ax.set_ylabel("y [m]", fontsize=8, labelpad=-2)
    ax.set_zlabel("z [m]", fontsize=8, labelpad=-4)


def figure_1(path: str | None, title: str, ts, traj, v_t, v, c, r, tail_label: str, period=None):
    """Fig. 1a or 1b: the trajectory near the obstacle (3-D), its distance to the goal and the
    Lyapunov function V over time, one legend under the panels.

    ts: (T,) s; traj: (T, 3) m (the goal at the origin); v_t, v: V's samples; c, r: the sphere.
    Saved to `path` (None: not saved); returns the Figure.
    """
    from matplotlib.figure import Figure

    c = np.asarray(c, float)
    half = len(traj) // 2
    goal, start = np.zeros(3), traj[0]
    sph = c + r * np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    lo, hi = _cube(np.concatenate([sph, start[None], goal[None], traj[half:]]))
    fig = Figure(figsize=(15, 5.6), layout="constrained")
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    _scene(ax, ts, traj, half, tail_label, c, r, start, goal, lo, hi)
    ax.set_title("trajectory near the obstacle (equal scale)", fontsize=10)
    dist = np.linalg.norm(traj, axis=1)
    ax2 = fig.add_subplot(1, 3, 2)
    near, far_ = float(np.linalg.norm(c) - r), float(np.linalg.norm(c) + r)
    ax2.axhspan(near, far_, color="tab:red", alpha=0.15, lw=0,
                label=f"the obstacle's distances from the goal ({near:.2g} to {far_:.2g} m)")
    ax2.plot(ts[:half + 1], dist[:half + 1], lw=0.8, color="0.45", label="_nolegend_")
    ax2.plot(ts[half:], dist[half:], lw=0.8, color="tab:blue", label="_nolegend_")
    ax2.set(xlabel="t [s]", ylabel="|p| [m]", yscale="log")
    ax2.set_title("distance to the goal" + (f" (period T = {period:.2f} s)" if period else ""), fontsize=10)
    ax2.grid(alpha=0.3)
    ax3 = fig.add_subplot(1, 3, 3)
    v_t, v = np.asarray(v_t), np.asarray(v)
    pos = np.where(v > 0, v, np.nan)
    ax3.plot(v_t[v_t <= ts[half]], pos[v_t <= ts[half]], lw=0.8, color="0.45", label="_nolegend_")
    ax3.plot(v_t[v_t >= ts[half]], pos[v_t >= ts[half]], lw=0.8, color="tab:blue", label="_nolegend_")
    ax3.set(xlabel="t [s]", ylabel="V(p) = (p - p̂)ᵀ P (p - p̂)", yscale="log")
    ax3.set_title("Lyapunov function V", fontsize=10)
    ax3.grid(alpha=0.3)
    fig.suptitle(title)
    fig.legend(loc="outside lower center", ncols=4, fontsize=8, frameon=False)  # every panel's named artists
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig


def summary_lines(metrics: dict, out: str, n_candidates: int) -> list[str]:
    """What `main` prints: each figure named, with its unit."""
    m, pl, op = metrics, metrics["plain"], metrics["optimal"]
    eig = ", ".join(f"{re:.3g}" + (f" {im:+.3g}i" if im else "") for re, im in m["eig_M0_A"])
    where = (f"the one of {n_candidates} candidate starts that settles on its orbit soonest" if n_candidates > 1
             else "given")
    orbit = (f"on a periodic orbit of period {pl['period']:.3f} s (it returns within "
             f"{pl['period_return_distance']:.1e} m of its last point)" if pl["period"] is not None
             else "with no period found in its second half")
    lo, hi = pl["orbit_norm_range"]
    return [
        f"modulation: start {[round(x, 3) for x in m['start']]} m ({where}); goal at the origin; obstacle: a "
        f"sphere of radius {mod.SEED_RADIUS:g} m at {[float(x) for x in mod.SEED_CENTER]} m",
        f"modulation: eigenvalues of M(0) A at the goal: {eig} (any with a positive real part makes the goal "
        "unstable for the plain modulated DS)",
        f"modulation: plain modulated DS (fig1a.png): {orbit}; distance to the goal over the second half "
        f"{lo:.3f} to {hi:.3f} m, at the end {pl['final_norm']:.3g} m; closest to the obstacle's surface "
        f"{pl['min_distance_to_surface']:.3f} m",
        f"modulation: optimal modulated velocity, {m['constraint']} (fig1b.png): distance to the goal at the end "
        f"{op['final_norm']:.2g} m; closest to the obstacle's surface {op['min_distance_to_surface']:.3f} m; "
        f"largest rise of V in one step {op['max_V_increase_per_step']:.2g} (step {m['dt']:g} s)",
        f"modulation: {m['t_final']:g} s integrated. Wrote {out}",
    ]


@inputs.one_line_errors("modulation")
def main(args) -> int:
    cfg = check_args(args)
    os.makedirs(args.out, exist_ok=True)
    a = jnp.asarray(mod.SEED_A)
    p_hat = jnp.zeros(3)
    c, r = mod.SEED_CENTER, mod.SEED_RADIUS
    obs = mod.sphere(c, r)
    mod.check_hurwitz(mod.SEED_A)
    mod.validate_obstacles(obs, 3)
    mod.check_goal(obs, p_hat)
    f = mod.linear_ds(a, p_hat)
    p_mat = mod.solve_lyapunov(a)
    v = mod.quadratic_lyapunov(p_mat, p_hat)
    params = mod.gamma_params(cfg.gamma1, cfg.a, cfg.b)
    n_steps = max(int(round(cfg.t_final / cfg.dt)), 2)

    plain = jax.jit(jax.vmap(lambda p0: mod.integrate(mod.modulated_field(f, obs), p0, cfg.dt, n_steps)))
    opt_field = mod.optimal_field(f, obs, v, p_hat, params, cfg.constraint)
    optimal = jax.jit(lambda p0: mod.integrate(opt_field, p0, cfg.dt, n_steps))

    starts = CANDIDATE_STARTS if cfg.start is None else np.asarray([cfg.start], dtype=float)
    mod.check_outside(obs, starts)
    ts, ps_all = plain(jnp.asarray(starts))
    ts, ps_all = np.asarray(ts[0]), np.asarray(ps_all)
    found = [detect_period(ts, p) for p in ps_all]
    score = [d if d is not None else np.inf for _, d in found]
    best = int(np.argmin(score))
    p0 = starts[best]
    ps = ps_all[best]
    period, ret = found[best]

    ts_o, ps_o = optimal(jnp.asarray(p0))
    ts_o, ps_o = np.asarray(ts_o), np.asarray(ps_o)
    v_plain = np.asarray(jax.vmap(v)(jnp.asarray(ps)))
    v_opt = np.asarray(jax.vmap(v)(jnp.asarray(ps_o)))
    m0 = np.asarray(mod.modulation_matrix(obs, p_hat))
    eig_m0a = np.linalg.eigvals(m0 @ mod.SEED_A)

    sub = max(1, n_steps // 400)
    metrics = {
        "start": p0.tolist(),
        "dt": cfg.dt,
        "t_final": float(ts[-1]),
        "constraint": cfg.constraint,
        "gamma_params": {"gamma1": cfg.gamma1, "a": cfg.a, "b": cfg.b},
        "eig_M0_A": [[float(e.real), float(e.imag)] for e in eig_m0a],
        "plain": {
            "final_norm": float(np.linalg.norm(ps[-1])),
            "min_distance_to_surface": float(_surface_distance(ps, c, r).min()),
            "period": period,
            "period_return_distance": ret,
            "orbit_norm_range": [float(np.linalg.norm(ps[len(ps) // 2:], axis=1).min()),
                                 float(np.linalg.norm(ps[len(ps) // 2:], axis=1).max())],
            "V_t": ts[::sub].tolist(),
            "V": v_plain[::sub].tolist(),
        },
        "optimal": {
            "final_norm": float(np.linalg.norm(ps_o[-1])),
            "min_distance_to_surface": float(_surface_distance(ps_o, c, r).min()),
            "max_V_increase_per_step": float(np.max(np.diff(v_opt))),
            "V_t": ts_o[::sub].tolist(),
            "V": v_opt[::sub].tolist(),
        },
    }
    report.write_json(os.path.join(args.out, "metrics.json"), metrics)

    n_half = len(ps_o) // 2
    at_goal = float(np.max(np.linalg.norm(ps_o[n_half:], axis=1)))
    figure_1(os.path.join(args.out, "fig1a.png"), "Fig. 1a: the plain modulated DS (eq. 1)"
             + (" ends on a periodic orbit" if period is not None else ""), ts, ps,
             metrics["plain"]["V_t"], metrics["plain"]["V"], c, r, f"t > {ts[len(ps) // 2]:.0f} s"
             + (": the periodic orbit" if period is not None else ""), period)
    figure_1(os.path.join(args.out, "fig1b.png"), f"Fig. 1b: the optimal modulated velocity ({cfg.constraint})"
             + (" reaches the goal" if at_goal < 0.01 else ""),
             ts_o, ps_o, metrics["optimal"]["V_t"], metrics["optimal"]["V"], c, r,
             f"t > {ts_o[n_half]:.0f} s: within {at_goal:.1g} m of the goal")
    print("\n".join(summary_lines(metrics, args.out, len(starts))))
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    add_arguments(p)
    raise SystemExit(main(p.parse_args()))
