"""`python -m benchmarks.bench_native`: the native sweep CLI against a plain MuJoCo loop and the
`mujoco.rollout` ceiling, in one run -> JSON + Markdown.

    python -m benchmarks.bench_native                        # -> benchmarks/results/native_ceiling.{json,md}
    python -m benchmarks.bench_native --skip scaling --cli-runs 1

Measured in one run, on the rollouts of the sweep's first update (S learners x (K - sigma + 1)
rollouts of N control steps, each held over n_substeps physics steps):
  loop      a plain Python loop over MuJoCo C: `mj_step` with the impedance law
            F = K (x_d - x) - kappa_v xd + m g in NumPy before every physics step (x_d, K,
            kappa_v of the control step held over its substeps) and f_ext summed from
            qfrc_constraint, one thread (`bench.bench_loop`'s loop)
  ceiling   `mujoco.rollout` replaying the same per-physics-step controls on all threads
            (controls precomputed, nothing else)
  cli       the whole `saphari-jax sweep ... backend="native"` command in a subprocess: wall
            time from launch to exit (imports, build, compile, every update, the final
            evaluation, outputs), env-steps = physics steps of every rollout it simulates
  profile   one native update at the sweep's batch, stage by stage
  scaling   seconds per native update against K, N, S and CPU threads
The loop and the ceiling are measured before and after the CLI runs (best kept); `others_cores`
is the CPU the machine's other processes used meanwhile (from /proc/stat, in cores).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SWEEP = ["sweep", "--xi-x", "0.005", "0.01", "0.02", "0.04", "--seeds", "0", "1", "2", "3",
         "--rollouts", "150", "--base", 'backend="native"', "--no-plots", "--no-progress"]
PARTS = ("loop", "ceiling", "cli", "profile", "scaling")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="benchmarks/results", help="output folder (default: %(default)s)")
    p.add_argument("--tag", default="native_ceiling", help="file stem (default: %(default)s)")
    p.add_argument("--cli-runs", type=int, default=2, help="CLI runs (the first may fill the compile cache)")
    p.add_argument("--cli-tree", nargs="+", default=["."], metavar="DIR[=LABEL]",
                   help="checkouts to run the CLI from, in turn each run (e.g. an older commit's, for a "
                        "before/after); LABEL names the code (default: its git commit)")
    p.add_argument("--loop-rollouts", type=int, default=12, help="rollouts of the first update the loop replays")
    p.add_argument("--repeats", type=int, default=2, help="timed calls per figure (best kept)")
    p.add_argument("--skip", nargs="*", default=[], choices=PARTS, help="parts to leave out")


# --------------------------------------------------------------------------- machine and load

def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


class Load:
    """CPU used by the machine's other processes over a span (cores), from /proc/stat and os.times."""

    @staticmethod
    def _busy() -> float:
        try:
            with open("/proc/stat") as f:
                v = [int(x) for x in f.readline().split()[1:9]]
        except OSError:
            return float("nan")
        return (sum(v) - v[3] - v[4]) / os.sysconf("SC_CLK_TCK")  # s, all cores, less idle and iowait

    @staticmethod
    def _own() -> float:
        t = os.times()
        return t.user + t.system + t.children_user + t.children_system

    def __enter__(self):
        self.t0, self.b0, self.o0 = time.perf_counter(), self._busy(), self._own()
        self.loadavg0 = os.getloadavg()[0]
        return self

    def __exit__(self, *exc):
        dt = time.perf_counter() - self.t0
        self.others_cores = max(0.0, ((self._busy() - self.b0) - (self._own() - self.o0)) / dt)
        self.loadavg = (self.loadavg0, os.getloadavg()[0])

    def row(self) -> dict:
        return {"others_cores": round(self.others_cores, 2), "loadavg_1min": [round(v, 2) for v in self.loadavg]}


def _versions() -> dict:
    import jax
    import mujoco

    return {"python": platform.python_version(), "jax": jax.__version__, "mujoco": mujoco.__version__,
            "numpy": np.__version__}


def _best(fn, repeats):
    ts = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts), ts


# --------------------------------------------------------------------------- the sweep's first update

def sweep_config(argv=SWEEP):
    from experiments import sweep

    p = argparse.ArgumentParser()
    sweep.add_arguments(p)
    return sweep.config_from_args(p.parse_args(argv[1:]))


class First:
    """The sweep's group, update and the schedules of its first update (parallel.run_groups' keys)."""

    def __init__(self, cfg, nthread=None):
        import jax
        import jax.numpy as jnp

        from experiments import push, sweep
        from saphari_jax.engine import native
        from saphari_jax.cdmp import cdmp_policy
        from saphari_jax.engine import learn

        jax.config.update("jax_cpu_enable_async_dispatch", False)  # as the sweep runs
        groups, pc = sweep.build_groups(cfg)
        if len(groups) != 1:
            raise ValueError("bench_native: one noise model (one group) expected")
        self.group, self.pc, self.pcfg = groups[0], pc, pc.physics_config()
        _, basis, cost, learner, *_ = push.build(pc)
        self.learner, self.basis, self.cost = learner, basis, cost
        self.update = (self.group.batched_update if nthread is None else
                       native.make_native_update(learner, self.pcfg, basis, cost, batched=True, nthread=nthread))
        self.sim = self.update.sim
        self.keys = jax.vmap(lambda s: jax.random.fold_in(jax.random.key(s), 0))(jnp.asarray(self.group.seeds))
        dtype = native._dtype()
        one = native._schedule_fn(cdmp_policy(basis), self.pcfg.n_steps, self.sim.controls,
                                  jnp.asarray(self.sim.x0, dtype), dtype)

        def prep(state, key):
            params, state, batch, keys = learn.ask_batch(learner, state, key, True)
            return params, state, jax.vmap(one)(batch, keys)

        self.prep = jax.jit(jax.vmap(prep))
        score_one = native._score_fn(cost, self.pcfg.dt, self.pcfg.bound, False, self.sim.obs_type)

        def tell(state, params, cp, obs, sched):
            res = jax.vmap(score_one, in_axes=(None, 0, 0))(cp, obs, sched)
            return learn.tell_batch(learner, state, params, res, True)

        self.tell = jax.jit(jax.vmap(tell))
        self.params, self.state1, self.sched = self.prep(self.group.states, self.keys)
        flat = lambda a: np.asarray(a).reshape((-1,) + a.shape[2:])  # noqa: E731
        self.flat = jax.tree.map(flat, self.sched)
        self.b = self.flat.ctrl.shape[0]
        self.steps = self.b * self.pcfg.n_steps * self.pcfg.n_substeps  # physics steps of one update
        self.n_calls = pc.n_tells + 1  # updates and the final evaluation

    def per_step_controls(self) -> np.ndarray:
        return np.repeat(np.asarray(self.flat.ctrl, np.float64), self.pcfg.n_substeps, axis=1)


# --------------------------------------------------------------------------- parts

def plain_loop(first: First, idx) -> tuple[float, int, float]:
    """The plain loop over rollouts `idx`: (seconds, physics steps, max |x - x_native| m)."""
    import mujoco

    from saphari_jax.envs import pushing

    pcfg = first.pcfg
    m = pushing.mj_model(pcfg)
    d = mujoco.MjData(m)
    qadr, dadr = pushing.pusher_indices(m)
    x0 = m.body_pos[m.body("pusher").id].copy()
    g = np.array([0.0, 0.0, pcfg.pusher_mass * -m.opt.gravity[2]])
    n, n_sub = pcfg.n_steps, pcfg.n_substeps
    xs = []
    t0 = time.perf_counter()
    for r in idx:
        x_d, k = np.asarray(first.flat.x_d[r], np.float64), np.asarray(first.flat.k[r], np.float64)
        kv = float(first.flat.kappa_v[r, 0])
        mujoco.mj_resetData(m, d)
        f_ext, x = np.zeros((n, 3)), np.zeros((n, 3))
        for i in range(n):
            xdi, ki = x_d[i], k[i]
            f = np.zeros(3)
            for _ in range(n_sub):
                xi, v = x0 + d.qpos[qadr], d.qvel[dadr]
                d.qfrc_applied[dadr] = ki @ (xdi - xi) - kv * v + g
                mujoco.mj_step(m, d)
                f += d.qfrc_constraint[dadr]
            f_ext[i], x[i] = f / n_sub, x0 + d.qpos[qadr]
        xs.append(x)
    t = time.perf_counter() - t0
    obs = first.sim.observe(first.flat.ctrl[idx], type(first.flat)(*(np.asarray(a)[idx] for a in first.flat)))
    dev = float(np.max(np.abs(np.stack(xs) - obs["x"][:, 1:])))
    return t, len(idx) * n * n_sub, dev


def bench_loop(rec, first, args, note):
    idx = np.linspace(0, first.b - 1, min(args.loop_rollouts, first.b)).round().astype(int)
    kv_const = bool(np.all(first.flat.kappa_v == first.flat.kappa_v[:, :1]))
    if not kv_const:
        raise ValueError("bench_native: kappa_v varies over time; the loop holds one value per rollout")
    with Load() as load:
        runs = [plain_loop(first, idx) for _ in range(args.repeats)]
    t = min(r[0] for r in runs)
    rec.add(part="loop", what="mj_step Python loop + NumPy impedance, 1 thread" + note, rollouts=len(idx),
            seconds=t, times=[r[0] for r in runs], physics_steps=runs[0][1], physics_steps_per_s=runs[0][1] / t,
            max_dev_from_native_m=runs[0][2], **load.row())


def bench_ceiling(rec, first, args, note):
    from mujoco import rollout as mj_rollout

    sim = first.sim
    per_step = first.per_step_controls()
    out = np.empty((first.b, per_step.shape[1], sim.state0.size))
    init = np.broadcast_to(sim.state0, (first.b, sim.state0.size)).copy()
    warm = np.zeros((first.b, sim.model.nv))
    run = lambda: mj_rollout.rollout(sim.model, sim.datas, init, per_step, initial_warmstart=warm,  # noqa: E731
                                     state=out, persistent_pool=True)
    run()
    with Load() as load:
        t, ts = _best(run, args.repeats)
    rec.add(part="ceiling", what=f"mujoco.rollout replaying the update's controls, {len(sim.datas)} threads" + note,
            rollouts=first.b, seconds=t, times=ts, physics_steps=first.steps, physics_steps_per_s=first.steps / t,
            **load.row())


def _cache_files() -> int | None:
    from saphari_jax.cli import compilation_cache_dir

    path = compilation_cache_dir()
    return None if path is None or not os.path.isdir(path) else len(os.listdir(path))


def _tree_rev(tree: str) -> str:
    p = subprocess.run(["git", "-C", tree, "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", tree, "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    return (p.stdout.strip() or os.path.abspath(tree)) + (" + changes" if dirty else "")


def bench_cli(rec, first, tree: str, label: str, run: int):
    """One whole sweep CLI run from checkout `tree` (a subprocess, wall time launch to exit)."""
    out = tempfile.mkdtemp(prefix="bench_native_")
    cmd = [sys.executable, "-m", "saphari_jax.cli", *SWEEP, "--out", out, "--overwrite"]
    cache = _cache_files()
    with Load() as load:
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=tree)
        t = time.perf_counter() - t0
    if p.returncode:
        raise RuntimeError(f"bench_native: {' '.join(cmd)} failed:\n{p.stderr[-2000:]}")
    try:
        with open(os.path.join(out, "summary.json")) as f:
            timing = json.load(f).get("timing_s")
    except (OSError, ValueError):
        timing = None
    shutil.rmtree(out, ignore_errors=True)
    steps = first.n_calls * first.steps
    rec.add(part="cli", what=f"saphari-jax sweep (native), code {label}, run {run}", code=label,
            tree=os.path.abspath(tree), rollouts=first.n_calls * first.b, seconds=t, physics_steps=steps,
            physics_steps_per_s=steps / t, cache_files_before=cache, sweep_timing_s=timing,
            command=" ".join(["saphari-jax"] + SWEEP), **load.row())


def bench_profile(rec, first, args):
    """One update at the sweep's batch, stage by stage (the serial stages' CPU seconds too)."""
    import jax
    import jax.numpy as jnp
    from mujoco import rollout as mj_rollout

    from saphari_jax.envs import pushing

    sim, fl = first.sim, first.flat
    lead = first.sched.kappa_v.shape[:2]
    dtype = first.sched.x_d.dtype

    def stage(name, fn, what):
        fn()
        with Load() as load:
            c0 = time.process_time()
            t, ts = _best(fn, args.repeats)
            cpu = (time.process_time() - c0) / len(ts)
        rec.add(part="profile", stage=name, what=what, seconds=t, times=ts, cpu_s=cpu, **load.row())

    to_jax = lambda o: {k: jnp.asarray(v.reshape(lead + v.shape[1:]), dtype) for k, v in o.items()}  # noqa: E731
    states = np.empty((first.b, first.pcfg.n_steps * first.pcfg.n_substeps, sim.state0.size))
    init = np.broadcast_to(sim.state0, (first.b, sim.state0.size)).copy()
    warm = np.zeros((first.b, sim.model.nv))
    per_step = first.per_step_controls()
    stage("ask", lambda: jax.block_until_ready(first.prep(first.group.states, first.keys)),
          "jit: ask_batch + schedules + controls")
    stage("repeat", first.per_step_controls, "np.repeat of the controls over the substeps")
    stage("rollout", lambda: mj_rollout.rollout(sim.model, sim.datas, init, per_step, initial_warmstart=warm,
                                                state=states, persistent_pool=True),
          f"mujoco.rollout, {len(sim.datas)} threads, full states")
    stage("trajectories", lambda: sim.trajectories(states, fl.x_d, fl.k, fl.kappa_v), "NumPy x, xd, f_ext")
    stage("box_centres", lambda: pushing.box_centres(sim.model, states, sim.n_sub), "NumPy box centres")
    stage("observe", lambda: sim.observe(fl.ctrl, fl),
          f"NativePushing.observe: the four above in chunks of {sim.chunk} over {sim.nthread} workers")
    obs = sim.observe(fl.ctrl, fl)
    stage("to_jax", lambda: jax.block_until_ready(to_jax(obs)), "observations into JAX arrays")
    jobs = to_jax(obs)
    stage("tell", lambda: jax.block_until_ready(first.tell(first.state1, first.params, first.group.cost_params,
                                                           jobs, first.sched)), "jit: score + tell")
    keys = jax.vmap(jax.random.fold_in, in_axes=(0, None))(first.keys, 0)
    stage("update", lambda: jax.block_until_ready(first.update(first.group.states, first.group.cost_params, keys)),
          "make_native_update: one whole update")


def _scaling_cfg(k=10, sigma=5, n=1000, xis=4, seeds=4):
    from experiments import sweep

    dur = n * 0.01
    base = {"backend": "native", "n_rollouts": k, "n_reuse": sigma, "total_rollouts": k,
            "physics": {"duration": dur}}
    if dur < 4.4:
        base.update(demo_t_start=0.0, demo_t_move=dur)
    xi = [0.005, 0.01, 0.02, 0.04, 0.08, 0.16][:xis]
    return sweep.SweepConfig(base=base, grid={"xi_x": xi}, seeds=tuple(range(seeds))).validate()


def bench_scaling(rec, args):
    import jax

    rows = [dict(), dict(k=4, sigma=2), dict(k=20, sigma=10), dict(n=250), dict(n=500), dict(xis=1),
            dict(seeds=8), dict(nthread=1)]
    for r in rows:
        r = dict(r)
        nthread = r.pop("nthread", None)
        first = First(_scaling_cfg(**r), nthread)
        keys = jax.vmap(jax.random.fold_in, in_axes=(0, None))(first.keys, 0)
        g = first.group
        run = lambda: jax.block_until_ready(first.update(g.states, g.cost_params, keys))  # noqa: E731
        t0 = time.perf_counter()
        run()
        first_s = time.perf_counter() - t0
        with Load() as load:
            t, ts = _best(run, args.repeats)
        s, n_roll = first.sched.kappa_v.shape[:2]
        rec.add(part="scaling", K=first.pc.n_rollouts, sigma=first.pc.n_reuse, rollouts_per_learner=n_roll,
                N=first.pcfg.n_steps, S=s, nthread=first.sim.nthread, rollouts=first.b, seconds=t, times=ts,
                first_call_s=first_s, physics_steps=first.steps, physics_steps_per_s=first.steps / t,
                us_per_rollout_step=t / (first.b * first.pcfg.n_steps) * 1e6, **load.row())


# --------------------------------------------------------------------------- output

class Recorder:
    def __init__(self, out: Path, tag: str, meta: dict):
        self.out, self.tag, self.meta, self.rows = out, tag, meta, []
        out.mkdir(parents=True, exist_ok=True)

    def add(self, **row):
        self.rows.append(row)
        print(json.dumps(row), flush=True)
        self.write()

    def rate(self, part) -> float | None:
        rates = [r["physics_steps_per_s"] for r in self.rows if r["part"] == part]
        return max(rates) if rates else None

    def _bracket(self, i: int, part: str) -> float | None:
        """Mean rate of `part`'s measurements just before and just after row i."""
        before = [r for r in self.rows[:i] if r["part"] == part][-1:]
        after = [r for r in self.rows[i + 1:] if r["part"] == part][:1]
        rates = [r["physics_steps_per_s"] for r in before + after]
        return float(np.mean(rates)) if rates else None

    def summary(self) -> dict:
        """Each CLI run against the loop and ceiling measured right before and after it; per code
        the median over its runs (and the range)."""
        s = {"loop_steps_per_s_best": self.rate("loop"), "ceiling_steps_per_s_best": self.rate("ceiling")}
        by_code: dict = {}
        for i, r in enumerate(self.rows):
            if r["part"] != "cli":
                continue
            loop, ceil = self._bracket(i, "loop"), self._bracket(i, "ceiling")
            r["loop_bracket_steps_per_s"], r["ceiling_bracket_steps_per_s"] = loop, ceil
            r["vs_loop"] = r["physics_steps_per_s"] / loop if loop else None
            r["vs_ceiling"] = r["physics_steps_per_s"] / ceil if ceil else None
            r["ceiling_vs_loop"] = ceil / loop if loop and ceil else None
            by_code.setdefault(r["code"], []).append(r)
        for code, runs in by_code.items():
            med = lambda k: float(np.median([r[k] for r in runs])) if all(r[k] for r in runs) else None  # noqa: E731
            rng = lambda k: [min(r[k] for r in runs), max(r[k] for r in runs)] if all(r[k] for r in runs) else None  # noqa: E731
            s.setdefault("cli", {})[code] = {
                "runs": len(runs), "steps_per_s": med("physics_steps_per_s"), "seconds": med("seconds"),
                "vs_loop": med("vs_loop"), "vs_loop_range": rng("vs_loop"), "vs_ceiling": med("vs_ceiling"),
                "vs_ceiling_range": rng("vs_ceiling"), "ceiling_vs_loop": med("ceiling_vs_loop")}
        return s

    def write(self):
        data = {"meta": self.meta, "summary": self.summary(), "rows": self.rows}
        (self.out / f"{self.tag}.json").write_text(json.dumps(data, indent=1))
        (self.out / f"{self.tag}.md").write_text(markdown(data))


def _k(v):
    return "" if v is None else f"{v / 1e3:.1f} k"


def markdown(data: dict) -> str:
    m, s, rows = data["meta"], data["summary"], data["rows"]
    f = lambda v, nd=3: "" if v is None else (f"{v:.{nd}g}" if isinstance(v, float) else str(v))  # noqa: E731
    lines = [f"# Native sweep against the plain loop and the mujoco.rollout ceiling ({m['tag']})", "",
             f"- date: {m['date']}", f"- machine: {m['cpu']}, {m['cores']} CPU cores ({m['host']})",
             f"- load average before / after: {m['load_before']} / {m.get('load_after', '')}",
             f"- versions: {m['versions']}", f"- command: `{m['command']}`",
             f"- sweep: `saphari-jax {' '.join(SWEEP)}`: {m.get('sweep', '')}", "",
             "env-steps = physics steps (2 ms) summed over every rollout. `others cores`: CPU that the "
             "machine's other processes used during the measurement.", "",
             "Ratios: each CLI run against the mean of the loop (ceiling) measured right before and right "
             "after it; per code the median over its runs [range].", "",
             *(f"- **code {code}: whole CLI {_k(c['steps_per_s'])} env-steps/s, {f(c['seconds'], 4)} s; "
               f"{f(c['vs_loop'])} x the plain loop {c['vs_loop_range'] and [round(v, 2) for v in c['vs_loop_range']]}, "
               f"{f(c['vs_ceiling'])} x the ceiling {c['vs_ceiling_range'] and [round(v, 3) for v in c['vs_ceiling_range']]} "
               f"({c['runs']} runs; ceiling / loop {f(c['ceiling_vs_loop'])})**" for code, c in s.get("cli", {}).items()),
             "",
             "| part | what | rollouts | s | env-steps/s | vs loop | vs ceiling | others cores | load avg |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["part"] in ("loop", "ceiling", "cli"):
            lines.append(f"| {r['part']} | {r['what']} | {r['rollouts']} | {r['seconds']:.2f} | "
                         f"{_k(r['physics_steps_per_s'])} | {f(r.get('vs_loop'))} | {f(r.get('vs_ceiling'))} | "
                         f"{r['others_cores']} | {r['loadavg_1min']} |")
    cli = [r for r in rows if r["part"] == "cli" and r.get("sweep_timing_s")]
    if cli:
        lines += ["", "## Where the CLI's wall time goes (the sweep's own timing_s)", "",
                  "| run | wall s | imports, parsing, outputs | build (configs, demos, learners, simulator) | "
                  "first update (compile + 1 update) | updates 2..n | final evaluation, checkpoints, rows | s / update |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in cli:
            t = r["sweep_timing_s"]
            first_s = sum(t.get("first_call_s") or [0.0])
            final = t["total_s"] - t["build_s"] - first_s - t["run_s"]
            lines.append(f"| {r['what']} | {r['seconds']:.1f} | {r['seconds'] - t['total_s']:.1f} | {t['build_s']:.1f} | "
                         f"{first_s:.1f} | {t['run_s']:.1f} | {final:.1f} | "
                         f"{t['run_s'] / max(1, t['updates_timed']):.3f} |")
    prof = [r for r in rows if r["part"] == "profile"]
    if prof:
        lines += ["", "## One native update at the sweep's batch, stage by stage", "",
                  "| stage | what | s | CPU s (process) | others cores |", "|---|---|---|---|---|"]
        lines += [f"| {r['stage']} | {r['what']} | {r['seconds']:.3f} | {r['cpu_s']:.3f} | {r['others_cores']} |"
                  for r in prof]
    sc = [r for r in rows if r["part"] == "scaling"]
    if sc:
        lines += ["", "## Scaling: one native update (compile excluded)", "",
                  "| K | sigma | rollouts / learner | N | S | threads | rollouts | s / update | env-steps/s | "
                  "us / rollout-step | others cores |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        lines += [f"| {r['K']} | {r['sigma']} | {r['rollouts_per_learner']} | {r['N']} | {r['S']} | {r['nthread']} | "
                  f"{r['rollouts']} | {r['seconds']:.3f} | {_k(r['physics_steps_per_s'])} | "
                  f"{r['us_per_rollout_step']:.1f} | {r['others_cores']} |" for r in sc]
    return "\n".join(lines) + "\n"


def main(args: argparse.Namespace) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    meta = {"tag": args.tag, "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "cpu": cpu_model(), "cores": os.cpu_count(), "host": f"{platform.node()} {platform.machine()}",
            "load_before": " ".join(f"{v:.2f}" for v in os.getloadavg()), "versions": _versions(),
            "command": " ".join(["python -m benchmarks.bench_native"] + sys.argv[1:])}
    rec = Recorder(Path(args.out), args.tag, meta)
    skip = set(args.skip)
    first = First(sweep_config())
    meta["sweep"] = (f"S={first.sched.kappa_v.shape[0]} learners x {first.sched.kappa_v.shape[1]} rollouts x "
                     f"N={first.pcfg.n_steps} x {first.pcfg.n_substeps} substeps per update, "
                     f"{first.n_calls} updates incl. the final evaluation")
    trees = [t.split("=", 1) if "=" in t else (t, _tree_rev(t)) for t in args.cli_tree]
    runs = [(i + 1, tree, label) for i in range(args.cli_runs) for tree, label in trees] if "cli" not in skip else []
    for j in range(len(runs) + 1):  # loop and ceiling around every CLI run
        note = "" if not runs else f", before CLI run {j + 1}" if j < len(runs) else ", after the last CLI run"
        if "loop" not in skip:
            bench_loop(rec, first, args, note)
        if "ceiling" not in skip:
            bench_ceiling(rec, first, args, note)
        if j < len(runs):
            bench_cli(rec, first, runs[j][1], runs[j][2], runs[j][0])
    if "profile" not in skip:
        bench_profile(rec, first, args)
    if "scaling" not in skip:
        bench_scaling(rec, args)
    meta["load_after"] = " ".join(f"{v:.2f}" for v in os.getloadavg())
    rec.write()
    print((Path(args.out) / f"{args.tag}.md").read_text())
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_native", description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
