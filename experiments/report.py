"""What a pushing run reports: metrics by phase, the paper's claims checked in numbers, figures.

Phases of a 10 s rollout (eq. 24, window reading): "window", the planned movement
[t_on, t_off]; "after", the rest of the rollout after t_off; "whole", every step.
Figures use matplotlib `Figure` objects (no pyplot global state).
"""

from __future__ import annotations

import csv
import json
import math
import os
import re

import numpy as np

from experiments import inputs

# two-sided 95 % quantiles of Student's t, df = 1..30 (df > 30: the normal 1.96)
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
         2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
         2.060, 2.056, 2.052, 2.048, 2.045, 2.042)

# Thresholds of the claims (the paper states them in words; these are the numbers checked)
WINDOW_ERR_DROP = 0.40  # the learned window error is at least 40 % below the initial one
WINDOW_ERR_MAX = 0.035  # m/s, ... and at most this
PEAK_MAX = 0.2  # m/s, the learned x2 velocity peak stays below this
# m: the learned policy still delivers the box, at most this short of where the demonstration
# leaves it along x2 (the push direction) and at most this off it across (x1). Pushing it further
# along the edge is reported, not refused: the paper's cost does not see the box, every learned
# policy ends past the demonstration's box, and by how much changes from one rounding-level
# difference in the physics to the next (learning through contact is chaotic).
BOX_TOL = 0.02
# "C-PI2 needs its stiffness learning": the configured learners' final noise-free cost is at most
# this fraction of the attractor-only learners' (same seeds, noise and rollouts; mean over seeds),
# and their window velocity error is no worse
ABLATION_COST_RATIO = 0.95
# "the robot learns to increase its stiffness when the task requires it": the largest stiffness
# eigenvalue rises by at least this much over eq. (24)'s window (the push) ...
K_RISE_MIN = 40.0  # N/m
K_RISE_AFTER_MAX = 0.5  # ... and after the window by at most this fraction of the window's rise


SOFTWARE = ("jax", "jaxlib", "numpy", "mujoco", "mujoco-mjx", "optax")


def software(extra: tuple = ()) -> dict:
    """Versions of Python and of the packages a result depends on, `extra` ones too (contact
    makes learning chaotic: another release of one of them can take another learning path)."""
    import platform
    from importlib import metadata

    import os

    # the cores a duration was measured on
    out = {"python": platform.python_version(), "machine": platform.machine(), "cpu_cores": os.cpu_count()}
    for name in SOFTWARE + tuple(extra):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def ci95(x, axis=0) -> np.ndarray:
    """Half-width of the 95 % confidence interval of the mean over `axis` (Student's t); NaN for n < 2."""
    x = np.asarray(x, float)
    n = x.shape[axis]
    if n < 2:
        return np.full(np.delete(x.shape, axis), np.nan)
    t = _T975[n - 2] if n - 1 <= len(_T975) else 1.96
    return t * np.std(x, axis=axis, ddof=1) / math.sqrt(n)


def bootstrap_ci(y, level: float = 0.95, n_boot: int = 1000, seed: int = 0):
    """(lo, hi): percentile bootstrap CI of the mean over the first axis (random seeds), or None for
    fewer than 2. It lies within the values' range: a non-negative quantity keeps a non-negative band."""
    y = np.asarray(y, float)
    n = y.shape[0]
    if n < 2:
        return None
    counts = np.random.default_rng(seed).multinomial(n, np.full(n, 1.0 / n), size=n_boot)  # (B, S)
    means = np.tensordot(counts / n, y, axes=1)  # (B, ...)
    q = 100 * (1 - level) / 2
    return np.percentile(means, q, axis=0), np.percentile(means, 100 - q, axis=0)


def strict_json(obj):
    """`obj` with NumPy values as Python ones and non-finite floats as None, recursively: what
    `json.dumps(..., allow_nan=False)` writes as strict JSON (null, never NaN or Infinity)."""
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict_json(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path: str, obj, **kw) -> None:
    """Writes `obj` to `path` as strict JSON (`strict_json`), indented."""
    with open(path, "w") as f:
        json.dump(strict_json(obj), f, indent=1, allow_nan=False, **kw)


def _phase_mean(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per random seed mean of x (S, N, ...) over the steps in mask (N,); NaN where the phase has none."""
    if not mask.any():
        return np.full((x.shape[0],) + x.shape[2:], np.nan)
    return np.mean(x[:, mask], 1)


def phase_masks(t: np.ndarray, window: tuple[float, float]) -> dict:
    """name -> (N,) bool over the observation times t (s)."""
    win = (t >= window[0]) & (t <= window[1])
    return {"window": win, "after": t > window[1], "whole": np.ones_like(win)}


def rollout_summary(res, window, v_target: float, x_obj_ref=None, push_dir=None) -> dict:
    """Per random seed (leading S axis) scalars of noise-free rollouts with traces.

    Args:
      res: a batched `RolloutResult` with traces (host arrays).
      window: s, (t_on, t_off).
      v_target: m/s, the target speed along x2.
      x_obj_ref: (S, 3) m, where the demonstration leaves the box (for `box_vs_demo`).
      push_dir: (3,) unit push direction (default x2): stiffness along it and across it.
    """
    obs = res.trace.obs
    t = np.asarray(obs.t[0])
    v2 = np.asarray(obs.xd[..., 1])  # (S, N) m/s
    f = np.linalg.norm(np.asarray(obs.f_ext), axis=-1)  # (S, N) N
    k = np.asarray(res.metrics["k_eig"])  # (S, N, 3) N/m
    kmat = np.asarray(res.trace.action.k)  # (S, N, 3, 3) N/m
    u = np.asarray(push_dir if push_dir is not None else (0.0, 1.0, 0.0), float)
    u_across = np.array([-u[1], u[0], 0.0]) / np.linalg.norm(u[:2])  # horizontal, normal to the push
    k_along = np.einsum("i,snij,j->sn", u, kmat, u)  # (S, N) N/m, u^T K u
    k_across = np.einsum("i,snij,j->sn", u_across, kmat, u_across)
    out = {}
    for name, mk in phase_masks(t, window).items():
        out[f"{name}_speed_err"] = _phase_mean(np.abs(v2 - (v_target if name == "window" else 0.0)), mk)
        out[f"{name}_f_ext_mean"] = _phase_mean(f, mk)
        out[f"{name}_k_eig_max_mean"] = _phase_mean(k[..., -1], mk)
        out[f"{name}_k_along_mean"] = _phase_mean(k_along, mk)
        out[f"{name}_k_across_mean"] = _phase_mean(k_across, mk)
        if "tau_ext" in res.metrics:
            out[f"{name}_tau_ext_mean"] = _phase_mean(np.asarray(res.metrics["tau_ext"]), mk)
    out["whole_speed_err"] = np.mean(np.abs(v2 - np.where(phase_masks(t, window)["window"], v_target, 0.0)), 1)
    out["peak_v2"] = np.max(v2, 1)
    out["cost_vel_err_mean"] = np.mean(np.asarray(res.metrics["vel_err"]), 1)
    x_obj = np.asarray(obs.x_obj)
    out["box_travel"] = np.linalg.norm(x_obj[:, -1] - x_obj[:, 0], axis=-1)
    out["final_box"] = x_obj[:, -1]
    if x_obj_ref is not None:
        out["box_vs_demo"] = np.linalg.norm(x_obj[:, -1] - np.asarray(x_obj_ref), axis=-1)
    out["max_pusher_z"] = np.max(np.asarray(obs.x[..., 2]), 1)
    out["diverged"] = np.asarray(res.diverged)
    return {k: np.asarray(v).tolist() for k, v in out.items()}


def ablation_claim(final: dict, cost1, ablation: dict | None) -> dict:
    """"C-PI2 needs its stiffness learning": the configured learners against the attractor-only ones.

    ablation: the attractor-only learners' final summary with its "cost", or None (not run).
    """
    claim = ("C-PI2 needs its stiffness learning: it beats the same learners with the stiffness exploration "
             f"off (attractors only; same random seeds, noise and rollouts): final noise-free cost <= "
             f"{ABLATION_COST_RATIO}x theirs and window mean |v2 - 0.1| no worse (means over random seeds)")
    if ablation is None:
        return {"claim": claim, "measured": "not run (ablation off, or no stiffness exploration to switch off)",
                "pass": False}
    r = float(np.mean(cost1) / np.mean(ablation["cost"]))
    e1, ea = float(np.mean(final["window_speed_err"])), float(np.mean(ablation["window_speed_err"]))
    return {"claim": claim,
            "measured": f"cost {np.mean(cost1):.4g} vs {np.mean(ablation['cost']):.4g} ({r:.3f}x); window error "
                        f"{e1:.4f} vs {ea:.4f} m/s",
            "pass": bool(r <= ABLATION_COST_RATIO and e1 <= ea)}


def stiffness_claim(init: dict, final: dict) -> dict:
    """"The robot learns to increase its stiffness when the task requires it": during the push, not after."""
    rise = {ph: float(np.mean(final[f"{ph}_k_eig_max_mean"]) - np.mean(init[f"{ph}_k_eig_max_mean"]))
            for ph in ("window", "after")}
    d = lambda k: float(np.mean(final[k]) - np.mean(init[k])) if k in final and k in init else float("nan")  # noqa: E731
    along, across = d("window_k_along_mean"), d("window_k_across_mean")
    return {"claim": "the robot learns to increase its stiffness when the task requires it: the largest stiffness "
                     f"eigenvalue rises by >= {K_RISE_MIN:.0f} N/m over the window (the push) and after it by at most "
                     f"{K_RISE_AFTER_MAX:.0%} of that (means over random seeds)",
            "measured": f"{rise['window']:+.0f} N/m in the window, {rise['after']:+.0f} N/m after it"
                        + (f"; in the window {along:+.0f} N/m along the push, {across:+.0f} N/m across it"
                           if np.isfinite(along) and np.isfinite(across) else ""),
            "pass": bool(rise["window"] >= K_RISE_MIN and rise["after"] <= K_RISE_AFTER_MAX * rise["window"])}


def claims(init: dict, final: dict, cost0, cost1, ablation: dict | None = None, varied: dict | None = None
           ) -> list[dict]:
    """The paper's statements of Sec. 2.4 checked on the run: statement, measured, pass.

    ablation: the attractor-only learners' final summary with "cost" (`ablation_claim`), or None.
    varied: a varied scene's `varied_summary`: its two stiffness claims (`varied_claims`) replace the
    deterministic scene's.
    """
    e0, e1 = np.mean(init["window_speed_err"]), np.mean(final["window_speed_err"])
    p0, p1 = np.mean(init["peak_v2"]), np.mean(final["peak_v2"])
    f0, f1 = np.mean(init["whole_f_ext_mean"]), np.mean(final["whole_f_ext_mean"])
    d = np.asarray(final["final_box"]) - np.asarray(init["final_box"])  # (S, 3) m, learned - demonstration
    along, across = d[:, 1], np.abs(d[:, 0])
    c0, c1 = np.asarray(cost0), np.asarray(cost1)
    rows = [
        {"claim": "Fig. 3: after learning the velocity is significantly closer to the constant 0.1 m/s "
                  f"(window mean |v2 - 0.1| falls by >= {WINDOW_ERR_DROP:.0%} and ends <= {WINDOW_ERR_MAX} m/s, "
                  "mean over random seeds)",
         "measured": f"{e0:.4f} -> {e1:.4f} m/s ({e1 / e0 - 1:+.0%})",
         "pass": bool(e1 <= (1 - WINDOW_ERR_DROP) * e0 and e1 <= WINDOW_ERR_MAX)},
        {"claim": f"Fig. 3: the initial velocity presents high peaks; the learned one does not (peak v2 < {PEAK_MAX} m/s)",
         "measured": f"peak {p0:.3f} -> {p1:.3f} m/s (mean over random seeds)",
         "pass": bool(p0 > PEAK_MAX and p1 < PEAK_MAX)},
        {"claim": "Fig. 4: the forces exerted on the object are reduced (mean |f_ext| over the rollout falls "
                  "while every learned policy still delivers the box: at most "
                  f"{BOX_TOL * 100:.0f} cm short of the demonstration's along x2 and {BOX_TOL * 100:.0f} cm off it "
                  "across)",
         "measured": f"{f0:.2f} -> {f1:.2f} N; box vs demonstration: {np.min(along) * 100:+.1f} to "
                     f"{np.max(along) * 100:+.1f} cm along x2, at most {np.max(across) * 100:.1f} cm across",
         "pass": bool(f1 < f0 and np.all(along >= -BOX_TOL) and np.all(across <= BOX_TOL))},
    ]
    if "whole_tau_ext_mean" in init:  # the arm: T_ext of eq. (22), the joint-torque estimate
        t0, t1 = np.mean(init["whole_tau_ext_mean"]), np.mean(final["whole_tau_ext_mean"])
        rows.append({"claim": "Fig. 4 (arm): the estimated external joint torques |T_ext| are reduced (mean over "
                              "the rollout)",
                     "measured": f"{t0:.2f} -> {t1:.2f} N m", "pass": bool(t1 < t0)})
    where = ""
    if varied is not None:  # the expected costs over the fresh scenes, as the learning curve ends
        c0, c1 = np.asarray(varied["c_pi2"]["expected_cost_initial"]), np.asarray(varied["c_pi2"]["expected_cost"])
        where = f" (expected costs over {varied['n_eval_draws']} fresh scenes)"
    rows.append({"claim": "C-PI2 lowers the cost for every random seed (learning curve)",
                 "measured": "cost ratio initial/final per random seed: "
                             + ", ".join(f"{a / b:.2f}" for a, b in zip(c0, c1)) + where,
                 "pass": bool(np.all(c1 < c0))})
    if varied is not None:
        return rows + varied_claims(varied)
    rows.append(ablation_claim(final, cost1, ablation))
    rows.append(stiffness_claim(init, final))
    return rows


def _window_rise(summ0: dict, summ1: dict, key: str) -> float:
    """Mean over random seeds of a window metric's change from the initial to the final policies."""
    return float(np.mean(summ1[f"window_{key}"]) - np.mean(summ0[f"window_{key}"]))


def varied_summary(cfg, window, group, c0, r0, c1, r1, expected, push_dir) -> dict:
    """A varied scene's numbers behind claims (a) and (b), means over random seeds.

    expected: ((costs, results) initial, (costs, results) final), each (learners, draws), in the
    fresh drawn scenes. Per learner group: the final expected cost and window error over the
    draws; the noise-free stiffness rise in the window (largest eigenvalue, along and across the
    push); for the deterministic control, the same from its nominal-scene policies.
    """
    import jax

    (e0, er0), (e1, er1) = expected
    take = lambda tree, idx: jax.tree.map(lambda a: np.asarray(a)[np.asarray(idx)], tree)  # noqa: E731
    out = {"n_draws": cfg.n_draws, "n_eval_draws": cfg.n_eval_draws,
           "ranges": {k: v for k, v in cfg.physics_config().__dict__.items()
                      if k.startswith(("vary_", "perturb_"))}}
    for name, idx in (("c_pi2", group("c_pi2")), ("attractors_only", group("attractors_only")),
                      ("control_c_pi2", group("c_pi2", "deterministic")),
                      ("control_attractors_only", group("attractors_only", "deterministic"))):
        if not idx:
            continue
        v2 = np.asarray(take(er1, idx).trace.obs.xd[..., 1])  # (S, M, N) m/s
        t = np.asarray(er1.trace.obs.t[0, 0])
        win = phase_masks(t, window)["window"]
        s0 = rollout_summary(take(r0, idx), window, cfg.v_target, push_dir=push_dir)
        s1 = rollout_summary(take(r1, idx), window, cfg.v_target, push_dir=push_dir)
        out[name] = {
            "expected_cost_initial": np.mean(np.asarray(e0)[idx], 1).tolist(),
            "expected_cost": np.mean(np.asarray(e1)[idx], 1).tolist(),
            "expected_window_speed_err": np.mean(np.abs(v2[..., win] - cfg.v_target), (1, 2)).tolist(),
            "nominal_cost": np.asarray(c1)[idx].tolist(),
            "k_rise_window": _window_rise(s0, s1, "k_eig_max_mean"),
            "k_rise_window_along": _window_rise(s0, s1, "k_along_mean"),
            "k_rise_window_across": _window_rise(s0, s1, "k_across_mean"),
        }
    return out


# (b): the largest stiffness eigenvalue's window rise in the varied scene exceeds the deterministic control's by this
K_EXCESS_MIN = 40.0  # N/m


def varied_claims(v: dict) -> list[dict]:
    """Claims (a) and (b) of a varied scene, against the attractor-only twins and the deterministic control."""
    a = ("(a) under per-rollout variability C-PI2 needs its stiffness learning: final expected cost over "
         f"{v['n_eval_draws']} fresh scenes <= {ABLATION_COST_RATIO}x the attractor-only learners' (same seeds, "
         "noise, rollouts and scenes) and its window error no worse (means over random seeds)")
    if "attractors_only" not in v:
        rows = [{"claim": a, "measured": "not run (no attractor-only twins: ablation off, or no stiffness "
                                         "exploration to switch off)", "pass": False}]
    else:
        c, t = v["c_pi2"], v["attractors_only"]
        r = float(np.mean(c["expected_cost"]) / np.mean(t["expected_cost"]))
        e1, ea = float(np.mean(c["expected_window_speed_err"])), float(np.mean(t["expected_window_speed_err"]))
        det = ""
        if "control_c_pi2" in v and "control_attractors_only" in v:
            ratio = np.mean(v["control_c_pi2"]["nominal_cost"]) / np.mean(v["control_attractors_only"]["nominal_cost"])
            det = f"; deterministic scene: {ratio:.3f}x"
        rows = [{"claim": a, "measured": f"expected cost {np.mean(c['expected_cost']):.4g} vs "
                                         f"{np.mean(t['expected_cost']):.4g} ({r:.3f}x); window error {e1:.4f} vs "
                                         f"{ea:.4f} m/s{det}",
                 "pass": bool(r <= ABLATION_COST_RATIO and e1 <= ea)}]
    b = ("(b) under per-rollout variability the robot raises its stiffness where the task requires it: the largest "
         f"stiffness eigenvalue's rise in eq. (24)'s window exceeds the same learners' in the deterministic scene "
         f"by >= {K_EXCESS_MIN:.0f} N/m (under the paper's PSD noise that rise is the noise's drift)")
    if "control_c_pi2" not in v:
        rows.append({"claim": b, "measured": "not run (control off)", "pass": False})
        return rows
    c, d = v["c_pi2"], v["control_c_pi2"]
    excess = c["k_rise_window"] - d["k_rise_window"]
    rows.append({"claim": b, "measured": f"{c['k_rise_window']:+.0f} vs {d['k_rise_window']:+.0f} N/m "
                                         f"(excess {excess:+.0f} N/m); excess along the push "
                                         f"{c['k_rise_window_along'] - d['k_rise_window_along']:+.0f} N/m, across it "
                                         f"{c['k_rise_window_across'] - d['k_rise_window_across']:+.0f} N/m",
                 "pass": bool(excess >= K_EXCESS_MIN)})
    return rows


def claims_markdown(rows: list[dict]) -> str:
    lines = ["| paper's statement | measured | pass |", "| --- | --- | --- |"]
    lines += [f"| {r['claim']} | {r['measured']} | {'yes' if r['pass'] else 'no'} |" for r in rows]
    return "\n".join(lines) + "\n"


CI_LABEL = "95 % CI of the mean (bootstrap)"


def band(ax, t, y, color, label) -> None:
    """Mean over random seeds (line) and its 95 % bootstrap CI (band), each named for the legend;
    one seed: the line alone, labelled so."""
    y = np.asarray(y, float)
    n = y.shape[0]
    ci = bootstrap_ci(y)
    if ci is None:
        ax.plot(t, y[0], color=color, lw=1.2, label=f"{label} (1 random seed, no band)")
        return
    ax.fill_between(t, *ci, color=color, alpha=0.2, lw=0, label=f"{label}: {CI_LABEL}")
    ax.plot(t, np.mean(y, 0), color=color, lw=1.2, label=f"{label}: mean of {n} random seeds")


def legend_below(fig, ncols: int = 2) -> None:
    """One legend for the figure, under its axes (a constrained-layout figure): it covers no data."""
    fig.legend(loc="outside lower center", ncols=ncols, fontsize=7, frameon=False)


def trace_series(r0) -> list[tuple]:
    """(name, trace of a RolloutResult -> (S, N) array, y label, title) of every trace figure."""
    series = [
        ("velocity", lambda r: np.asarray(r.trace.obs.xd[..., 1]), "x2 velocity [m/s]",
         "Fig. 3: end-effector velocity in x2"),
        ("ext_force", lambda r: np.linalg.norm(np.asarray(r.trace.obs.f_ext), axis=-1), "|f_ext| [N]",
         "Fig. 4: external force on the end-effector"),
        ("stiffness", lambda r: np.asarray(r.metrics["k_eig"])[..., -1], "largest eigenvalue of K [N/m]",
         "Stiffness: largest eigenvalue of K(t)"),
    ]
    if "tau_ext" in r0.metrics:
        series.insert(2, ("ext_torque", lambda r: np.asarray(r.metrics["tau_ext"]), "|T_ext| [N m]",
                          "Fig. 4: estimated external joint torques"))
    return series


def trace_figure(t, y0, y1, ylabel: str, title: str, total_rollouts: int, window, v_target=None):
    """One trace figure: initial (y0) and learned (y1) (S, N) traces over t (N,) s, mean and 95 %
    bootstrap CI over random seeds, eq. (24)'s window shaded, the target speed where given."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.2), layout="constrained")
    ax = fig.subplots()
    ax.axvspan(window[0], window[1], color="0.92", lw=0, label="planned movement (eq. 24 window)")
    band(ax, t, y0, "C0", "initial (demonstration)")
    band(ax, t, y1, "C3", f"after C-PI² ({total_rollouts} rollouts)")
    if v_target is not None:
        tgt = np.where((t >= window[0]) & (t <= window[1]), v_target, 0.0)
        ax.plot(t, tgt, color="C2", ls="--", lw=1, label=f"target {v_target} m/s (eq. 24)")
    ax.set(xlabel="t [s]", ylabel=ylabel, title=title)
    legend_below(fig)
    return fig


def trace_figures(out: str, t, r0, r1, seeds, total_rollouts: int, v_target: float, window,
                  per_seed: bool = False) -> list[str]:
    """Figs. 3-4 and the stiffness eigenvalues: initial vs learned, mean and 95 % CI over random seeds."""
    written = []
    groups = [("", slice(None), f"mean over {len(seeds)} random seeds" if len(seeds) > 1 else f"random seed {seeds[0]}")]
    if per_seed:
        groups += [(f"_seed{s}", slice(i, i + 1), f"random seed {s}") for i, s in enumerate(seeds)]
    for name, fn, ylabel, title in trace_series(r0):
        y0, y1 = fn(r0), fn(r1)
        for suffix, sl, what in groups:
            fig = trace_figure(t, y0[sl], y1[sl], ylabel, f"{title} ({what})", total_rollouts, window,
                               v_target if name == "velocity" else None)
            path = os.path.join(out, f"{name}{suffix}.png")
            fig.savefig(path, dpi=110)
            written.append(path)
    return written


def learning_curve_plot(rolls, curve, seeds):
    """The learning-curve Figure: cost of the noise-free policy against rollouts, every random seed,
    their mean and its 95 % bootstrap CI."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4.6), layout="constrained")
    ax = fig.subplots()
    n = curve.shape[0]
    if n > 1:
        for i in range(n):
            ax.plot(rolls, curve[i], color="0.6", lw=0.7, label="each random seed" if i == 0 else "_nolegend_")
        ax.fill_between(rolls, *bootstrap_ci(curve), color="C3", alpha=0.2, lw=0, label=CI_LABEL)
    ax.plot(rolls, np.mean(curve, 0), "o-", ms=3, color="C3",
            label=f"mean over {n} random seeds" if n > 1 else f"random seed {seeds[0]}")
    ax.set(xlabel="rollouts", ylabel="cost S(τ₀) of the noise-free policy",
           title="C-PI² on pushing: learning curve")
    ax.ticklabel_format(axis="y", style="sci", scilimits=(0, 0))
    legend_below(fig, ncols=3)
    return fig


def learning_curve_figure(out: str, rolls, curve, seeds) -> str:
    """learning_curve.png of `learning_curve_plot`; its path."""
    path = os.path.join(out, "learning_curve.png")
    learning_curve_plot(rolls, curve, seeds).savefig(path, dpi=110)
    return path


def write_push(out, cfg, window, rows, c0, r0, c1, r1, timing, per_seed: bool = False, physics_check=None,
               expected=None):
    """metrics.json (phases, claims, the GPU preset's physics check where it ran), updates.csv,
    traces.csv, claims.md and the figures of a `push` run (`cfg`: its PushConfig, `window`: eq. (24)'s
    [t_on, t_off] in s; r0, r1: traced RolloutResults of the initial and learned policies, c0, c1 their costs;
    `expected`: in a varied scene, ((costs, results) initial, (costs, results) final) of every learner in
    the fresh drawn scenes, leading (learners, draws))."""
    import jax

    s = len(cfg.seeds)
    labels = cfg.learner_labels()
    group = lambda learner, scene="varied": [i for i, lb in enumerate(labels)  # noqa: E731
                                             if lb["learner"] == learner and lb.get("scene", "varied") == scene]
    first = lambda tree, sl: jax.tree.map(lambda a: np.asarray(a)[sl], tree)  # noqa: E731
    abl = None
    push_dir = push_direction(cfg)
    if cfg.runs_ablation:  # the same seeds with the stiffness exploration off
        ia = np.array(group("attractors_only"))
        abl = rollout_summary(first(r1, ia), window, cfg.v_target, push_dir=push_dir)
        abl["cost"] = np.asarray(c1)[ia].tolist()
    varied = None
    if expected is not None:
        varied = varied_summary(cfg, window, group, c0, r0, c1, r1, expected, push_dir)
    c0, r0, c1, r1 = (first(x, slice(0, s)) for x in (c0, r0, c1, r1))
    all_rows = rows
    rows = [r for r in rows if r.get("learner", "c_pi2") == "c_pi2" and r.get("scene", "varied") == "varied"]
    init = rollout_summary(r0, window, cfg.v_target, push_dir=push_dir)
    final = rollout_summary(r1, window, cfg.v_target, x_obj_ref=init["final_box"], push_dir=push_dir)
    if abl is not None:
        abl["box_vs_demo"] = np.linalg.norm(np.asarray(abl["final_box"]) - np.asarray(init["final_box"]),
                                            axis=-1).tolist()
    init["box_vs_demo"] = [0.0] * s
    init["cost"], final["cost"] = np.asarray(c0).tolist(), np.asarray(c1).tolist()
    # the learning curve: noise-free cost of the policy learned from `rollouts` rollouts (in a varied scene: its
    # mean over each update's drawn scenes, and at the end over the fresh ones)
    n_tells = cfg.n_tells
    curve = np.full((s, n_tells + 1), np.nan)
    rolls = np.zeros(n_tells + 1)
    for r in rows:
        i = cfg.seeds.index(r["seed"])
        curve[i, r["tell"] - 1] = r["cost"]
        rolls[r["tell"] - 1] = r["rollouts"]
    curve[:, -1], rolls[-1] = (c1 if varied is None else varied["c_pi2"]["expected_cost"]), cfg.total_rollouts
    ratio = np.asarray(c0) / np.asarray(c1)
    # flag learned policies that stopped pushing the box (bypass detector)
    skipped = [seed for seed, a, b in zip(cfg.seeds, init["box_travel"], final["box_travel"]) if b < 0.5 * a]
    checked = [{**c, "measured": _na(c["measured"])} for c in claims(init, final, c0, c1, abl, varied)]
    t = np.asarray(r0.trace.obs.t[0])
    metrics = {
        "config": cfg.to_dict(),
        "target_window_s": list(window),
        "rollout_s": [float(t[0]), float(t[-1])],  # the first and last observation times
        "phases_without_samples": [ph for ph, mk in phase_masks(t, window).items() if not mk.any()],
        "initial": init,
        "final": final,
        **({"final_attractors_only": abl} if abl is not None else {}),
        **({"varied_scene": varied} if varied is not None else {}),
        "cost_ratio_initial_over_final": ratio.tolist(),
        "cost_ratio_mean": float(np.mean(ratio)),
        "n_rollouts_diverged_during_learning": int(sum(r["n_diverged"] for r in rows)),
        "random_seeds_no_longer_pushing_the_box": skipped,
        "claims": checked,
        **({"physics_check": physics_check} if physics_check is not None else {}),
        "software": software(),
        "timing_s": timing,
        "checkpoint": inputs.checkpoint_record(out),  # the checkpoint these results come from
    }
    metrics = strict_json(metrics)
    write_json(os.path.join(out, "metrics.json"), metrics)
    with open(os.path.join(out, "claims.md"), "w") as f:
        f.write(claims_markdown(checked))
    with open(os.path.join(out, "updates.csv"), "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(all_rows[0].keys()))
        wr.writeheader()
        wr.writerows(all_rows)
    with open(os.path.join(out, "traces.csv"), "w", newline="") as f:
        wr = csv.writer(f)
        head = ["t"]
        for tag in ("initial", "learned"):
            head += [f"{tag}_v2", f"{tag}_f_ext"] + [f"{tag}_k_eig_{i}" for i in range(3)]
        wr.writerow(["seed"] + head)
        for i, seed in enumerate(cfg.seeds):
            cols = [t]
            for res in (r0, r1):
                cols += [res.trace.obs.xd[i, :, 1], np.linalg.norm(res.trace.obs.f_ext[i], axis=-1)]
                cols += list(np.asarray(res.metrics["k_eig"][i]).T)
            for row in np.stack(cols, axis=1):
                wr.writerow([seed] + [f"{v:.6g}" for v in row])
    learning_curve_figure(out, rolls, curve, list(cfg.seeds))
    trace_figures(out, t, r0, r1, list(cfg.seeds), cfg.total_rollouts, cfg.v_target, window, per_seed)

    print_push(metrics, out)


def push_direction(cfg) -> np.ndarray:
    """(3,) unit horizontal direction of the push (start to goal) of a PushConfig."""
    from experiments.pushing_task import start_goal
    from saphari_jax.envs.scene import channel_direction

    return channel_direction(*start_goal(cfg))


PUSH_FILES = ("metrics.json", "claims.md", "updates.csv", "traces.csv", "learning_curve.png", "velocity.png",
              "ext_force.png", "stiffness.png")  # what every finished push run leaves


def finished_push(out: str, cfg: dict) -> dict | None:
    """The metrics.json a finished push run of config `cfg` (a dict) left in `out`, or None: none there, or one
    of the run's files missing (a run stopped while writing them: `--resume` writes them again). A metrics.json
    not written from the checkpoint in `out` (`inputs.check_record`: another config or another digest) is
    refused (`InputError`)."""
    files = PUSH_FILES + (("ext_torque.png",) if cfg.get("robot") == "arm" else ())
    if not all(os.path.isfile(os.path.join(out, f)) for f in files):
        return None
    try:
        with open(os.path.join(out, "metrics.json")) as f:
            metrics = json.load(f)
    except (OSError, ValueError):
        return None
    if not isinstance(metrics, dict):
        return None
    from saphari_jax.engine import checkpoint

    inputs.check_record(out, "metrics.json", metrics, checkpoint.read(os.path.join(out, inputs.CKPT))[1])
    return metrics


def _na(text: str) -> str:
    """A measured text with its NaN figures (a phase without samples) as "n/a"."""
    text = re.sub(r"[+-]?\bnan\b%?", "n/a", text)
    return re.sub(r"n/a (->|vs) n/a", "n/a", text)


def _mean_of(d: dict, key: str) -> float | None:
    """Mean over random seeds of d[key]; None where the key is missing or a value is null or NaN."""
    v = d.get(key)
    a = np.asarray([np.nan if x is None else x for x in np.ravel(v)] if v is not None else [], float)
    return float(np.mean(a)) if a.size and np.all(np.isfinite(a)) else None


def _change(init: dict, final: dict, key: str, fmt: str, unit: str = "") -> str:
    """"a -> b unit": the means over random seeds of init[key] and final[key], or "n/a (...)"."""
    a, b = _mean_of(init, key), _mean_of(final, key)
    if a is None or b is None:
        return "n/a (no samples in the phase)" if key.split("_")[0] in ("window", "after") else "n/a"
    return f"{a:{fmt}} -> {b:{fmt}}" + (f" {unit}" if unit else "")


def phase_note(metrics: dict) -> str | None:
    """One line on the phases of eq. (24)'s reading that the rollout holds no or part of, or None."""
    empty = metrics.get("phases_without_samples") or []
    window, span = metrics.get("target_window_s"), metrics.get("rollout_s")
    if not window or not span or (not empty and window[1] <= span[1]):
        return None
    what = {"window": "in the window (the planned movement)", "after": "after the window", "whole": "at all"}
    head = f"the rollout ends at {span[1]:g} s and eq. (24)'s window is [{window[0]:g}, {window[1]:g}] s: "
    if empty:
        return (head + "no samples " + " or ".join(what[p] for p in empty)
                + ", so those figures are n/a here and null in metrics.json")
    return head + f"the window's figures cover [{window[0]:g}, {span[1]:g}] s only"


def print_push(metrics: dict, out: str, wrote: bool = True) -> None:
    """The summary lines of a run, from its metrics (as written to metrics.json: null for no samples);
    the last words "Wrote OUT", or with `wrote` off (nothing written) "Results in OUT"."""
    init, final, timing = metrics["initial"], metrics["final"], metrics["timing_s"]
    v_target, s = metrics["config"]["v_target"], len(metrics["config"]["seeds"])
    skipped, checked = metrics["random_seeds_no_longer_pushing_the_box"], metrics["claims"]
    first = timing.get("first_call_s")
    first = "no update in this call" if first is None else f"{first:.0f} s first update incl. compile"
    ratio = _mean_of(metrics, "cost_ratio_initial_over_final")
    ratio = "n/a" if ratio is None else f"{ratio:.2f}x"
    ch = lambda key, fmt, unit="": _change(init, final, key, fmt, unit)  # noqa: E731
    print(f"push: cost {ch('cost', '.4g')} (mean ratio {ratio} over {s} random seed{'s' if s != 1 else ''}); "
          f"window |v2 - {v_target}| {ch('window_speed_err', '.4f', 'm/s')}, peak v2 {ch('peak_v2', '.3f', 'm/s')}; "
          f"mean |f_ext| {ch('whole_f_ext_mean', '.2f', 'N')} (window {ch('window_f_ext_mean', '.2f')}, after "
          f"{ch('after_f_ext_mean', '.2f')}); box travel {ch('box_travel', '.3f', 'm')}; "
          f"{timing['total_s']:.0f} s total ({first}). {'Wrote' if wrote else 'Results in'} {out}")
    print("push: the paper's claims: " + "; ".join(f"{'PASS' if c['pass'] else 'FAIL'} {_na(c['measured'])}"
                                                    for c in checked))
    note = phase_note(metrics)
    if note:
        print(f"push: note: {note}")
    if skipped:
        print(f"push: note: the learned policies of random seed(s) {skipped} moved the box less than half as "
              f"far as the demonstration did (they pass over or beside it); w_obj (--w-obj) adds a box term.")
