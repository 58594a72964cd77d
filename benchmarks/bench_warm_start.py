"""Warm starts: the same `saphari-jax push` twice in fresh processes, with an empty compilation cache.

    python -m benchmarks.bench_warm_start [--backend mjx native] [--rollouts 20]

Each pair runs in a new, empty cache folder: the first process compiles and fills it, the
second loads from it. Recorded per run (from its metrics.json `timing_s`): the first update
including its compile (`first_call_s`), a steady update (`run_s / updates_timed`: the later
updates' mean), their difference (`overhead_s`: what the first update waits for, i.e.
tracing, compiling or loading the compiled programs, before its physics runs), the first
evaluation (`eval_compile_and_run_s`), and the process's wall time. Writes
benchmarks/results/warm_start.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results"


def _run(backend: str, rollouts: int, cache: str, out: str) -> dict:
    env = {**os.environ, "SAPHARI_JAX_CACHE_DIR": cache, "SAPHARI_JAX_CACHE": "1"}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    cmd = [sys.executable, "-m", "saphari_jax.cli", "push", "--backend", backend, "--rollouts", str(rollouts),
           "--seeds", "0", "1", "--out", out, "--no-progress"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, cwd=ROOT, capture_output=True)
    wall = time.perf_counter() - t0
    timing = json.loads((Path(out) / "metrics.json").read_text())["timing_s"]
    steady = timing["run_s"] / max(1, timing["updates_timed"])
    return {"wall_s": wall, "first_call_s": timing["first_call_s"], "steady_update_s": steady,
            "overhead_s": timing["first_call_s"] - steady,
            "eval_compile_and_run_s": timing["eval_compile_and_run_s"], "build_s": timing["build_s"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", nargs="+", default=["mjx", "native"])
    ap.add_argument("--rollouts", type=int, default=20)
    args = ap.parse_args(argv)
    rows = []
    for backend in args.backend:
        with tempfile.TemporaryDirectory() as tmp:
            cache = os.path.join(tmp, "cache")
            cold = _run(backend, args.rollouts, cache, os.path.join(tmp, "cold"))
            warm = _run(backend, args.rollouts, cache, os.path.join(tmp, "warm"))
        rows.append({"backend": backend, "cold": cold, "warm": warm,
                     "first_update_ratio": cold["first_call_s"] / warm["first_call_s"],
                     "overhead_ratio": cold["overhead_s"] / max(warm["overhead_s"], 1e-3),
                     "wall_ratio": cold["wall_s"] / warm["wall_s"]})
        print(f"{backend}: first update (incl. compile) {cold['first_call_s']:.1f} s cold, "
              f"{warm['first_call_s']:.1f} s warm ({rows[-1]['first_update_ratio']:.1f}x); its wait before the "
              f"physics {cold['overhead_s']:.2f} s -> {warm['overhead_s']:.2f} s ({rows[-1]['overhead_ratio']:.1f}x); wall "
              f"{cold['wall_s']:.1f} s -> {warm['wall_s']:.1f} s", flush=True)
    data = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": platform.platform(),
            "cpus": os.cpu_count(), "load_avg_start": os.getloadavg(), "rollouts": args.rollouts,
            "runs": rows}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "warm_start.json").write_text(json.dumps(data, indent=1))
    lines = [f"# Warm starts ({data['date']}, {data['cpus']} CPUs, load {data['load_avg_start'][0]:.1f})", "",
             "| backend | first update cold [s] | warm [s] | ratio | wait before its physics, cold [s] | warm [s] "
             "| ratio | steady update [s] | process wall cold [s] | warm [s] |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    lines += [f"| {r['backend']} | {r['cold']['first_call_s']:.1f} | {r['warm']['first_call_s']:.1f} | "
              f"{r['first_update_ratio']:.1f}x | {r['cold']['overhead_s']:.2f} | {r['warm']['overhead_s']:.2f} | "
              f"{r['overhead_ratio']:.1f}x | {r['warm']['steady_update_s']:.2f} | {r['cold']['wall_s']:.1f} | "
              f"{r['warm']['wall_s']:.1f} |" for r in rows]
    (OUT / "warm_start.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
