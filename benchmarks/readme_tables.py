"""Writes the README's result tables from the result files, so text and program agree.

    python -m benchmarks.readme_tables          # rewrite the tables in README.md
    python -m benchmarks.readme_tables --check  # exit 1 if README.md is not up to date

A table sits between `<!-- table:NAME -->` and `<!-- /table -->`; NAME is a function below.
Its inputs: benchmarks/results/probe_scene*.json (`python -m benchmarks.probe_scene [--grid]`),
benchmarks/results/probe_stiffness*.json (`python -m benchmarks.probe_stiffness [--scaled | --randomised |
--variability]`), benchmarks/results/vary/*/ (`bash benchmarks/gpu_run.sh benchmarks/results vary NAME...`),
benchmarks/results/probe_gpu_preset.json (`python -m benchmarks.probe_gpu_preset`)
and benchmarks/results/pushing/*/ (`python -m benchmarks.pushing_results`).
"""

from __future__ import annotations

import argparse
import csv
import collections
import json
import re
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RES = ROOT / "benchmarks" / "results"
PUSH = RES / "pushing"
README = ROOT / "README.md"


def _load(path: Path):
    return json.loads(path.read_text()) if path.exists() else None


def _cell(c) -> str:
    """A table cell: a bare '|' inside (|v2 - 0.1|) would end the cell."""
    return re.sub(r"(?<!\\)\|", r"\\|", str(c))


def _mean_ci(t: dict) -> str:
    """A setting's final cost and its 95 % CI: [lo, hi] (bootstrap) where the summary holds an interval,
    else the half-width (Student's t) it holds."""
    ci = t["cost_ci95"]
    if isinstance(ci, list):
        return f"{t['cost_mean']:.3g} ({ci[0]:.3g} to {ci[1]:.3g}, bootstrap)"
    return f"{t['cost_mean']:.3g} ± {ci:.2g}"


def _md(head: list[str], rows: list[list]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    out += ["| " + " | ".join(_cell(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _m(d: dict, k: str) -> float:
    return float(np.mean(d[k]))


def scene_choice() -> str:
    """Hand-made policies under the paper's cost, per scene (probe_scene.json)."""
    data = _load(RES / "probe_scene.json")
    rows = []
    for s in data:
        name = s["physics"]["scene"]
        pol = s["policies"]
        demos = [v for k, v in pol.items() if k.startswith("demo_")]
        cands = [("demonstrations (mean of 5)", {k: np.mean([d[k] for d in demos]) for k in demos[0]})]
        cands += [(f"ramp {k[5:]} m/s", v) for k, v in pol.items() if k.startswith("ramp_")]
        for label, r in cands:
            rows.append([name, label, f"{r['acc']:.2g}", f"{r['gain']:.2g}", f"{r['ext']:.2g}", f"{r['vel']:.2g}",
                         f"{r['phi']:.2g}", f"**{r['total']:.3g}**", f"{r['window_err']:.4f}", f"{r['peak_v2']:.3f}",
                         f"{r['lag_after_contact_m'] * 100:.1f}", f"{r['box_travel']:.3f}"])
    return _md(["scene", "policy", "w_acc Σ‖ẍ‖", "w_gain Σλ", "w_ext Σ‖f‖", "w_vel Σg", "φ", "total",
                "window \\|v₂ − 0.1\\| [m/s]", "peak v₂ [m/s]", "lag at contact [cm]", "box travel [m]"], rows)


def scene_grid() -> str:
    """Box mass x friction around the edge scene: is the cost still what the paper says?"""
    data = _load(RES / "probe_scene_grid.json")
    rows = []
    for s in data:
        p, pol = s["physics"], s["policies"]
        demos = [v for k, v in pol.items() if k.startswith("demo_")]
        d = {k: np.mean([x[k] for x in demos]) for k in demos[0]}
        ramps = {k: v["total"] for k, v in pol.items() if k.startswith("ramp_")}
        vel_first = all(x["vel"] > max(x["acc"], x["gain"], x["ext"]) for x in demos)
        ramp_best = ramps["ramp_0.1"] < min(d["total"], *(v for k, v in ramps.items() if k != "ramp_0.1"))
        load = p["box_mass"] * p["box_friction"] * 9.81
        rows.append([p["box_mass"], p["box_friction"], f"{load:.1f}", f"{d['ext'] / d['vel']:.2f}",
                     "yes" if vel_first else "no", "yes" if ramp_best else "no", f"{d['lag_after_contact_m'] * 100:.1f}"])
    return _md(["box mass [kg]", "friction", "μ m g [N]", "demo: w_ext term / w_vel term",
                "w_vel term largest", "0.1 m/s ramp cheapest", "demo lag at contact [cm]"], rows)


RUN_LABEL = {"push_native": "native", "push_arm_native": "arm, native", "push_cube_native": "cube scene, native",
             "push_native_150": "native, 150 rollouts", "push_mjx_150": "MJX, 150 rollouts"}


def claims() -> str:
    """The paper's claims checked on each pushing run (`report.claims` of metrics.json's summaries)."""
    from experiments import report

    runs = [(k, _load(PUSH / k / "metrics.json")) for k in RUN_LABEL]
    runs = [(k, dict(m, claims=report.claims(m["initial"], m["final"], m["initial"]["cost"], m["final"]["cost"],
                                             m.get("final_attractors_only"))))
            for k, m in runs if m is not None]
    head = ["paper's statement (checked as)"] + [RUN_LABEL[k] for k, _ in runs]
    texts = list(dict.fromkeys(c["claim"] for _, m in runs for c in m["claims"]))
    rows = []
    for text in texts:
        cells = [text]
        for _, m in runs:
            c = next((c for c in m["claims"] if c["claim"] == text), None)
            cells.append("—" if c is None else f"{'**pass**' if c['pass'] else 'fail'}: {c['measured']}")
        rows.append(cells)
    return _md(head, rows)


def phases() -> str:
    """Initial vs learned, mean over random seeds, by phase (metrics.json)."""
    rows = []
    for k, label in RUN_LABEL.items():
        m = _load(PUSH / k / "metrics.json")
        if m is None:
            continue
        i, f = m["initial"], m["final"]
        w = m["target_window_s"]
        cells = [label, f"{_m(i, 'cost'):.3g} → {_m(f, 'cost'):.3g}",
                 f"{_m(i, 'window_speed_err'):.4f} → {_m(f, 'window_speed_err'):.4f}",
                 f"{_m(i, 'peak_v2'):.3f} → {_m(f, 'peak_v2'):.3f}"]
        for ph in ("window", "after", "whole"):
            cells.append(f"{_m(i, ph + '_f_ext_mean'):.2f} → {_m(f, ph + '_f_ext_mean'):.2f}")
        if "window_tau_ext_mean" in i:
            cells.append(f"{_m(i, 'whole_tau_ext_mean'):.2f} → {_m(f, 'whole_tau_ext_mean'):.2f}")
        else:
            cells.append("")
        cells.append(f"{_m(i, 'window_k_eig_max_mean'):.0f} → {_m(f, 'window_k_eig_max_mean'):.0f}")
        cells.append(", ".join(f"{v:.2f}" for v in f["box_travel"]))
        cells.append(f"{max(f['box_vs_demo']) * 100:.1f}")
        cells.append(f"{m['timing_s']['total_s']:.0f}")
        rows.append(cells)
    return _md(["run", "cost S(τ₀)", f"window [{w[0]:.2f}, {w[1]:.3f}] s: \\|v₂ − 0.1\\| [m/s]", "peak v₂ [m/s]",
                "‖f_ext‖ window [N]", "‖f_ext‖ after [N]", "‖f_ext‖ whole [N]", "‖T_ext‖ whole [N m]",
                "largest K eigenvalue in window [N/m]", "box travel per random seed [m]",
                "box vs demonstration, worst [cm]", "run time [s]"], rows)


def no_bypass() -> str:
    """The 64-learner native sweep: does any learner stop pushing the box?"""
    s = _load(PUSH / "sweep_no_bypass" / "summary.json")
    rows = []
    for t in sorted(s["settings"], key=lambda t: t["swept"]["xi_x"]):
        n = len(t["seeds"])
        rows.append([t["swept"]["xi_x"], n, f"{t['n_box_short']} of {n}", f"{t['box_dist_max'] * 100:.1f}",
                     f"{t['window_speed_err_initial']:.4f} → {t['window_speed_err_mean']:.4f}",
                     _mean_ci(t), f"{t['improvement_mean']:.2f}×"])
    return _md(["ξ_x [m]", "learners", "leave the box > 10 cm short", "box from its goal, worst [cm]",
                "window \\|v₂ − 0.1\\| [m/s]", "final cost (95 % CI)", "cost ratio"], rows) + (
        f"\n\n{s['n_learners']} learners, {s['timing_s']['total_s']:.0f} s in all.")


def sensitivity() -> str:
    """Window error against rollouts, xi_x and h_lambda (mean over the random seeds; results.csv)."""
    path = PUSH / "sweep_sensitivity" / "results.csv"
    if not path.exists():
        return "(no results: python -m benchmarks.pushing_results --only sweep_sensitivity)"
    by = collections.defaultdict(lambda: collections.defaultdict(list))
    with open(path) as f:
        for r in csv.DictReader(f):
            err = float(r["window_speed_err"]) / float(r["in_window"])
            by[(float(r["xi_x"]), float(r["h_lambda"]))][int(r["rollouts"])].append((err, float(r["cost"])))
    marks = (0, 150, 300, 500, 1000)
    rows = []
    for (xi, hl), d in sorted(by.items()):
        cells = [xi, f"{hl:g}"]
        for mk in marks:
            near = min(d, key=lambda r: abs(r - mk))
            e = np.mean([v[0] for v in d[near]])
            cells.append(f"{e:.4f}")
        c0 = np.mean([v[1] for v in d[0]]) if 0 in d else np.nan
        c1 = np.mean([v[1] for v in d[max(d)]])
        cells.append(f"{c0 / c1:.2f}×")
        rows.append(cells)
    return _md(["ξ_x [m]", "h_λ"] + [f"{m} rollouts" for m in marks] + ["cost ratio at the end"], rows)


def warm_start() -> str:
    """Cold against warm process start (benchmarks/results/warm_start.json)."""
    d = _load(RES / "warm_start.json")
    if d is None:
        return "(no results: python -m benchmarks.bench_warm_start)"
    rows = [[r["backend"], f"{r['cold']['first_call_s']:.1f}", f"{r['warm']['first_call_s']:.1f}",
             f"{r['first_update_ratio']:.1f}×", f"{r['cold']['overhead_s']:.2f}", f"{r['warm']['overhead_s']:.2f}",
             f"{r['overhead_ratio']:.1f}×", f"{r['warm']['steady_update_s']:.2f}", f"{r['cold']['wall_s']:.1f}",
             f"{r['warm']['wall_s']:.1f}"]
            for r in d["runs"]]
    return _md(["backend", "first update incl. compile, cold [s]", "warm [s]", "ratio",
                "its wait before the physics, cold [s]", "warm [s]", "ratio", "a steady update [s]",
                "process wall, cold [s]", "warm [s]"], rows) + (
        f"\n\n{d['date']}, {d['cpus']} CPUs, load {d['load_avg_start'][0]:.1f} at the start, {d['rollouts']} "
        "rollouts, 2 random seeds.")


def stiffness_probe() -> str:
    """Every claim per candidate setting, each run with its attractor-only ablation (`probe_stiffness.json`)."""
    from benchmarks.probe_stiffness import SHORT

    rows = _load(RES / "probe_stiffness.json") or []
    out = []
    for r in rows:
        over = json.dumps(r["overrides"]) if r["overrides"] else "(the default)"
        cells = [f"{'**pass**' if c['pass'] else 'fail'}: {c['measured']}" for c in r["claims"]]
        out.append([r["candidate"], over] + cells + [f"{r['wall_s']:.0f}"])
    return _md(["candidate", "overrides"] + [SHORT[i] for i in range(len(SHORT))] + ["run time [s]"], out)


def stiffness_scaled() -> str:
    """What stiffness buys with no learning: the 0.1 m/s ramp, K scaled (`probe_stiffness_scaled.json`)."""
    d = _load(RES / "probe_stiffness_scaled.json") or {"rows": []}
    out = [[r["scene"], f"{r['stiffness_scale']:g}", f"{r['total']:.4g}", f"{r['window_gain']:.3g}",
            f"{r['window_ext']:.3g}", f"{r['window_vel']:.3g}", f"{r['after_gain']:.3g}", f"{r['after_ext']:.3g}",
            f"{r['window_speed_err']:.4f}"] for r in d["rows"]]
    return _md(["scene", "K scale", "cost S(τ₀)", "window: w_gain term", "window: w_ext term", "window: w_vel term",
                "after: w_gain term", "after: w_ext term", "window \\|v₂ − 0.1\\| [m/s]"], out)


def stiffness_randomised() -> str:
    """The scaled ramp under per-rollout friction draws (`probe_stiffness_randomised.json`)."""
    d = _load(RES / "probe_stiffness_randomised.json") or {"rows": []}
    pays = lambda r: "" if "break_even_w_vel_factor" not in r else (  # noqa: E731
        "never" if r["break_even_w_vel_factor"] is None else f"{r['break_even_w_vel_factor']:.1f}x")
    out = [[f"{r['box_mass']:g}", f"{r['stiffness_scale']:g}", f"{r['window_speed_err_mean']:.4f}",
            f"{r['window_speed_err_spread']:.4f}", f"{r['window_gain']:.3g}", f"{r['window_ext']:.3g}",
            f"{r['window_vel']:.3g}", pays(r)] for r in d["rows"]]
    return _md(["box [kg]", "K scale", "window \\|v₂ − 0.1\\| [m/s], mean over draws", "its spread (max − min)",
                "window: w_gain term", "window: w_ext term", "window: w_vel term",
                "w_vel must grow by this for K scale to pay"], out)


def stiffness_variability() -> str:
    """The scaled ramp in each family of drawn scenes, its break-even w_vel factors (`probe_stiffness_variability.json`)."""
    from benchmarks.probe_stiffness import variability_cells

    d = _load(RES / "probe_stiffness_variability.json") or {"rows": []}
    head, cells = variability_cells(d["rows"])
    return _md(head, cells)


VARY = RES / "vary"  # `bash benchmarks/gpu_run.sh benchmarks/results vary NAME...` (benchmarks/vary_runs.json)


def _vary_runs() -> dict:
    """NAME -> metrics.json of each committed varied-scene learning run, in benchmarks/vary_runs.json's order."""
    names = json.loads((ROOT / "benchmarks" / "vary_runs.json").read_text())
    return {n: m for n in names if (m := _load(VARY / n / "metrics.json")) is not None}


def variability_runs() -> str:
    """Every claim of each varied-scene learning run, (a) and (b) among them (`benchmarks/results/vary/*`)."""
    flags = json.loads((ROOT / "benchmarks" / "vary_runs.json").read_text())
    out = []
    for name, m in _vary_runs().items():
        cells = [f"{'**pass**' if c['pass'] else 'fail'}: {c['measured']}" for c in m["claims"]]
        out.append([name, " ".join(flags[name])] + cells + [f"{m['timing_s']['total_s'] / 60:.0f}"])
    if not out:
        return "(no result files: run `bash benchmarks/gpu_run.sh benchmarks/results vary NAME...`)"
    return _md(["run", "flags", "Fig. 3 window", "Fig. 3 peak", "Fig. 4 force", "cost falls", "(a) needs stiffness",
                "(b) stiffens where required", "run time [min]"], out)


def variability_baselines() -> str:
    """Final expected cost over the fresh scenes of every learner kind, per run (`benchmarks/results/vary/*`)."""
    if not _vary_runs():
        return "(no result files: run `bash benchmarks/gpu_run.sh benchmarks/results vary NAME...`)"
    kinds = (("c_pi2", "C-PI2"), ("attractors_only", "attractors only"), ("control_c_pi2", "C-PI2, deterministic scene"),
             ("control_attractors_only", "attractors only, deterministic scene"))
    out = []
    for name, m in _vary_runs().items():
        v, c = m["varied_scene"], m["config"]
        for key, label in kinds:
            if key not in v:
                continue
            if key == "c_pi2" and c["xi_x"] == 0:
                label = "stiffness only (ξ_x = 0)"
            elif key == "c_pi2" and c["p_factor"] == 0:
                label = f"attractors only, stiffness constant at {c['kappa_init']:g} N/m"
            g = v[key]
            out.append([name, label, f"{np.mean(g['expected_cost_initial']):.4g}", f"{np.mean(g['expected_cost']):.4g}",
                        f"{np.mean(g['expected_window_speed_err']):.4f}", f"{g['k_rise_window']:+.0f}",
                        f"{g['k_rise_window_along']:+.0f} / {g['k_rise_window_across']:+.0f}"])
    return _md(["run", "learners", "expected cost, initial", "expected cost, final", "window \\|v₂ − 0.1\\| [m/s]",
                "largest eigenvalue's window rise [N/m]", "rise along / across the push [N/m]"], out)


def gpu_preset() -> str:
    d = _load(RES / "probe_gpu_preset.json")
    if d is None:
        return "(no benchmarks/results/probe_gpu_preset.json: run python -m benchmarks.probe_gpu_preset)"
    rows = [[r["candidate"] + (" (the preset)" if r["physics"] == d["preset"] else ""),
             f"{1e3 * r['box_diff_max_m']:.2f}", "pass" if r["pass"] else "FAIL"] for r in d["rows"]]
    return _md(["float32, iterations / line search, cone", "box off MuJoCo C float64 (mm)",
                f"check ({1e3 * d['rows'][0]['tolerance_m']:.0f} mm)"], rows) + f"\n\n(measured on {d['machine']})"


def _gpu(name: str):
    return _load(RES / "gpu" / name)


def gpu_engines() -> str:
    """Engine throughput on one GPU host, side by side (`benchmarks/results/gpu/engines.json`)."""
    res = _gpu("engines.json")
    if res is None:
        return "(no GPU measurements: `bash benchmarks/gpu_run.sh OUT native mjx warp`)"
    by = collections.defaultdict(dict)
    for r in res["rows"]:
        by[(r["robot"], r["engine"])][r["batch"]] = r["env_steps_per_s"]
    batches = sorted({r["batch"] for r in res["rows"]})
    rows = [[robot, engine] + [f"{v[b] / 1e6:.2f} M" if b in v else "" for b in batches]
            for (robot, engine), v in sorted(by.items())]
    text = _md(["robot", "engine"] + [f"batch {b}" for b in batches], rows)
    full, raw = by.get(("pusher", "warp"), {}), by.get(("pusher", "warp raw"), {})
    both = sorted(set(full) & set(raw))
    if both:
        text += ("\n\nThe full pushing step (controls copied in, contact forces summed, states recorded) against bare "
                 "`mujoco_warp.step` on the same model: " + ", ".join(f"{full[b] / raw[b]:.2f} of it at batch {b}"
                                                                     for b in both) + ".")
    a = res.get("accuracy")
    if a:
        text += (f"\n\nThe box after 10 s of the four initial policies, MuJoCo Warp float32 against MuJoCo C float64: "
                 f"at most {1e3 * max(a['box_diff_m']):.2f} mm and {max(a['box_angle_diff_deg']):.3f} deg apart "
                 f"(it travelled {min(a['box_travel_m']):.2f} m).")
    return text + f"\n\n(measured {res['date'][:10]} on {res['device']}; native: MuJoCo C over all the host's threads)"


def gpu_runs() -> str:
    """Whole CLI runs on one GPU host (`benchmarks/results/gpu/*/wall_s.txt`, metrics/summary, logs)."""
    rows = []
    for name, what in (("push_default", "`saphari-jax push` (the default)"),
                       ("sweep1024_cold", "1024-learner sweep, 150 rollouts, the first on the machine (MuJoCo Warp "
                                          "compiles its kernels)"),
                       ("sweep1024", "the same sweep again (Warp's kernels in its cache)")):
        d = RES / "gpu" / name
        if not (d / "wall_s.txt").exists():
            continue
        log = (d / "log.txt").read_text().splitlines() if (d / "log.txt").exists() else []
        choice = next((ln.split(": ", 1)[1] for ln in log if " backend auto -> " in ln), "")
        rows.append([what, (d / "wall_s.txt").read_text().strip(), choice])
    if not rows:
        return "(no GPU runs: `bash benchmarks/gpu_run.sh OUT sweep push`)"
    eng = _gpu("engines.json") or {}
    return _md(["run", "wall s (whole CLI)", "what --backend auto chose, and why"], rows) + \
        f"\n\n(on {eng.get('device', 'the same GPU host')})"


def durations() -> str:
    """How long the committed default reproduction took, from its metrics.json (`push_native`)."""
    m = _load(PUSH / "push_native" / "metrics.json")
    if m is None:
        return "(no result file: run `python -m benchmarks.pushing_results --only push_native`)"
    t, sw, c = m["timing_s"], m.get("software", {}), m["config"]
    cores = sw.get("cpu_cores")
    where = f"{cores} CPU cores" if cores else "a machine whose core count the file does not record"
    return (f"The default reproduction (`benchmarks/results/pushing/push_native/`: {len(c['seeds'])} random "
            f"seeds, {c['total_rollouts']} rollouts, backend {c['backend']}) took {t['total_s'] / 60:.1f} min in "
            f"all on {where}, {t['run_s'] / 60:.1f} min of it learning ({t['updates_timed']} timed updates).")


TABLES = {f.__name__: f for f in (durations, gpu_engines, gpu_runs, gpu_preset, scene_choice, scene_grid, claims, phases, no_bypass, sensitivity,
                                  warm_start, stiffness_probe, stiffness_scaled, stiffness_randomised,
                                  stiffness_variability, variability_runs, variability_baselines)}
BLOCK = re.compile(r"(<!-- table:(\w+) -->\n)(.*?)(<!-- /table -->)", re.S)


def render(text: str) -> str:
    def sub(m):
        name = m.group(2)
        if name not in TABLES:
            raise KeyError(f"README: unknown table {name!r}; known: {sorted(TABLES)}")
        return m.group(1) + TABLES[name]() + "\n" + m.group(4)

    return BLOCK.sub(sub, text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only check that README.md is up to date")
    args = ap.parse_args(argv)
    text = README.read_text()
    new = render(text)
    if args.check:
        if new != text:
            print("README.md tables are stale: run python -m benchmarks.readme_tables", file=sys.stderr)
            return 1
        return 0
    README.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
