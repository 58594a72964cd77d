"""Where stiffness learning does work: candidate settings of the pushing reproduction, each with its ablation.

    python -m benchmarks.probe_stiffness                      # every candidate, the default's seeds and rollouts
    python -m benchmarks.probe_stiffness --only default sym_proj_0.05 --seeds 0 1 --rollouts 200

Every candidate is a whole `saphari-jax push` run (its own folder under --out) whose learners run
beside the same learners with the stiffness exploration off (`PushConfig.ablation`). Per candidate
the table gives every claim the run checks (the two on stiffness among them) and the run time.
Candidates vary what the paper leaves open or states: the stiffness noise model (the paper's PSD
noise only stiffens; sym_proj can soften), its 2 % factor, the box's load, and the initial
stiffness from several demonstrations (PbD within [300, 500] N/m), and stick-slip (a box whose
friction drops once it slides: `PushingConfig.friction_drop`). Writes
benchmarks/results/probe_stiffness.json and .md.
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
    args = ap.parse_args()
    names = args.only or list(CANDIDATES)
    rows = []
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
        write(rows, Path(args.results) / f"probe_stiffness{args.tag}")  # after every candidate: nothing lost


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
