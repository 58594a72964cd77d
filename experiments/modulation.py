"""`saphari-jax modulation`: DS modulation and the optimal modulated velocity (Sec. 1, Fig. 1).

For the paper's A (eq. 1) and sphere (r = 0.1, c = [0.2, 0.01, 0.1]) writes into --out:
fig1a.png (plain modulated flow: the 3-D trajectory, whole and close to the obstacle, to
equal scale on every axis, and |p| over time: the periodic orbit),
fig1b.png (optimal modulated velocity: convergence) and metrics.json.

Why every start shows the orbit: at the goal M(0) != I (Gamma(0) = 5 for the paper's
sphere), and M(0) A has eigenvalues with positive real part, so the equilibrium of the
modulated DS is unstable and the flow settles on a periodic orbit. Among a few candidate
starts the one whose trajectory is periodic soonest (smallest return distance) is plotted.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from experiments import inputs
from saphari_jax import config
from saphari_jax.config import setting
from saphari_jax import modulation as mod

OUTPUTS = ("fig1a.png", "fig1b.png", "metrics.json")
MAX_STEPS = 1_000_000  # RK4 steps t_final / dt (each trajectory is kept in memory)

CANDIDATE_STARTS = np.array(
    [[0.3, 0.1, 0.2], [0.4, -0.2, 0.1], [-0.3, 0.2, 0.3], [0.2, 0.2, -0.2], [0.35, 0.0, 0.1]]
)


@dataclasses.dataclass(frozen=True)
class ModulationConfig:
    """The Fig. 1 run: every field declares its unit, range and help (`saphari_jax.config.setting`)."""

    t_final: float = setting(60.0, "integration horizon", unit="s", lo=0, hi=1e5, lo_open=True)
    dt: float = setting(1e-3, "RK4 step", unit="s", lo=0, hi=1, lo_open=True)
    start: tuple | None = setting(None, "start point (default: searched among a few candidates)", kind="reals",
                                  size=3, unit="m", optional=True)
    constraint: str = setting("blended", "closed form of u* (see saphari_jax.modulation)", choices=mod.CONSTRAINTS)
    gamma1: float = setting(0.5, "gamma_1 of the distance function gamma", lo=0, hi=1e6, lo_open=True)
    a: float = setting(1.0, "a of the distance function gamma", lo=0, hi=1e6, lo_open=True)
    b: float = setting(1.0, "b of the distance function gamma", lo=0, hi=1e6, lo_open=True)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="results/modulation", help="output directory")
    config.add_flags(parser, ModulationConfig)
    parser.add_argument("--overwrite", action="store_true", help="replace the outputs of an earlier run in --out")


def check_args(args) -> ModulationConfig:
    """The config of the flags, checked (an RK4 step count, a start outside the obstacle), and the folder
    refused if it holds earlier outputs (without --overwrite), before any compile."""
    cfg = ModulationConfig(**config.given(args, ModulationConfig))
    config.check(cfg)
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


def _cube(pts: np.ndarray, margin: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Equal limits (lo, hi) (3,) m around pts (n, 3) m: a cube centred on their range, its
    side the largest span plus `margin` of it each way."""
    lo, hi = pts.min(0), pts.max(0)
    mid, half = 0.5 * (lo + hi), (0.5 + margin) * float((hi - lo).max())
    return mid - half, mid + half


def _scene(ax, sph, traj, half: int, t_half: float, lo: np.ndarray, hi: np.ndarray) -> None:
    """Draws the sphere (sph: x, y, z grids, m), the trajectory traj (T, 3) m split at index
    `half` (time t_half, s) into transient and tail, and the goal, inside the limits lo, hi
    (3,) m (points outside are left out) in a cubic box: a metre is as long on every axis."""
    shown = np.where(np.all((traj >= lo) & (traj <= hi), axis=1, keepdims=True), traj, np.nan)
    ax.plot_surface(*sph, color="tab:red", alpha=0.35, linewidth=0)
    ax.plot(*shown[:half + 1].T, lw=0.6, color="0.6", label="transient")
    ax.plot(*shown[half:].T, lw=1.0, color="tab:blue", label=f"t > {t_half:.0f} s")
    ax.scatter(0, 0, 0, color="tab:green", marker="*", s=60, label="goal")
    ax.set_xlim(lo[0], hi[0]), ax.set_ylim(lo[1], hi[1]), ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.legend(loc="upper left", fontsize=7)


@inputs.one_line_errors("modulation")
def main(args) -> int:
    cfg = check_args(args)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    with open(os.path.join(args.out, "metrics.json"), "w") as fh:
        json.dump(metrics, fh, indent=1)

    u, w = np.mgrid[0:2 * np.pi:24j, 0:np.pi:12j]
    sph = [c[0] + r * np.cos(u) * np.sin(w), c[1] + r * np.sin(u) * np.sin(w), c[2] + r * np.cos(w)]
    sph_pts = np.stack(sph, -1).reshape(-1, 3)
    goal = np.asarray(p_hat)[None]
    for name, traj, title in (("fig1a.png", ps, "plain modulated DS: periodic orbit"),
                              ("fig1b.png", ps_o, f"optimal modulated velocity ({cfg.constraint})")):
        fig = plt.figure(figsize=(15, 4.8))
        half = len(traj) // 2
        views = (("whole run", traj), (f"close-up: obstacle, goal and t > {ts[half]:.0f} s", traj[half:]))
        for i, (sub_title, shown) in enumerate(views):
            ax = fig.add_subplot(1, 3, i + 1, projection="3d")
            _scene(ax, sph, traj, half, ts[half], *_cube(np.concatenate([shown, sph_pts, goal])))
            ax.set_title(sub_title, fontsize=10)
        ax2 = fig.add_subplot(1, 3, 3)
        ax2.plot(ts, np.linalg.norm(traj, axis=1), lw=0.8)
        ax2.set_xlabel("t [s]"), ax2.set_ylabel("|p| [m]")
        if name == "fig1b.png":
            ax2.set_yscale("log")
        elif period is not None:
            ax2.set_title(f"period T = {period:.3f} s", fontsize=10)
        ax2.grid(alpha=0.3)
        fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(os.path.join(args.out, name), dpi=120)
        plt.close(fig)
    print(json.dumps({k: metrics[k] for k in ("start", "eig_M0_A")}))
    print(json.dumps({k: {kk: vv for kk, vv in metrics[k].items() if kk not in ("V", "V_t")}
                      for k in ("plain", "optimal")}))
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    add_arguments(p)
    raise SystemExit(main(p.parse_args()))
