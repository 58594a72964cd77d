"""Reruns the pushing results the README quotes and keeps their small files.

    python -m benchmarks.pushing_results [--only NAME ...] [--work results/pushing_runs]

Each run is an ordinary `saphari-jax` command writing into `--work/NAME` (full outputs,
checkpoints included, so an interrupted run resumes); its summary files (metrics.json,
claims.md, summary.json, updates.csv and the figures) are then copied into
benchmarks/results/pushing/NAME/, from which `python -m benchmarks.readme_tables` writes the
README's tables. Each push run learns its attractor-only twins beside it (the ablation), so
it costs about twice the rollouts of its learners alone; the run times are in each
metrics.json (`timing_s.total_s`) and in the README's table.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KEEP = ("metrics.json", "claims.md", "summary.json", "updates.csv", "config.json", "learning_curve.png",
        "velocity.png", "ext_force.png", "ext_torque.png", "stiffness.png", "learning_curves.png", "final_cost.png",
        "push.mp4")
# name -> saphari-jax arguments (the embedded defaults unless stated)
RUNS = {
    "push_native": ["push", "--backend", "native"],
    # the two backends side by side at the paper's 150 rollouts (MJX on a 2-core CPU is too
    # slow on the edge scene for the 1000-rollout default)
    "push_mjx_150": ["push", "--backend", "mjx", "--rollouts", "150"],
    "push_native_150": ["push", "--backend", "native", "--rollouts", "150"],
    "push_arm_native": ["push", "--robot", "arm", "--backend", "native"],
    "push_cube_native": ["push", "--backend", "native", "--scene", "cube"],
    # 64 learners: no learner may pass the box, whatever the noise
    "sweep_no_bypass": ["sweep", "--xi-x", "0.005", "0.01", "0.02", "0.04", "--seeds", *map(str, range(16)),
                        "--base", 'backend="native"', "--rollouts", "150"],
    # where the limit lies: the curve out to 1000 rollouts against xi_x and h_lambda
    "sweep_sensitivity": ["sweep", "--xi-x", "0.005", "0.01", "0.02", "0.04", "--h-lambda", "10", "30",
                          "--seeds", "0", "1", "2", "--base", 'backend="native"', "--rollouts", "1000"],
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=sorted(RUNS), help="runs to redo (default: all)")
    ap.add_argument("--work", default="results/pushing_runs", help="where the full runs go (default: %(default)s)")
    ap.add_argument("--probe", action="store_true", help="also rerun benchmarks/probe_scene.py")
    args = ap.parse_args(argv)
    exe = Path(sys.executable).with_name("saphari-jax")
    for name in args.only or list(RUNS):
        out = Path(args.work) / name
        cmd = [str(exe), *RUNS[name], "--out", str(out), "--no-progress"]
        if (out / "checkpoint.npz").exists():
            cmd.append("--resume")
        print("+", " ".join(cmd), flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT)
        dest = ROOT / "benchmarks" / "results" / "pushing" / name
        dest.mkdir(parents=True, exist_ok=True)
        for f in KEEP:
            if (out / f).exists():
                shutil.copy2(out / f, dest / f)
    if args.probe:
        subprocess.run([sys.executable, "-m", "benchmarks.probe_scene"], check=True, cwd=ROOT)
    return 0


if __name__ == "__main__":
    sys.exit(main())
