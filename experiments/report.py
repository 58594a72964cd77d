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

import numpy as np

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

    out = {"python": platform.python_version(), "machine": platform.machine()}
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
        out[f"{name}_speed_err"] = np.mean(np.abs(v2[:, mk] - (v_target if name == "window" else 0.0)), 1)
        out[f"{name}_f_ext_mean"] = np.mean(f[:, mk], 1)
        out[f"{name}_k_eig_max_mean"] = np.mean(k[:, mk, -1], 1)
        out[f"{name}_k_along_mean"] = np.mean(k_along[:, mk], 1)
        out[f"{name}_k_across_mean"] = np.mean(k_across[:, mk], 1)
        if "tau_ext" in res.metrics:
            out[f"{name}_tau_ext_mean"] = np.mean(np.asarray(res.metrics["tau_ext"])[:, mk], 1)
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
            "measured": f"{rise['window']:+.0f} N/m in the window, {rise['after']:+.0f} N/m after it; in the window "
                        f"{along:+.0f} N/m along the push, {across:+.0f} N/m across it",
            "pass": bool(rise["window"] >= K_RISE_MIN and rise["after"] <= K_RISE_AFTER_MAX * rise["window"])}


def claims(init: dict, final: dict, cost0, cost1, ablation: dict | None = None) -> list[dict]:
    """The paper's statements of Sec. 2.4 checked on the run: statement, measured, pass.

    ablation: the attractor-only learners' final summary with "cost" (`ablation_claim`), or None.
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
    rows.append({"claim": "C-PI2 lowers the cost for every random seed (learning curve)",
                 "measured": "cost ratio initial/final per random seed: "
                             + ", ".join(f"{a / b:.2f}" for a, b in zip(c0, c1)),
                 "pass": bool(np.all(c1 < c0))})
    rows.append(ablation_claim(final, cost1, ablation))
    rows.append(stiffness_claim(init, final))
    return rows


def claims_markdown(rows: list[dict]) -> str:
    lines = ["| paper's statement | measured | pass |", "| --- | --- | --- |"]
    lines += [f"| {r['claim']} | {r['measured']} | {'yes' if r['pass'] else 'no'} |" for r in rows]
    return "\n".join(lines) + "\n"


def band(ax, t, y, color, label):
    """Mean over random seeds with a 95 % CI band (no band, and said so, for one seed)."""
    y = np.asarray(y, float)
    mean = np.mean(y, 0)
    n = y.shape[0]
    if n >= 2:
        ax.plot(t, mean, color=color, lw=1.2, label=f"{label}: mean of {n} random seeds")
        ci = ci95(y, 0)
        ax.fill_between(t, mean - ci, mean + ci, color=color, alpha=0.2, lw=0)
    else:
        ax.plot(t, mean, color=color, lw=1.2, label=f"{label} (1 random seed, no band)")


def trace_figures(out: str, t, r0, r1, seeds, total_rollouts: int, v_target: float, window,
                  per_seed: bool = False) -> list[str]:
    """Figs. 3-4 and the stiffness eigenvalues: initial vs learned, mean and 95 % CI over random seeds."""
    from matplotlib.figure import Figure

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
    written = []
    groups = [("", slice(None), f"mean over {len(seeds)} random seeds" if len(seeds) > 1 else f"random seed {seeds[0]}")]
    if per_seed:
        groups += [(f"_seed{s}", slice(i, i + 1), f"random seed {s}") for i, s in enumerate(seeds)]
    for name, fn, ylabel, title in series:
        y0, y1 = fn(r0), fn(r1)
        for suffix, sl, what in groups:
            fig = Figure(figsize=(7, 3.6))
            ax = fig.subplots()
            ax.axvspan(window[0], window[1], color="0.92", lw=0, label="planned movement (eq. 24 window)")
            band(ax, t, y0[sl], "C0", "initial (demonstration)")
            band(ax, t, y1[sl], "C3", f"after C-PI² ({total_rollouts} rollouts)")
            if name == "velocity":
                tgt = np.where((t >= window[0]) & (t <= window[1]), v_target, 0.0)
                ax.plot(t, tgt, color="C2", ls="--", lw=1, label=f"target {v_target} m/s (eq. 24)")
            ax.set(xlabel="t [s]", ylabel=ylabel, title=f"{title} ({what})")
            ax.legend(loc="upper right", fontsize=7)
            fig.tight_layout()
            path = os.path.join(out, f"{name}{suffix}.png")
            fig.savefig(path, dpi=110)
            written.append(path)
    return written


def learning_curve_figure(out: str, rolls, curve, seeds) -> str:
    """Cost of the noise-free policy against rollouts: every random seed, mean and 95 % CI."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    for i in range(curve.shape[0]):
        ax.plot(rolls, curve[i], color="0.7", lw=0.8)
    mean = np.mean(curve, 0)
    n = curve.shape[0]
    ax.plot(rolls, mean, "o-", ms=3, color="C3", label=f"mean over {n} random seed{'s' if n > 1 else ''}")
    if n >= 2:
        ci = ci95(curve, 0)
        ax.fill_between(rolls, mean - ci, mean + ci, color="C3", alpha=0.2, label="95 % CI of the mean")
    ax.set(xlabel="rollouts", ylabel="cost S(τ₀) of the noise-free policy",
           title="C-PI² on pushing: learning curve")
    ax.ticklabel_format(axis="y", style="sci", scilimits=(0, 0))
    ax.legend()
    fig.tight_layout()
    path = os.path.join(out, "learning_curve.png")
    fig.savefig(path, dpi=110)
    return path


def write_push(out, cfg, window, rows, c0, r0, c1, r1, timing, per_seed: bool = False, physics_check=None):
    """metrics.json (phases, claims, the GPU preset's physics check where it ran), updates.csv,
    traces.csv, claims.md and the figures of a `push` run (`cfg`: its PushConfig, `window`: eq. (24)'s
    [t_on, t_off] in s; r0, r1: traced RolloutResults of the initial and learned policies, c0, c1 their costs)."""
    import jax

    s = len(cfg.seeds)
    first = lambda tree, sl: jax.tree.map(lambda a: np.asarray(a)[sl], tree)  # noqa: E731
    abl = None
    push_dir = push_direction(cfg)
    if cfg.runs_ablation:  # learners S..2S-1: the same seeds with the stiffness exploration off
        abl = rollout_summary(first(r1, slice(s, 2 * s)), window, cfg.v_target, push_dir=push_dir)
        abl["cost"] = np.asarray(c1)[s:2 * s].tolist()
    c0, r0, c1, r1 = (first(x, slice(0, s)) for x in (c0, r0, c1, r1))
    all_rows, rows = rows, [r for r in rows if r.get("learner", "c_pi2") == "c_pi2"]
    init = rollout_summary(r0, window, cfg.v_target, push_dir=push_dir)
    final = rollout_summary(r1, window, cfg.v_target, x_obj_ref=init["final_box"], push_dir=push_dir)
    if abl is not None:
        abl["box_vs_demo"] = np.linalg.norm(np.asarray(abl["final_box"]) - np.asarray(init["final_box"]),
                                            axis=-1).tolist()
    init["box_vs_demo"] = [0.0] * s
    init["cost"], final["cost"] = np.asarray(c0).tolist(), np.asarray(c1).tolist()
    # the learning curve: noise-free cost of the policy learned from `rollouts` rollouts
    n_tells = cfg.n_tells
    curve = np.full((s, n_tells + 1), np.nan)
    rolls = np.zeros(n_tells + 1)
    for r in rows:
        i = cfg.seeds.index(r["seed"])
        curve[i, r["tell"] - 1] = r["cost"]
        rolls[r["tell"] - 1] = r["rollouts"]
    curve[:, -1], rolls[-1] = c1, cfg.total_rollouts
    ratio = np.asarray(c0) / np.asarray(c1)
    # flag learned policies that stopped pushing the box (bypass detector)
    skipped = [seed for seed, a, b in zip(cfg.seeds, init["box_travel"], final["box_travel"]) if b < 0.5 * a]
    checked = claims(init, final, c0, c1, abl)
    metrics = {
        "config": cfg.to_dict(),
        "target_window_s": list(window),
        "initial": init,
        "final": final,
        **({"final_attractors_only": abl} if abl is not None else {}),
        "cost_ratio_initial_over_final": ratio.tolist(),
        "cost_ratio_mean": float(np.mean(ratio)),
        "n_rollouts_diverged_during_learning": int(sum(r["n_diverged"] for r in rows)),
        "random_seeds_no_longer_pushing_the_box": skipped,
        "claims": checked,
        **({"physics_check": physics_check} if physics_check is not None else {}),
        "software": software(),
        "timing_s": timing,
    }
    with open(os.path.join(out, "metrics.json"), "w") as f:
        json.dump(metrics, f, indent=1)
    with open(os.path.join(out, "claims.md"), "w") as f:
        f.write(claims_markdown(checked))
    with open(os.path.join(out, "updates.csv"), "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(all_rows[0].keys()))
        wr.writeheader()
        wr.writerows(all_rows)
    t = np.asarray(r0.trace.obs.t[0])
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
    from experiments.push import start_goal
    from saphari_jax.envs.scene import channel_direction

    return channel_direction(*start_goal(cfg))


def finished_push(out: str, cfg: dict) -> dict | None:
    """The metrics.json a finished push run of config `cfg` (a dict) left in `out`, or None (none there, or another config's)."""
    try:
        with open(os.path.join(out, "metrics.json")) as f:
            metrics = json.load(f)
    except (OSError, ValueError):
        return None
    same = isinstance(metrics, dict) and metrics.get("config") == json.loads(json.dumps(cfg))
    return metrics if same else None


def print_push(metrics: dict, out: str) -> None:
    """The summary lines of a run, from its metrics (as written to metrics.json)."""
    init, final, timing = metrics["initial"], metrics["final"], metrics["timing_s"]
    c0, c1, ratio = init["cost"], final["cost"], metrics["cost_ratio_initial_over_final"]
    v_target, s = metrics["config"]["v_target"], len(metrics["config"]["seeds"])
    skipped, checked = metrics["random_seeds_no_longer_pushing_the_box"], metrics["claims"]
    first = timing.get("first_call_s")
    first = "no update in this call" if first is None else f"{first:.0f} s first update incl. compile"
    m = lambda d, k: float(np.mean(d[k]))  # noqa: E731
    print(f"push: cost {np.mean(c0):.4g} -> {np.mean(c1):.4g} (mean ratio {np.mean(ratio):.2f}x over "
          f"{s} random seed{'s' if s != 1 else ''}); window |v2 - {v_target}| {m(init, 'window_speed_err'):.4f} -> "
          f"{m(final, 'window_speed_err'):.4f} m/s, peak v2 {m(init, 'peak_v2'):.3f} -> {m(final, 'peak_v2'):.3f} m/s; "
          f"mean |f_ext| {m(init, 'whole_f_ext_mean'):.2f} -> {m(final, 'whole_f_ext_mean'):.2f} N "
          f"(window {m(init, 'window_f_ext_mean'):.2f} -> {m(final, 'window_f_ext_mean'):.2f}, after "
          f"{m(init, 'after_f_ext_mean'):.2f} -> {m(final, 'after_f_ext_mean'):.2f}); box travel "
          f"{m(init, 'box_travel'):.3f} -> {m(final, 'box_travel'):.3f} m; "
          f"{timing['total_s']:.0f} s total ({first}). Wrote {out}")
    print("push: the paper's claims: " + "; ".join(f"{'PASS' if c['pass'] else 'FAIL'} {c['measured']}"
                                                    for c in checked))
    if skipped:
        print(f"push: note: the learned policies of random seed(s) {skipped} moved the box less than half as "
              f"far as the demonstration did (they pass over or beside it); w_obj (--w-obj) adds a box term.")
