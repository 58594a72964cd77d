"""Benchmark: the 7-DoF arm's native backend next to the floating pusher's, per thread count.

At equal batch (default 96 rollouts = one update of a 16-learner sweep, 10 s each) and per
`mujoco.rollout` thread count, `native_batched_rollout` (JAX schedule -> MuJoCo rollout ->
observations -> JAX costs) for the pusher, the arm, and the arm with its observation pass
done as one MuJoCo evaluation per control step from Python (`tests/arm_twins.py`, the
reference the batched pass replaced). The three run back to back, `--repeats` times in
rotating order; each row keeps its fastest run and splits it into the MuJoCo rollout and the
observation pass. Ratios to the pusher: of the fastest runs, and the median over repeats of
each repeat's own ratio (runs seconds apart, so less exposed to the load of a shared
machine). Writes benchmarks/results/arm_native.json and .md.

    python -m benchmarks.bench_arm_native [--batch 96] [--duration 10] [--threads 2 16] [--repeats 3]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from experiments import report

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
PARTS = ("pusher", "arm", "arm_loop")  # arm_loop: the per-step Python observation pass


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


def _load() -> list:
    return [round(v, 2) for v in os.getloadavg()]


def _timed(sim) -> dict:
    """Wraps sim.simulate and sim.observations to record their last durations (s)."""
    last = {}

    def wrap(name, fn):
        def timed(*a):
            t0 = time.perf_counter()
            out = fn(*a)
            last[name] = time.perf_counter() - t0
            return out
        return timed

    sim.simulate = wrap("rollout_s", sim.simulate)
    sim.observations = wrap("observe_s", sim.observations)
    return last


def _setup(robot: str, batch: int, duration: float, nthread: int, loop: bool = False):
    """(f, params, weights, keys, timings, steps per call) of `native_batched_rollout` for one robot."""
    import jax

    from benchmarks.bench import _batch_params
    from experiments.push import PushConfig, build
    from saphari_jax.engine.native import native_batched_rollout

    physics = {"duration": float(duration)}
    if robot == "arm":
        physics["controller"] = "actuators"
    cfg = PushConfig(robot=robot, seeds=(0,), demo_t_start=0.0, demo_t_move=min(4.4, float(duration)),
                     total_rollouts=10, physics=physics)
    _, basis, cost, _, _, theta, w = build(cfg)
    one = lambda t: jax.tree.map(lambda a: a[0], t)  # noqa: E731
    theta, w = one(theta), one(w)
    pcfg = cfg.physics_config()
    f = native_batched_rollout(pcfg, basis, cost, nthread=nthread)
    if loop:
        import arm_twins

        sim = f.sim
        sim.observations = lambda states, sens, sched=None: arm_twins.native_observations_loop(sim, states, sens)
    params = _batch_params(theta, batch, jax.random.key(batch))
    keys = jax.random.split(jax.random.key(0), batch)
    return f, params, w, keys, _timed(f.sim), batch * pcfg.n_steps * pcfg.n_substeps


def _accuracy(f) -> dict:
    """Max |batched - per-step loop| of each observation on the last simulated batch (with contact)."""
    import arm_twins

    sim = f.sim
    b = max(sim._buf)
    states, sens = sim._buf[b][0], sim._buf[b][1]
    new, ref = sim.observations(states, sens), arm_twins.native_observations_loop(sim, states, sens)
    travel = np.linalg.norm(ref["x_obj"][:, -1] - ref["x_obj"][:, 0], axis=-1)
    return {"max_abs_diff": {k: float(np.abs(new[k] - ref[k]).max()) for k in ref},
            "max_abs": {k: float(np.abs(ref[k]).max()) for k in ref},
            "box_travel_m_min": float(travel.min()), "rollouts": int(b)}


def run(args) -> dict:
    import jax

    sys.path.insert(0, str(ROOT / "tests"))  # arm_twins: the reference observation pass
    meta = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "cpu": _cpu(), "cores": os.cpu_count(), "host": platform.platform(), "versions": report.software(),
            "jax_backend": jax.default_backend(), "batch": args.batch, "duration_s": args.duration,
            "repeats": args.repeats, "load_before": _load(),
            "command": "python -m benchmarks.bench_arm_native " + " ".join(sys.argv[1:])}
    rows, accuracy = [], None
    for nthread in args.threads:
        runs = {p: _setup("pusher" if p == "pusher" else "arm", args.batch, args.duration, nthread,
                          loop=p == "arm_loop") for p in PARTS}
        for p, (f, params, w, keys, _, _) in runs.items():  # compile, pools, buffers
            jax.block_until_ready(f(params, w, keys))
        times = {p: [] for p in PARTS}
        for r in range(args.repeats):
            for p in PARTS[r % 3:] + PARTS[:r % 3]:
                f, params, w, keys, last, _ = runs[p]
                load = _load()
                c0, t0 = time.process_time(), time.perf_counter()
                jax.block_until_ready(f(params, w, keys))
                t, cpu = time.perf_counter() - t0, time.process_time() - c0
                times[p].append((t, dict(last, cpu_s=cpu), load))
                print(json.dumps({"nthread": nthread, "part": p, "seconds": t, **times[p][-1][1], "load": load}),
                      flush=True)
        best = {p: min(times[p], key=lambda t: t[0]) for p in PARTS}
        for p in PARTS:
            t, split, load = best[p]
            steps = runs[p][5]
            rows.append({"nthread": nthread, "part": p, "batch": args.batch, "seconds": t,
                         "times": [x[0] for x in times[p]], "env_steps_per_s": steps / t,
                         "ratio_vs_pusher": best["pusher"][0] / t * steps / runs["pusher"][5],
                         "ratio_vs_pusher_median": float(np.median([tp[0] / tx[0] for tp, tx in zip(
                             times["pusher"], times[p])])) * steps / runs["pusher"][5],
                         "rollout_s": split.get("rollout_s"), "observe_s": split.get("observe_s"),
                         "cpu_s_min": min(x[1]["cpu_s"] for x in times[p]),
                         "cpu_ratio_vs_pusher": min(x[1]["cpu_s"] for x in times["pusher"])
                         / min(x[1]["cpu_s"] for x in times[p]) * steps / runs["pusher"][5],
                         "rollout_ratio_vs_pusher": best["pusher"][1]["rollout_s"] / split["rollout_s"],
                         "load": load})
        if accuracy is None:
            accuracy = _accuracy(runs["arm"][0])
    meta["load_after"] = _load()
    return {"meta": meta, "rows": rows, "accuracy": accuracy}


def _k(v: float) -> str:
    return f"{v / 1e3:.1f} k"


def markdown(data: dict) -> str:
    m, acc = data["meta"], data["accuracy"]
    names = {"pusher": "floating pusher", "arm": "arm (batched observation pass)",
             "arm_loop": "arm (per-step Python observation pass)"}
    lines = ["# Native backend: the 7-DoF arm vs the floating pusher", "",
             f"- date: {m['date']}", f"- CPU: {m['cpu']}, {m['cores']} cores ({m['host']})",
             f"- versions: {m['versions']}", f"- load (1, 5, 15 min) before / after: {m['load_before']} / "
             f"{m['load_after']}", f"- command: `{m['command']}`", "",
             f"Batch {m['batch']} rollouts of {m['duration_s']:g} s (`native_batched_rollout`: JAX schedule, "
             "`mujoco.rollout`, observations, JAX costs); env-steps/s = physics steps (2 ms) per second "
             f"summed over the batch; each row the fastest of {m['repeats']} runs (pusher, arm and arm "
             "with the per-step loop back to back, in rotating order); vs pusher: of the fastest runs, "
             "and (paired) the median of each repeat's own ratio. rollout / observe: the fastest run's "
             "`mujoco.rollout` and observation pass; rollout vs pusher: the physics alone. The load "
             "average counts this benchmark's own threads. CPU s: the least process CPU time (all threads) "
             "of a run, and the pusher's over the row's (vs pusher), which a shared machine disturbs less.",
             "", "| threads | what | env-steps/s | vs pusher | vs pusher (paired) | s | rollout s | observe s | "
             "rollout vs pusher | CPU s | CPU vs pusher | load 1 min |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in data["rows"]:
        lines.append(f"| {r['nthread']} | {names[r['part']]} | {_k(r['env_steps_per_s'])} | "
                     f"{r['ratio_vs_pusher']:.2f} | {r['ratio_vs_pusher_median']:.2f} | {r['seconds']:.2f} | {r['rollout_s']:.2f} | "
                     f"{r['observe_s']:.3f} | {r['rollout_ratio_vs_pusher']:.2f} | {r['cpu_s_min']:.2f} | "
                     f"{r['cpu_ratio_vs_pusher']:.2f} | {r['load'][0]:.2f} |")
    lines += ["", f"Batched pass vs the per-step loop on the first thread count's batch ({acc['rollouts']} "
              f"rollouts, box pushed at least {acc['box_travel_m_min']:.2f} m): max |difference| (max |value|)", "",
              "| observation | max abs diff | max abs |", "|---|---|---|"]
    for k, v in acc["max_abs_diff"].items():
        lines.append(f"| {k} | {v:.2g} | {acc['max_abs'][k]:.3g} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=96)
    p.add_argument("--duration", type=float, default=10.0, help="s per rollout")
    p.add_argument("--threads", type=int, nargs="+", default=[2, 16])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default=str(RESULTS / "arm_native"), help="path without .json / .md")
    args = p.parse_args()
    data = run(args)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(data, indent=1))
    out.with_suffix(".md").write_text(markdown(data))
    print(markdown(data))


if __name__ == "__main__":
    main()
