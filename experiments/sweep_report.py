"""What a sweep reports: the per-setting table, summary.json, results.csv, config.json, its
learning-curve and final-cost figures, and the lines it prints."""

from __future__ import annotations

import csv
import json
import math
import os

import numpy as np

from experiments import inputs, report
from experiments.pushing_task import SWEEPABLE

BOX_SHORT = 0.1  # m, a learned policy leaving the box farther than this from its goal stopped pushing it


def _ci95(x) -> list | None:
    """[lo, hi]: the 95 % CI of the mean over random seeds that final_cost.png draws (percentile bootstrap,
    `report.bootstrap_ci`), so the summary and the figure give one interval; None for fewer than 2 seeds or
    a non-finite cost."""
    x = np.asarray(x, float)
    ci = report.bootstrap_ci(x) if np.all(np.isfinite(x)) else None
    return None if ci is None else [float(ci[0]), float(ci[1])]


def noise_axis(settings: list[dict]) -> str:
    """The swept key plotted as the noise level: xi_x if it varies, else the first numeric one."""
    varying = [k for k in SWEEPABLE if len({json.dumps(s.get(k)) for s in settings}) > 1]
    for k in ("xi_x",) + tuple(k for k in varying if k != "noise_model"):
        if k in varying:
            return k
    return "xi_x"


def _window_err(row: dict) -> float:
    """m/s, a row's mean |v - v_target| over eq. (24)'s window (its time means over in_window)."""
    w = row.get("in_window", 0.0)
    return float(row["window_speed_err"] / w) if w and "window_speed_err" in row else float("nan")


def _setting_table(cfg, rows: list[dict]) -> list[dict]:
    final = [r for r in rows if r["phase"] == "final"]
    first = {r["learner"]: r for r in rows if r["tell"] == 1}
    out = []
    settings = cfg.all_settings()
    for j, s in enumerate(settings):
        fr = sorted((r for r in final if r["setting"] == j), key=lambda r: r["seed"])
        c = np.asarray([r["cost"] for r in fr], float)
        c0 = np.asarray([first[r["learner"]]["cost"] for r in fr], float)
        bad = ~np.isfinite(c)
        cf = np.where(bad, np.inf, c)
        vals = {k: fr[0][k] for k in SWEEPABLE}
        out.append({
            "setting": j, "values": vals, "swept": s, "seeds": [r["seed"] for r in fr],
            "final_cost": c.tolist(), "cost_mean": float(np.mean(cf)),
            "cost_std": float(np.std(cf, ddof=1)) if len(c) > 1 else 0.0,
            "cost_ci95": _ci95(cf), "cost_min": float(np.min(cf)), "cost_max": float(np.max(cf)),
            "cost_cv": float(np.std(cf) / np.mean(cf)) if np.all(np.isfinite(cf)) else float("inf"),
            "improvement_mean": float(np.mean(c0 / cf)),
            "vel_err_mean": float(np.mean([r["vel_err"] for r in fr])),
            # m/s, eq. (24) window: mean |v - v_target| over the planned movement, initial and final
            "window_speed_err_initial": float(np.mean([_window_err(first[r["learner"]]) for r in fr])),
            "window_speed_err_mean": float(np.mean([_window_err(r) for r in fr])),
            "f_ext_mean": float(np.mean([r["f_ext"] for r in fr])),
            # m, where the final policies leave the box (the paper's cost never mentions it)
            "box_dist_mean": float(np.mean([r.get("final_box_dist", np.nan) for r in fr])),
            "box_dist_max": float(np.max([r.get("final_box_dist", np.nan) for r in fr])),
            "n_box_short": int(sum(r.get("final_box_dist", 0.0) > BOX_SHORT for r in fr)),
            "k_eig_mean": [float(np.mean([r[f"k_eig_{i}"] for r in fr])) for i in range(3)],
            "n_nonfinite": int(np.sum(bad)),
            "n_rollouts_diverged": int(sum(r["n_diverged"] for r in rows if r["setting"] == j)),
            "ablation": j >= len(cfg.setting_list()),
        })
    twins = cfg.twins()
    for t in out:  # the ablation gap: final cost against the same learners with the stiffness exploration off
        twin = twins[t["setting"]]
        tw = out[twin] if twin is not None else None
        t["ablation_setting"] = twin
        t["ablation_cost_ratio"] = None if tw is None else t["cost_mean"] / tw["cost_mean"]
        t["ablation_window_speed_err"] = None if tw is None else tw["window_speed_err_mean"]
    return out


def add_ablation_column(cfg, rows: list[dict]) -> None:
    """Each final row's `ablation_cost_ratio`: its cost over its attractor-only twin's (same random seed);
    empty where the learner explores no stiffness or is a twin itself."""
    final = {(r["setting"], r["seed"]): r for r in rows if r["phase"] == "final"}
    twins = cfg.twins()
    for r in rows:
        r["ablation_cost_ratio"] = None
        if r["phase"] != "final":
            continue
        twin = twins[r["setting"]]
        if twin is not None and (twin, r["seed"]) in final:
            r["ablation_cost_ratio"] = r["cost"] / final[(twin, r["seed"])]["cost"]


def write_outputs(out, cfg, rows, timing, devices, plots=True, physics_check=None) -> dict:
    add_ablation_column(cfg, rows)
    fields = list(rows[0].keys())
    for r in rows:
        fields += [k for k in r if k not in fields]
    with open(os.path.join(out, "results.csv"), "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=fields)
        wr.writeheader()
        wr.writerows(rows)
    report.write_json(os.path.join(out, "config.json"),
                      {"sweep": cfg.to_dict(), "effective_base": cfg.push_config().to_dict()})
    full = _setting_table(cfg, rows)
    table = [t for t in full if not t["ablation"]]  # ranked: the swept settings; the twins are their ablation
    best = min(table, key=lambda t: t["cost_mean"])
    robust = min(table, key=lambda t: t["cost_max"])
    rank_by_seed = []
    for i, seed in enumerate(best["seeds"]):
        order = sorted(table, key=lambda t: t["final_cost"][i] if np.isfinite(t["final_cost"][i]) else np.inf)
        rank_by_seed.append(1 + [t["setting"] for t in order].index(best["setting"]))
    summary = {
        "best": best,
        "best_robustness": {
            "cost_std_over_seeds": best["cost_std"], "cost_ci95": best["cost_ci95"],
            "cost_cv": best["cost_cv"], "worst_seed_cost": best["cost_max"],
            "rank_per_seed": rank_by_seed,  # rank of the best setting among all settings, per seed
        },
        "most_robust_worst_case": {"setting": robust["setting"], "swept": robust["swept"],
                                   "worst_seed_cost": robust["cost_max"], "cost_mean": robust["cost_mean"]},
        "n_settings": len(table), "n_seeds": len(cfg.seed_list()), "n_learners": len(cfg.learners()),
        "noise_axis": noise_axis(cfg.setting_list()),
        "settings": sorted(table, key=lambda t: t["cost_mean"]),
        "ablation_settings": [t for t in full if t["ablation"]],
        "devices": devices,
        **({"physics_check": physics_check} if physics_check is not None else {}),
        "software": report.software(),
        "timing_s": timing,
        "checkpoint": inputs.checkpoint_record(out),  # the checkpoint these results come from
    }
    summary = report.strict_json(summary)
    report.write_json(os.path.join(out, "summary.json"), summary)
    if plots:
        plot(out, cfg, rows, table, summary["noise_axis"])
    return summary


def _others_label(vals: dict, varying: list[str], skip: str) -> str:
    return ", ".join(f"{k}={vals[k]}" for k in varying if k != skip) or "mean over seeds"


def _log_worthy(values) -> bool:
    """A log axis only where the positive values span a decade or more."""
    v = np.asarray([x for x in values if np.isfinite(x)], float)
    return v.size > 0 and v.min() > 0 and v.max() / v.min() >= 10


def legend_below(fig, ncols: int = 3) -> None:
    """One legend under the panels of a constrained-layout figure, each label once (panels repeat them)."""
    seen = {}
    for ax in fig.axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(lab, h)
    fig.legend(list(seen.values()), list(seen), loc="outside lower center", ncols=ncols, fontsize=7, frameon=False)


def _band(ax, x, runs: np.ndarray, colour: str, name: str, n: int, points: bool = False) -> None:
    """Mean over random seeds (rows of runs, NaN: none), its 95 % bootstrap CI and each seed's
    line (or, with `points`, its points)."""
    for i, y in enumerate(runs):
        ax.plot(x, y, "o" if points else "-", color=colour, lw=0.6, ms=3, alpha=0.45,
                label=("each random seed" + (" (in its setting's colour)" if name else "")) if i == 0 else "_nolegend_")
    finite = np.all(np.isfinite(runs), axis=0)
    mean = np.full(runs.shape[1], np.nan)
    mean[finite] = np.mean(runs[:, finite], axis=0)
    ax.plot(x, mean, "-", marker="o" if points else None, ms=4, color=colour, lw=1.6,
            label=f"{name}mean over {n} random seeds")
    ci = report.bootstrap_ci(runs[:, finite]) if finite.any() else None
    if ci is not None:
        ax.fill_between(np.asarray(x)[finite], *ci, color=colour, alpha=0.2, lw=0,
                        label=f"{name}{report.CI_LABEL}")


def plot(out, cfg, rows, table, axis: str) -> list:
    """learning_curves.png (one panel per noise level) and final_cost.png (final cost against it);
    their Figures."""
    from matplotlib.figure import Figure

    varying = [k for k in SWEEPABLE if len({json.dumps(t["values"][k]) for t in table}) > 1]
    levels = sorted({t["values"][axis] for t in table})
    n_tells = max(r["tell"] for r in rows)
    by_setting: dict[int, np.ndarray] = {}
    rolls = np.zeros(n_tells)
    seeds = list(cfg.seed_list())
    n = len(seeds)
    for t in table:
        by_setting[t["setting"]] = np.full((n, n_tells), np.nan)
    for r in rows:
        rolls[r["tell"] - 1] = r["rollouts"]
        if r["setting"] in by_setting:  # the attractor-only twins are not drawn
            by_setting[r["setting"]][seeds.index(r["seed"]), r["tell"] - 1] = r["cost"]
    log_cost = _log_worthy([r["cost"] for r in rows])
    others = sorted({_others_label(t["values"], varying, axis) for t in table})
    colour = {o: f"C{i % 10}" for i, o in enumerate(others)}
    named = lambda o: "" if len(others) == 1 else f"{o}: "  # noqa: E731

    ncol = min(len(levels), 3)
    nrow = math.ceil(len(levels) / ncol)
    fig = Figure(figsize=(4.2 * ncol, 3.3 * nrow + 0.8), layout="constrained")
    axes = fig.subplots(nrow, ncol, squeeze=False, sharey=True)
    for ax, lev in zip(axes.ravel(), levels):
        for t in table:
            if t["values"][axis] == lev:
                o = _others_label(t["values"], varying, axis)
                _band(ax, rolls, by_setting[t["setting"]], colour[o], named(o), n)
        ax.set(title=f"{axis} = {lev}", xlabel="rollouts")
        if log_cost:
            ax.set_yscale("log")
    for ax in axes.ravel()[len(levels):]:
        ax.set_visible(False)
    axes[0, 0].set_ylabel("cost S(τ₀) of the noise-free policy")
    fig.suptitle("C-PI² sweep on pushing: learning curves")
    legend_below(fig)
    fig.savefig(os.path.join(out, "learning_curves.png"), dpi=110)
    curves = fig

    fig = Figure(figsize=(6, 4.6), layout="constrained")
    ax = fig.subplots()
    for o in others:
        ts = sorted((t for t in table if _others_label(t["values"], varying, axis) == o),
                    key=lambda t: t["values"][axis])
        x = np.asarray([t["values"][axis] for t in ts], float)
        finals = np.asarray([t["final_cost"] for t in ts], float).T  # (seeds, settings)
        _band(ax, x, finals, colour[o], named(o), n, points=True)
    if _log_worthy([t["values"][axis] for t in table]):
        ax.set_xscale("log")
    if _log_worthy([c for t in table for c in t["final_cost"]]):
        ax.set_yscale("log")
    unit = {"xi_x": " [m]", "h_lambda": "", "decay": "", "p_factor": ""}.get(axis, "")
    what = "1 random seed" if n == 1 else f"mean and 95 % CI (bootstrap) over {n} random seeds"
    ax.set(xlabel=axis + unit, ylabel="final cost S(τ₀) (noise-free policy)", title=f"final cost: {what}")
    legend_below(fig, ncols=2)
    fig.savefig(os.path.join(out, "final_cost.png"), dpi=110)
    return [curves, fig]


def _f(v, spec: str) -> str:
    """v formatted by spec; "n/a" for None (null in summary.json: a non-finite figure)."""
    return "n/a" if v is None else format(v, spec)


def print_summary(summary: dict, out: str, wrote: bool = True) -> None:
    """The lines of a sweep, from its summary (as written to summary.json, or as loaded from it);
    the last words "Wrote OUT", or with `wrote` off (nothing written) "Results in OUT"."""
    b, rob = summary["best"], summary["best_robustness"]
    t = summary["timing_s"]
    n = summary["n_seeds"]
    ci = rob["cost_ci95"]
    ci = (f"95 % CI {ci[0]:.4g} to {ci[1]:.4g} (bootstrap, as in final_cost.png)" if isinstance(ci, list)
          else f"± {_f(ci, '.3g')} (95 % CI, Student's t)" if isinstance(ci, (int, float)) else "95 % CI n/a")
    spread = (f"{ci}, std {_f(rob['cost_std_over_seeds'], '.3g')} "
              f"over random seeds, worst random seed {_f(rob['worst_seed_cost'], '.4g')}, rank per random seed "
              f"{rob['rank_per_seed']}" if n > 1 else "(1 random seed: no spread)")
    print(f"sweep: {summary['n_learners']} learners ({summary['n_settings']} settings x "
          f"{n} random seed{'s' if n != 1 else ''}"
          + (f", plus {len(summary.get('ablation_settings', []))} attractor-only twin setting(s)"
             if summary.get("ablation_settings") else "")
          + f") on {summary['devices']['n_devices']} "
          f"{summary['devices']['backend']} device(s), {_f(t['total_s'], '.0f')} s total")
    print(f"best setting {b['swept'] or '(base)'}: final cost {_f(b['cost_mean'], '.4g')} {spread}, "
          f"improvement {_f(b['improvement_mean'], '.2f')}x; window |v - v_target| "
          f"{_f(b['window_speed_err_initial'], '.4f')} -> {_f(b['window_speed_err_mean'], '.4f')} m/s; the box ends "
          f"{_f(b['box_dist_mean'], '.3f')} m from its goal on average, {b['n_box_short']} learner(s) more than "
          f"{BOX_SHORT} m short")
    r = summary["most_robust_worst_case"]
    if b.get("ablation_cost_ratio") is not None:
        print(f"best setting against its attractor-only twin (stiffness exploration off): final cost "
              f"{_f(b['ablation_cost_ratio'], '.3f')}x, window |v - v_target| {_f(b['window_speed_err_mean'], '.4f')} "
              f"vs {_f(b['ablation_window_speed_err'], '.4f')} m/s")
    print(f"lowest worst-random-seed cost: {r['swept'] or '(base)'} ({_f(r['worst_seed_cost'], '.4g')}). "
          f"{'Wrote' if wrote else 'Results in'} {out}")
    if b["window_speed_err_mean"] is None:
        print("sweep: note: the window figures are n/a (null in summary.json): eq. (24)'s window holds no samples "
              "of the rollout (it opens after the rollout ends) or a rollout was not finite")
