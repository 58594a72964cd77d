"""Where stiffness learning does work: candidate settings of the pushing reproduction, each with its ablation.

    python -m benchmarks.probe_stiffness                      # every candidate, the default's seeds and rollouts
    python -m benchmarks.probe_stiffness --only default sym_proj_0.05 --seeds 0 1 --rollouts 200
    python -m benchmarks.probe_stiffness --scaled                # what stiffness buys, no learning (seconds)
    python -m benchmarks.probe_stiffness --randomised            # the same under a box never alike (a minute)
    python -m benchmarks.probe_stiffness --variability           # ... under each family of scene draws (minutes)

Every candidate is a whole `saphari-jax push` run (its own folder under --out) whose learners run
beside the same learners with the stiffness exploration off (`PushConfig.ablation`). Per candidate
the table gives every claim the run checks (the two on stiffness among them) and the run time.
Candidates vary what the paper leaves open or states: the stiffness noise model (the paper's PSD
noise only stiffens; sym_proj can soften), its 2 % factor, the box's load, and the initial
stiffness from several demonstrations (PbD within [300, 500] N/m), and stick-slip (a box whose
friction drops once it slides: `PushingConfig.friction_drop`). Writes
benchmarks/results/probe_stiffness.json and .md.

`--scaled` runs no learning: the 0.1 m/s ramp through the CDMP basis (`probe_scene`'s
candidate) with its stiffness scaled by 1, 2 and 4 everywhere, in each scene, scored by the
project's cost and split by phase (eq. 24's window, after it). It shows where stiffness pays
under eqs. (22)-(24). Writes benchmarks/results/probe_stiffness_scaled.json.

`--randomised` asks the same of a load that changes from rollout to rollout, the case where
compliance should cost most: the same ramp, K scaled by 1, 2 and 4, on boxes of 0.5, 2 and 4 kg
whose friction coefficient is drawn from 0.5x to 1.5x the scene's 0.5 (`RANDOM_FRICTION`, one
rollout per draw, the attractors fixed as a learner's must be). Per box and scale: the window's
velocity error over the draws (mean, spread), the window's cost terms averaged over them, and the
factor by which w_vel would have to grow for the stiffer policy to pay inside the window. Writes
benchmarks/results/probe_stiffness_randomised.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

OUT = Path(__file__).parent / "results"
# a 1 kg box whose friction 0.8 falls by half once it slides (static 7.8 N, sliding 3.9 N)
STICK_SLIP = {"box_mass": 1.0, "box_friction": 0.8, "friction_drop": 0.5}
CANDIDATES = {
    "default": {},
    "psd_0.05": {"p_factor": 0.05},
    "sym_proj_0.02": {"noise_model": "sym_proj"},
    "sym_proj_0.05": {"noise_model": "sym_proj", "p_factor": 0.05},
    "sym_proj_0.1": {"noise_model": "sym_proj", "p_factor": 0.1},
    "pbd_5_demos": {"n_demos": 5},
    "sym_proj_0.05_pbd_5_demos": {"noise_model": "sym_proj", "p_factor": 0.05, "n_demos": 5},
    "box_2kg": {"physics": {"box_mass": 2.0}},
    "box_2kg_sym_proj_0.05": {"noise_model": "sym_proj", "p_factor": 0.05, "physics": {"box_mass": 2.0}},
    "box_1kg_sym_proj_0.1": {"noise_model": "sym_proj", "p_factor": 0.1, "physics": {"box_mass": 1.0}},
    "stick_slip": {"physics": STICK_SLIP},
    "stick_slip_sym_proj_0.05": {"noise_model": "sym_proj", "p_factor": 0.05, "physics": STICK_SLIP},
    "stick_slip_2kg_sym_proj_0.05": {"noise_model": "sym_proj", "p_factor": 0.05,
                                     "physics": {**STICK_SLIP, "box_mass": 2.0}},
    # the paper's rule that w_vel keeps the velocity term primary, applied to a 4 kg box: at the
    # paper's 7e5 the w_ext term is five times the velocity term there (`--randomised`)
    "box_4kg_w_vel_x10": {"w_vel": 7e6, "physics": {"box_mass": 4.0}},
    "box_4kg_w_vel_x10_sym_proj_0.05": {"w_vel": 7e6, "noise_model": "sym_proj", "p_factor": 0.05,
                                        "physics": {"box_mass": 4.0}},
}
SHORT = {0: "Fig. 3 window", 1: "Fig. 3 peak", 2: "Fig. 4 force", 3: "cost falls", 4: "needs stiffness",
         5: "stiffens in the push"}


def main() -> None:
    from experiments import push, report

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=sorted(CANDIDATES), help="candidates to run (default: all)")
    ap.add_argument("--seeds", nargs="+", type=int, help="random seeds (default: the push default's)")
    ap.add_argument("--rollouts", type=int, help="rollouts per learner (default: the push default's)")
    ap.add_argument("--out", default="results/probe_stiffness", help="folder of the runs (default: %(default)s)")
    ap.add_argument("--tag", default="", help="suffix of the result files")
    ap.add_argument("--results", default=str(OUT), help="folder of the result files (default: %(default)s)")
    ap.add_argument("--append", action="store_true", help="keep the other candidates' rows of an earlier table")
    ap.add_argument("--scaled", action="store_true", help="only the scaled-stiffness table (no learning)")
    ap.add_argument("--randomised", action="store_true",
                    help="only the scaled-stiffness table under per-rollout friction draws (no learning)")
    ap.add_argument("--variability", action="store_true",
                    help="only the scaled-stiffness table under each family of per-rollout draws (no learning)")
    args = ap.parse_args()
    if args.variability:
        variability(Path(args.results) / f"probe_stiffness_variability{args.tag}.json")
        return
    if args.scaled:
        scaled(Path(args.results) / "probe_stiffness_scaled.json")
        return
    if args.randomised:
        randomised(Path(args.results) / "probe_stiffness_randomised.json")
        return
    names = args.only or list(CANDIDATES)
    base = Path(args.results) / f"probe_stiffness{args.tag}"
    rows = []
    if args.append and base.with_suffix(".json").exists():
        rows = [r for r in json.loads(base.with_suffix(".json").read_text()) if r["candidate"] not in names]
    for name in names:
        over = dict(CANDIDATES[name])
        if args.seeds:
            over["seeds"] = tuple(args.seeds)
        if args.rollouts:
            over["total_rollouts"] = args.rollouts
        cfg = dataclasses.replace(push.PushConfig(), **over).validate()
        folder = os.path.join(args.out, name)
        t0 = time.perf_counter()
        push.run(cfg, folder, progress=False, overwrite=True)
        wall = time.perf_counter() - t0
        with open(os.path.join(folder, "metrics.json")) as f:
            m = json.load(f)
        claims = [c for c in m["claims"] if "arm" not in c["claim"]]
        rows.append({"candidate": name, "overrides": over, "wall_s": wall, "claims": claims,
                     "software": report.software()})
        print(f"probe_stiffness: {name}: " + "; ".join(f"{'PASS' if c['pass'] else 'FAIL'} {c['measured']}"
                                                     for c in claims) + f" ({wall:.0f} s)", flush=True)
        rows.sort(key=lambda r: list(CANDIDATES).index(r["candidate"]))
        write(rows, base)  # after every candidate: nothing lost


SCALED_SCENES = {"edge (0.5 kg, mu 0.5)": {}, "2 kg box": {"box_mass": 2.0}, "stick-slip (1 kg, mu 0.8 -> 0.4)": STICK_SLIP}


def _ramp_terms(cfg, scales: tuple) -> list[dict]:
    """The 0.1 m/s ramp in `cfg`'s scene with its stiffness scaled by each of `scales`.

    Per scale: the cost S(tau_0) ("total"), each term of eqs. (22)-(23) summed over the window
    and after it ("window_gain", ..., "after_acc") and the window's |v2 - v_target| (m/s).
    """
    import jax
    import jax.numpy as jnp
    import numpy as np

    from benchmarks.probe_scene import candidates
    from experiments import push, report
    from saphari_jax.basis import make_basis
    from saphari_jax.cdmp import CDMPParams
    from saphari_jax.costs import pushing_cost
    from saphari_jax.engine.native import native_batched_rollout

    pcfg = cfg.physics_config()
    basis = make_basis(cfg.n_basis, pcfg.duration, pcfg.dt, cfg.basis_variance)
    th = candidates(cfg, basis)["ramp_0.1"]
    n = len(scales)
    params = CDMPParams(jnp.stack([th.theta_x] * n)[:, None], jnp.stack([th.theta_p * a for a in scales])[:, None],
                        jnp.stack([th.kappa_v] * n))
    w = push.make_weights(cfg, jnp.float64)
    res = native_batched_rollout(pcfg, basis, pushing_cost("force"), trace=True)(
        params, w, jax.random.split(jax.random.key(0), n))
    met = jax.device_get(res.metrics)
    masks = report.phase_masks(np.asarray(res.trace.obs.t[0]), push.target_window(cfg))
    weight = {"gain": (w.w_gain, "k_eig"), "ext": (w.w_ext, "f_ext"), "vel": (w.w_vel, "vel_err"),
              "acc": (w.w_acc, "acc")}
    out = []
    for i in range(n):
        r = {"total": float(res.phi[i])}
        for ph in ("window", "after"):
            for term, (wt, key) in weight.items():
                r[f"{ph}_{term}"] = float(wt * met[key][i][masks[ph]].sum())
            r["total"] += sum(r[f"{ph}_{term}"] for term in weight)
        v2 = np.asarray(res.trace.obs.xd[i, :, 1])
        r["window_speed_err"] = float(np.mean(np.abs(v2[masks["window"]] - cfg.v_target)))
        out.append(r)
    return out


def scaled(out: Path) -> list[dict]:
    """Cost terms by phase of the 0.1 m/s ramp with its stiffness scaled (module docstring)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from experiments import push, report

    rows, scales = [], (1.0, 2.0, 4.0)
    for scene, phys in SCALED_SCENES.items():
        terms = _ramp_terms(push.PushConfig(backend="native", physics=phys), scales)
        for a, t in zip(scales, terms):
            r = {"scene": scene, "physics": phys, "stiffness_scale": a,
                 **{k: t[k] for k in ("total", "window_gain", "window_ext", "window_vel", "window_acc",
                                      "after_gain", "after_ext", "after_vel", "after_acc", "window_speed_err")}}
            rows.append(r)
            print(f"probe_stiffness --scaled: {scene} K x{a:g}: total {r['total']:.4g}; window: gain "
                  f"{r['window_gain']:.3g} ext {r['window_ext']:.3g} vel {r['window_vel']:.3g}; after: gain "
                  f"{r['after_gain']:.3g} ext {r['after_ext']:.3g}; window |v2 - 0.1| {r['window_speed_err']:.4f} m/s",
                  flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"software": report.software(), "rows": rows}, indent=1))
    return rows


RANDOM_FRICTION = (0.5, 0.75, 1.0, 1.25, 1.5)  # x the scene's box friction, one rollout each
RANDOM_MASSES = (0.5, 2.0, 4.0)  # kg


def randomised(out: Path) -> list[dict]:
    """The scaled ramp under per-rollout friction draws, per box mass (module docstring)."""
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    from experiments import push, report

    scales, rows = (1.0, 2.0, 4.0), []
    mu0 = push.PushConfig().physics_config().scene_spec.box_friction
    for mass in RANDOM_MASSES:
        # the ramp's fit depends on the path alone, so every draw runs the same policies
        draws = [_ramp_terms(push.PushConfig(backend="native", physics={"box_mass": mass, "box_friction": mu0 * f}),
                             scales) for f in RANDOM_FRICTION]
        base = None  # the row of K x 1
        for i, a in enumerate(scales):
            err = [d[i]["window_speed_err"] for d in draws]
            r = {"box_mass": mass, "friction": [mu0 * f for f in RANDOM_FRICTION], "stiffness_scale": a,
                 "window_speed_err_mean": float(np.mean(err)), "window_speed_err_spread": float(np.ptp(err)),
                 **{f"window_{t}": float(np.mean([d[i][f"window_{t}"] for d in draws]))
                    for t in ("gain", "ext", "vel")}}
            if base is None:
                base = r
            else:
                saved = base["window_vel"] - r["window_vel"]
                paid = (r["window_gain"] - base["window_gain"]) + (r["window_ext"] - base["window_ext"])
                r["break_even_w_vel_factor"] = float(paid / saved) if saved > 0 else None
            rows.append(r)
            print(f"probe_stiffness --randomised: {mass:g} kg, K x{a:g}: window |v2 - 0.1| "
                  f"{r['window_speed_err_mean']:.4f} m/s (spread {r['window_speed_err_spread']:.4f}); gain "
                  f"{r['window_gain']:.3g} ext {r['window_ext']:.3g} vel {r['window_vel']:.3g}; pays if w_vel x "
                  f"{r.get('break_even_w_vel_factor')}", flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    report.write_json(str(out), {"software": report.software(), "command": "python -m benchmarks.probe_stiffness "
                                 "--randomised", "rows": rows})
    return rows


# one family of per-rollout draws each (`saphari_jax.envs.variability`), and all of them at once: what a real
# push meets (a box placed "approximately" 5 cm away, a table whose friction differs from trial to trial, an
# unplanned push on the hand or the box), each range an assumption stated here
FAMILIES = {
    "friction 0.25-0.75": {"vary_friction": (-0.25, 0.25)},
    "mass 0.25-2 kg": {"vary_mass": (-0.25, 1.5)},
    "placement along +-2 cm": {"vary_along": (-0.02, 0.02)},
    "placement across +-8 mm": {"vary_across": (-0.008, 0.008)},
    "force on the hand across 5-20 N": {"perturb_force": (5.0, 20.0)},
    "force on the hand along 5-20 N": {"perturb_force": (5.0, 20.0), "perturb_direction": "along"},
    "force on the box along 5-20 N": {"perturb_force": (5.0, 20.0), "perturb_on": "box",
                                      "perturb_direction": "along"},
    "all of the above (hand across)": {"vary_friction": (-0.25, 0.25), "vary_mass": (-0.25, 1.5),
                                       "vary_along": (-0.02, 0.02), "vary_across": (-0.008, 0.008),
                                       "perturb_force": (5.0, 20.0)},
}
FAMILY_DRAWS = 20  # scenes per family, the same for every stiffness scale
BREAK_EVEN_MAX = 1.5  # a family is learned only where stiffness pays at w_vel x this or less


def variability(out: Path, scales: tuple = (1.0, 2.0, 4.0), w_vel: float | None = None) -> list[dict]:
    """The ramp with its stiffness scaled by 1, 2 and 4 in each family's drawn scenes (`FAMILIES`): window
    cost terms averaged over FAMILY_DRAWS scenes and the factor w_vel would need for the stiffer ramp to pay
    inside the window (module docstring)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    from benchmarks.probe_scene import candidates
    from experiments import push, report
    from saphari_jax.basis import make_basis
    from saphari_jax.cdmp import CDMPParams
    from saphari_jax.costs import pushing_cost
    from saphari_jax.engine import native

    rows = []
    for family, phys in {"none (deterministic)": {}, **FAMILIES}.items():
        over = {"w_vel": w_vel} if w_vel is not None else {}
        cfg = push.PushConfig(backend="native", physics=phys, **over).validate()
        pcfg = cfg.physics_config()
        basis = make_basis(cfg.n_basis, pcfg.duration, pcfg.dt, cfg.basis_variance)
        th = candidates(cfg, basis)["ramp_0.1"]
        n = len(scales)
        theta = CDMPParams(jnp.stack([th.theta_x] * n), jnp.stack([th.theta_p * a for a in scales]),
                           jnp.stack([th.kappa_v] * n))
        w = push.make_weights(cfg, jnp.float64)
        w = jax.tree.map(lambda a: jnp.broadcast_to(a, (n,) + a.shape), w)
        var = push.variation(dataclasses.replace(cfg, seeds=(0,)))._replace(n_draws=FAMILY_DRAWS if phys else 1)
        one = native.draws_fn(pcfg, var, jnp.float64)(jax.random.key(2024), jnp.float64(1.0))
        draws = jax.tree.map(lambda a: jnp.broadcast_to(a, (n,) + a.shape), one)  # every scale: the same scenes
        _, res = native.make_varied_eval(pcfg, basis, pushing_cost("force"))(theta, w, draws)
        met = jax.device_get(res.metrics)
        t = np.asarray(res.trace.obs.t[0, 0])
        win = report.phase_masks(t, push.target_window(cfg))["window"]
        wt = {"gain": (float(w.w_gain[0]), "k_eig"), "ext": (float(w.w_ext[0]), "f_ext"),
              "vel": (float(w.w_vel[0]), "vel_err"), "acc": (float(w.w_acc[0]), "acc")}
        base = None
        for i, a in enumerate(scales):
            # each term summed over the window (and the eigenvalues), then averaged over the draws
            m_draws = np.shape(met["vel_err"])[1]
            terms = {f"window_{k}": float(wk * np.mean(np.sum(np.asarray(met[key])[i][:, win].reshape(m_draws, -1),
                                                              axis=1))) for k, (wk, key) in wt.items()}
            v2 = np.asarray(res.trace.obs.xd[i, :, :, 1])
            err = np.mean(np.abs(v2[:, win] - cfg.v_target), axis=1)  # (draws,)
            r = {"family": family, "physics": phys, "stiffness_scale": a, "n_draws": int(err.size),
                 "w_vel": cfg.w_vel, "window_speed_err_mean": float(np.mean(err)),
                 "window_speed_err_spread": float(np.ptp(err)), **terms}
            if base is None:
                base = r
                # the paper's rule, the velocity term the primary part of eq. (22): w_vel x this makes the window's
                # velocity term as large as its other running terms together (for the compliant ramp)
                rule = (r["window_gain"] + r["window_ext"] + r["window_acc"]) / r["window_vel"]
            else:
                saved = base["window_vel"] - r["window_vel"]
                paid = (r["window_gain"] - base["window_gain"]) + (r["window_ext"] - base["window_ext"]) + (
                    r["window_acc"] - base["window_acc"])
                r["break_even_w_vel_factor"] = float(paid / saved) if saved > 0 else None
            r["rule_w_vel_factor"] = float(rule)
            rows.append(r)
            print(f"probe_stiffness --variability: {family}, K x{a:g}: window |v2 - 0.1| "
                  f"{r['window_speed_err_mean']:.4f} m/s (spread {r['window_speed_err_spread']:.4f}); pays if w_vel x "
                  f"{r.get('break_even_w_vel_factor')}", flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    report.write_json(str(out), {"software": report.software(), "command": "python -m benchmarks.probe_stiffness "
                                 "--variability", "draws_per_family": FAMILY_DRAWS, "rows": rows})
    write_variability_md(rows, out.with_suffix(".md"))
    return rows


def write_variability_md(rows: list, path: Path) -> None:
    """The family table as markdown (`variability_cells`)."""
    head, cells = variability_cells(rows)
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    lines += ["| " + " | ".join(c) + " |" for c in cells]
    path.write_text("\n".join(lines) + "\n")


def variability_cells(rows: list) -> tuple[list, list]:
    """(header, rows of cells): per family and stiffness scale, the window error over the draws, the break-even
    w_vel factor at the paper's weights, the paper's rule's w_vel factor and the break-even left at it (bold:
    at most BREAK_EVEN_MAX, a candidate for learning)."""
    def fmt(f):
        return "never (no saving)" if f is None else f"**{f:.2f}x**" if f <= BREAK_EVEN_MAX else f"{f:.2f}x"

    out = []
    for r in rows:
        be = r.get("break_even_w_vel_factor", "")
        first = r["stiffness_scale"] == 1.0
        out.append([r["family"], f"x{r['stiffness_scale']:g}", f"{r['window_speed_err_mean']:.4f}",
                    f"{r['window_speed_err_spread']:.4f}", "" if first else fmt(be),
                    f"{r['rule_w_vel_factor']:.2f}x" if first else "",
                    "" if first or be is None else fmt(be / r["rule_w_vel_factor"])])
    return (["scenes drawn per rollout", "K scale", "window \\|v₂ − 0.1\\| [m/s], mean over draws", "its spread",
             "break-even w_vel factor, paper's weights", "paper's rule: w_vel x",
             "break-even left at the rule's w_vel"], out)


def write(rows: list, base: Path) -> None:
    """The table as base.json and base.md."""
    base.parent.mkdir(parents=True, exist_ok=True)
    base.with_suffix(".json").write_text(json.dumps(rows, indent=1))
    lines = ["| candidate | " + " | ".join(SHORT[i] for i in range(len(SHORT))) + " | run time |",
             "| --- |" + " --- |" * (len(SHORT) + 1)]
    for r in rows:
        cells = [f"{'**pass**' if c['pass'] else 'fail'}: {c['measured']}" for c in r["claims"]]
        lines.append(f"| {r['candidate']} | " + " | ".join(cells) + f" | {r['wall_s']:.0f} s |")
    base.with_suffix(".md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
