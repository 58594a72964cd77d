"""`saphari-jax bench`: throughput of the pushing task on every backend -> JSON + Markdown.

    saphari-jax bench --out benchmarks/results --tag cpu          # CPU defaults
    saphari-jax bench --tag gpu --batches 4096 32768 131072

Measured in one run, each against its baseline:
  (a) raw `mjx.step` replaying recorded controls (per-physics-step forces of the nominal
      CDMP rollout, from MuJoCo C), batch B            -- baseline of (b)
  (b) the full pushing step via the engine (`batched_rollout`: CDMP policy, impedance law
      at every substep, MJX physics, on-device costs)
  (c) a whole C-PI2 update (`make_update`), S learners vmapped (MJX), and the native
      update (`native.make_native_update`, S learners in one `mujoco.rollout` call)
  (d) MuJoCo C `mj_step` in a Python loop, impedance law in NumPy  -- baseline of the rest
  (e) `mujoco.rollout` with the impedance law inside MuJoCo (native model), controls
      precomputed, 1 and all threads; and the native backend's full rollout (+ JAX costs)
Units: env-steps/s = physics steps (`mj_step` / `mjx.step` calls) per second, summed over
the batch; control steps (10 ms) are physics steps / n_substeps and are listed as well.

Every flag is checked, and the folder too, before anything is built: `bench_<tag>.json`
and `.md` already in `--out` are replaced only with `--overwrite`. Rows are printed as JSON
lines while the run goes; both files are written at the end, under hidden temporary names
renamed into place, so a failed or interrupted run leaves no partial files.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import platform
import re
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from experiments import inputs, report
from saphari_jax import config

VARIANTS = {  # solver presets (PushingConfig overrides) measured side by side
    "default": {},
    "ls4": {"iterations": 4, "ls_iterations": 4},
    "fast": {"iterations": 2, "ls_iterations": 4},
    "iter1": {"iterations": 1, "ls_iterations": 4},
    "fast_pyramidal": {"iterations": 2, "ls_iterations": 4, "cone": "pyramidal"},
    "iter1_pyramidal": {"iterations": 1, "ls_iterations": 4, "cone": "pyramidal"},
    "fast_pyramidal_ls2": {"iterations": 2, "ls_iterations": 2, "cone": "pyramidal"},
    "cg_pyramidal": {"solver": "cg", "iterations": 4, "ls_iterations": 4, "cone": "pyramidal"},
    # the upright box (PushingConfig.box_joint): one foot contact with the table instead of four
    "upright": {"box_joint": "upright"},
    "upright_fast": {"box_joint": "upright", "iterations": 2, "ls_iterations": 4},
    "upright_fast_pyramidal_ls2": {"box_joint": "upright", "iterations": 2, "ls_iterations": 2, "cone": "pyramidal"},
    "upright_iter1": {"box_joint": "upright", "iterations": 1, "ls_iterations": 4},
}


SKIPS = ("raw", "full", "update", "mjx_update", "loop", "rollout", "native", "scaling", "accuracy", "arm",
         "arm_native", "arm_mjx")
MAX_BATCH = 2**22  # MJX batch sizes, K of the scaling table
MAX_NATIVE_BATCH = 2**16  # native batch sizes (rollouts in one mujoco.rollout call)
MAX_LEARNERS = 2**16  # S learners of (c)
MAX_REPEATS = 1000
MAX_SCALING_N = 10_000  # control steps: 100 s, PushingConfig's longest rollout
TAG = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="benchmarks/results", help="output folder (default: %(default)s)")
    p.add_argument("--tag", default=None, help="the files are named bench_TAG.json and bench_TAG.md (default: the "
                   "device kind, e.g. cpu or gpu); letters, digits, '_', '-' and '.'")
    p.add_argument("--overwrite", action="store_true",
                   help="replace bench_<tag>.json/.md of an earlier run in --out (without it they are refused)")
    p.add_argument("--precision", choices=["float32", "float64"], default=None,
                   help="number precision of the MJX physics (default: float32 on a GPU, float64 on a CPU)")
    p.add_argument("--batches", type=int, nargs="+", default=None, metavar="B",
                   help="how many rollouts MJX runs at once, one or more sizes to measure")
    p.add_argument("--native-batches", type=int, nargs="+", default=[1, 2, 8, 32], metavar="B",
                   help="the same for MuJoCo in C (default: 1 2 8 32)")
    p.add_argument("--variants", nargs="+", default=None, choices=sorted(VARIANTS), metavar="NAME",
                   help="solver settings to measure parts (a) and (b) with, one or more of "
                        + config.one_of(sorted(VARIANTS)) + " (default: default and fast, and "
                        "upright_fast_pyramidal_ls2 on a GPU)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds simulated per timed call of parts (a) and (b)")
    p.add_argument("--learners", type=int, nargs="+", default=None, metavar="S",
                   help="how many learners part (c) updates at once, one or more numbers")
    p.add_argument("--update-duration", type=float, default=10.0, metavar="S",
                   help="seconds simulated per rollout in part (c) (default: %(default)s)")
    p.add_argument("--update-variant", choices=sorted(VARIANTS), default=None, metavar="NAME",
                   help="solver settings of part (c), one of the --variants names (default: fast on a GPU, "
                        "default on a CPU)")
    p.add_argument("--update-k", type=int, default=10, metavar="K",
                   help="rollouts per update in part (c) (default: %(default)s)")
    p.add_argument("--update-reuse", type=int, default=5, metavar="N",
                   help="of those, how many the update reuses from the previous one (default: %(default)s)")
    p.add_argument("--scaling-k", type=int, nargs="+", default=None, metavar="K",
                   help="rollouts at once in the scaling table, one or more numbers")
    p.add_argument("--scaling-n", type=int, nargs="+", default=None, metavar="N",
                   help="control steps (10 ms each) per rollout in the scaling table, one or more numbers")
    p.add_argument("--arm-batches", type=int, nargs="*", default=None, metavar="B",
                   help="how many rollouts of the 7-joint arm MJX runs at once (default: none on a CPU, where "
                        "MJX runs it at about 100 steps/s, 4096 on a GPU); MuJoCo in C runs it at "
                        "--native-batches")
    p.add_argument("--repeats", type=int, default=2,
                   help="timed calls per figure, the best kept (default: %(default)s)")
    p.add_argument("--skip", nargs="*", default=[], choices=SKIPS, metavar="PART",
                   help="parts to leave out, any of " + config.one_of(SKIPS).replace(" or ", " and "))
    p.description = (
        "throughput of the pushing task on every backend -> JSON + Markdown. Measured in one run:\n"
        "  (a) MJX physics alone, replaying recorded controls\n"
        "  (b) the whole pushing step on MJX: policy, impedance controller, physics, costs\n"
        "  (c) whole C-PI2 updates of several learners at once, on MJX and on MuJoCo in C\n"
        "  (d) MuJoCo in C stepped from a Python loop: the baseline of the rest\n"
        "  (e) MuJoCo in C with the controller inside it, on 1 and on all CPU threads\n"
        "Speeds are physics steps per second, summed over the rollouts run at once.")
    p.epilog = ("examples:\n  saphari-jax bench --tag cpu\n      the CPU defaults, into "
                "benchmarks/results/bench_cpu.json and .md\n  saphari-jax bench --tag gpu --batches 4096 32768 "
                "131072\n      MJX at three batch sizes on a GPU\n  saphari-jax bench --tag quick --skip arm "
                "scaling accuracy --repeats 1\n      a shorter run\n")
    p.formatter_class = argparse.RawDescriptionHelpFormatter


# --------------------------------------------------------------------------- input checks

def _ints(f: inputs.Fields, name: str, hi: int, empty: bool = False) -> None:
    """Flag `name` is None (its default) or a list of distinct ints in [1, hi] (non-empty unless `empty`)."""
    v = getattr(f.obj, name)
    ok = v is None or (isinstance(v, list) and (empty or len(v) > 0) and len(set(v)) == len(v)
                       and all(inputs.is_int(x) and 1 <= x <= hi for x in v))
    f.check(name, ok, f"{'a' if empty else 'a non-empty'} list of distinct ints in [1, {hi}]")


def _distinct(f: inputs.Fields, name: str) -> None:
    v = getattr(f.obj, name)
    f.check(name, v is None or len(set(v)) == len(v), "distinct names")


def _duration(f: inputs.Fields, name: str) -> None:
    """Flag `name` is None or a rollout length in PushingConfig's range, at least one control period."""
    from saphari_jax.envs.pushing_config import PushingConfig

    v = getattr(f.obj, name)
    if v is None:
        return
    s, dt = config.settings(PushingConfig)["duration"], PushingConfig().dt
    f.check(name, s.ok(v) and round(v / dt) >= 1, f"{s.allowed()}, at least one control period ({dt:g} s)")


def check_args(args: argparse.Namespace) -> None:
    """Refuses (`InputError`, one line naming the flag) any flag out of range; nothing is built."""
    f = inputs.Fields(args, flags=True)
    f.check("out", isinstance(args.out, str) and args.out != "", "a folder name")
    f.check("tag", args.tag is None or bool(TAG.fullmatch(args.tag)),
            "a file-name stem of at most 64 letters, digits, '_', '-' and '.', not starting with '.' or '-'")
    _ints(f, "batches", MAX_BATCH)
    _ints(f, "native_batches", MAX_NATIVE_BATCH)
    _ints(f, "learners", MAX_LEARNERS)
    _ints(f, "scaling_k", MAX_BATCH)
    _ints(f, "scaling_n", MAX_SCALING_N)
    _ints(f, "arm_batches", MAX_BATCH, empty=True)
    _distinct(f, "variants")
    _distinct(f, "skip")
    if set(args.skip) >= set(SKIPS):
        f.refuse("skip", "at most all parts but one: with every part skipped there is nothing to measure",
                 value=args.skip)
    f.integer("repeats", 1, MAX_REPEATS)
    _duration(f, "duration")
    _duration(f, "update_duration")
    inputs.check_writable(args.out)
    _push_cfg(args.duration or 1.0).validate()
    try:  # the update's K and sigma: PushConfig's own rule, named as flags
        _push_cfg(args.update_duration, args.update_k, args.update_reuse).validate()
    except config.InputError as e:
        flag = {"total_rollouts": "--update-k", "n_rollouts": "--update-k", "n_reuse": "--update-reuse"}.get(e.field)
        if flag is None:
            raise
        raise config.InputError(flag + str(e)[len(e.field):], field=e.field) from None


def outputs(tag: str) -> list[str]:
    """The files a run of `tag` writes into its folder."""
    return [f"bench_{tag}.json", f"bench_{tag}.md"]


def check_folder(out: str, tag: str, overwrite: bool) -> None:
    """Refuses a folder holding this tag's files unless `overwrite` (they are replaced at the end, not now)."""
    inputs.guard_outputs(out, [] if overwrite else outputs(tag), overwrite=False)  # refuses; removes nothing
    for name in outputs(tag):
        path = os.path.join(out, name)
        if os.path.lexists(path) and not os.path.isfile(path):
            raise config.InputError(f"results folder {out!r}: {name} is not a file; it is left alone, choose "
                                    "another --out or --tag", field="out")


# --------------------------------------------------------------------------- helpers

def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _dev_mem():
    import jax

    try:
        s = jax.devices()[0].memory_stats() or {}
    except Exception:  # CPU devices may not report
        s = {}
    return {k: s[k] / 2**20 for k in ("bytes_in_use", "peak_bytes_in_use") if k in s}


def _best(fn, repeats):
    ts = []
    out = None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return min(ts), ts, out


def _strict(v):
    """`v` with every non-finite float as None (strict JSON: null, never NaN or Infinity)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _strict(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_strict(x) for x in v]
    return v


class Recorder:
    """Collects rows (each printed as a JSON line) and writes the JSON + Markdown once, at the end."""

    def __init__(self, out: Path, tag: str, meta: dict, overwrite: bool = False):
        self.out, self.tag, self.meta, self.overwrite, self.rows = out, tag, meta, overwrite, []
        self.skip, self.written = set(), []

    def add(self, **row):
        row["host_maxrss_mb"] = round(_rss_mb(), 1)
        row.update({f"dev_{k}_mb": round(v, 1) for k, v in _dev_mem().items()})
        row = _strict(row)
        self.rows.append(row)
        print(json.dumps(row, allow_nan=False), flush=True)

    def data(self) -> dict:
        return _strict({"meta": self.meta, "rows": self.rows})

    def write(self) -> list[Path]:
        """Writes bench_<tag>.json and .md under hidden temporary names, then renames them into place.

        Without `overwrite`, a file of the same name that appeared during the run is left alone
        (`InputError` naming it) and nothing is written.
        """
        data = self.data()
        texts = dict(zip(outputs(self.tag), (json.dumps(data, indent=1, allow_nan=False), markdown(data))))
        found = inputs.matching(str(self.out), texts)
        if found and not self.overwrite:
            raise config.InputError(f"results folder {str(self.out)!r}: {', '.join(found)} appeared during this "
                                    "run and is left alone; pass --overwrite to replace it or choose another --out",
                                    field="out")
        self.out.mkdir(parents=True, exist_ok=True)
        tmps = {name: self.out / f".{name}.{os.getpid()}.tmp" for name in texts}
        try:
            for name, text in texts.items():
                tmps[name].write_text(text)
            for name in texts:
                os.replace(tmps[name], self.out / name)
        finally:
            for t in tmps.values():
                if t.exists():
                    t.unlink()
        self.written = [self.out / name for name in texts]
        return self.written


def _fmt(v, nd=3):
    if v is None:
        return ""
    if isinstance(v, float):
        if abs(v) >= 1e6:
            return f"{v / 1e6:.2f} M"
        if abs(v) >= 1e3:
            return f"{v / 1e3:.1f} k"
        return f"{v:.{nd}g}"
    return str(v)


def markdown(data: dict) -> str:
    m = data["meta"]
    lines = [f"# saphari-jax bench: {m['tag']}", "",
             f"- date: {m['date']}", f"- device: {m['device']}", f"- host: {m['host']}",
             f"- load before / after: {m.get('load_before')} / {m.get('load_after', '')}",
             f"- versions: {m['versions']}", f"- precision (MJX): {m['precision']}",
             f"- command: `{m['command']}`", "",
             "env-steps/s = physics steps per second summed over the batch (dt_physics = "
             f"{m['physics_dt_s']} s, {m['n_substeps']} physics steps per 10 ms control step). "
             "Ratios: (b) against (a) at the same batch and variant; everything else against (d) "
             "measured in the same run; the arm's rows also against the floating pusher's (e+) or (b) "
             "row at the same batch (vs pusher).", ""]
    tp = [r for r in data["rows"] if r.get("kind") == "throughput"]
    if tp:
        lines += ["| part | what | variant | batch | env-steps/s | control steps/s | vs (a) | vs (d) | "
                  "vs pusher | compile s | host maxrss MB | dev peak MB |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in tp:
            lines.append("| " + " | ".join(_fmt(r.get(k)) for k in (
                "part", "what", "variant", "batch", "physics_steps_per_s", "control_steps_per_s",
                "ratio_vs_raw", "ratio_vs_loop", "ratio_vs_pusher", "compile_s", "host_maxrss_mb",
                "dev_peak_bytes_in_use_mb")) + " |")
        lines.append("")
    sc = [r for r in data["rows"] if r.get("kind") == "scaling"]
    if sc:
        lines += ["## Scaling: cost vs K x N (full pushing step, MJX)", "",
                  "Output bytes are what the rollouts return (per-step scalars); full-state bytes are "
                  "what K x N copies of `mjx.Data` would take if traces of full states were kept.", "",
                  "| K | N | K x N | s | s / (K N) us | env-steps/s | output MB | temp MB | full-state MB |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in sc:
            lines.append("| " + " | ".join(_fmt(r.get(k)) for k in (
                "K", "N", "KN", "seconds", "us_per_rollout_step", "physics_steps_per_s", "output_mb",
                "temp_mb", "full_state_mb")) + " |")
        lines.append("")
    ac = [r for r in data["rows"] if r.get("kind") == "accuracy"]
    if ac:
        lines += ["## Accuracy: nominal CDMP, 10 s, box pose at the end", "",
                  "Reference: MuJoCo C float64 with the default solver settings (the native backend).", "",
                  "| backend | variant | box travel m | box x2 m | box yaw deg | |d travel| mm | pusher x2 m |",
                  "|---|---|---|---|---|---|---|"]
        for r in ac:
            lines.append("| " + " | ".join(_fmt(r.get(k), 5) for k in (
                "backend", "variant", "box_travel_m", "box_x2_m", "box_yaw_deg", "travel_err_mm",
                "pusher_x2_m")) + " |")
        lines.append("")
    return "\n".join(lines)


def _load():
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return None


# --------------------------------------------------------------------------- setups

def _push_cfg(duration, k=10, reuse=5, physics=None):
    from experiments.pushing_task import PushConfig

    phys = {"duration": float(duration), **(physics or {})}
    # the demonstration moves from t = 0 so a short timed window already pushes the box
    return PushConfig(seeds=(0,), demo_t_start=0.0, demo_t_move=min(4.4, float(duration)),
                      n_rollouts=k, n_reuse=reuse, total_rollouts=k, physics=phys)


def _nominal(cfg):
    """Env, basis, cost, learner, learner state, theta, weights for one seed (S axis dropped)."""
    import jax

    from experiments.pushing_task import build

    env, basis, cost, learner, states, theta, w = build(cfg)
    one = lambda t: jax.tree.map(lambda a: a[0], t)  # noqa: E731
    return env, basis, cost, learner, one(states), one(theta), one(w)


def _batch_params(theta, b, key, xi=0.01):
    import jax
    import jax.numpy as jnp

    from saphari_jax.cdmp import CDMPParams

    tx = theta.theta_x[None, None] + xi * jax.random.normal(key, (b, 1) + theta.theta_x.shape,
                                                            theta.theta_x.dtype)
    tp = jnp.broadcast_to(theta.theta_p, (b, 1) + theta.theta_p.shape)
    return CDMPParams(tx, tp, jnp.full((b,), theta.kappa_v))


def _native_nominal(pcfg, basis, theta):
    """MuJoCo C rollout of the nominal CDMP: sim, states (N n, nstate), per-physics-step forces."""
    import jax
    import jax.numpy as jnp

    from saphari_jax.engine import native
    from saphari_jax.envs import pushing_native as native_pushing
    from saphari_jax.cdmp import cdmp_policy

    sim = native_pushing.NativePushing(pcfg, nthread=1)
    dt = jnp.asarray(0.0).dtype
    sched = native._schedule_fn(cdmp_policy(basis), pcfg.n_steps, sim.controls, jnp.asarray(sim.x0, dt), dt)
    p1 = jax.tree.map(lambda a: a[None], theta)
    s = sched(type(theta)(p1.theta_x, p1.theta_p, theta.kappa_v), jax.random.key(0))
    states = sim.simulate(np.asarray(s.ctrl)[None])[0][0]
    q = np.concatenate([sim.state0[None, sim.iq], states[:-1, sim.iq]])
    v = np.concatenate([sim.state0[None, sim.iv], states[:-1, sim.iv]])
    x = sim.x0 + q
    k = np.repeat(np.asarray(s.k, np.float64), sim.n_sub, 0)
    x_d = np.repeat(np.asarray(s.x_d, np.float64), sim.n_sub, 0)
    kv = np.repeat(np.asarray(s.kappa_v, np.float64), sim.n_sub, 0)
    forces = np.einsum("nij,nj->ni", k, x_d - x) - kv[:, None] * v + sim.gcomp
    return sim, s, states, forces


def _box_pose(m, qpos, c0):
    """Travel from c0 (m), x2 (m) and yaw (deg) of the box from one qpos (either box joint)."""
    from saphari_jax.envs import pushing

    c, yaw = pushing.box_pose(m, np.asarray(qpos, np.float64))
    return float(np.linalg.norm(c[:2] - c0[:2])), float(c[1]), float(np.degrees(yaw))


# --------------------------------------------------------------------------- parts

def bench_loop(rec, pcfg, basis, theta, duration, note=""):
    """(d) MuJoCo C in a Python loop, impedance law in NumPy at every physics step."""
    import mujoco

    from saphari_jax.envs import pushing

    m = pushing.mj_model(pcfg)
    d = mujoco.MjData(m)
    qadr, dadr = pushing.pusher_indices(m)
    x0 = m.body_pos[m.body("pusher").id].copy()
    h = np.asarray(basis.h)
    x_d = h @ np.asarray(theta.theta_x)
    k = np.einsum("ij,jab->iab", h, np.asarray(theta.theta_p))
    kv = float(theta.kappa_v)
    g = np.array([0.0, 0.0, pcfg.pusher_mass * -m.opt.gravity[2]])
    n = pcfg.n_steps

    def run():
        mujoco.mj_resetData(m, d)
        f_ext = np.zeros((n, 3))
        for i in range(n):
            xdi, ki = x_d[i], k[i]
            f = np.zeros(3)
            for _ in range(pcfg.n_substeps):
                x, v = x0 + d.qpos[qadr], d.qvel[dadr]
                d.qfrc_applied[dadr] = ki @ (xdi - x) - kv * v + g
                mujoco.mj_step(m, d)
                f += d.qfrc_constraint[dadr]
            f_ext[i] = f / pcfg.n_substeps
        return f_ext

    t, ts, _ = _best(run, 2)
    steps = n * pcfg.n_substeps
    rec.add(kind="throughput", part="d", what="mj_step Python loop + NumPy impedance" + note, variant="default",
            batch=1, seconds=t, times=ts, physics_steps_per_s=steps / t,
            control_steps_per_s=n / t, ratio_vs_loop=1.0, duration_s=duration)
    return steps / t


def bench_rollout(rec, pcfg, basis, theta, batches, loop_rate, repeats):
    """(e) mujoco.rollout with the impedance law inside MuJoCo, 1 and all threads."""
    from saphari_jax.envs import pushing_native as native_pushing

    _, s, _, _ = _native_nominal(pcfg, basis, theta)
    ctrl1 = np.asarray(s.ctrl, np.float64)
    ncpu = os.cpu_count() or 1
    for nthread in sorted({1, ncpu}):
        sim = native_pushing.NativePushing(pcfg, nthread=nthread)
        for b in batches:
            ctrl = np.broadcast_to(ctrl1, (b,) + ctrl1.shape).copy()
            sim.simulate(ctrl)  # warm the pool and buffers
            t, ts, _ = _best(lambda: sim.simulate(ctrl), repeats)
            steps = b * pcfg.n_steps * pcfg.n_substeps
            rec.add(kind="throughput", part="e", what=f"mujoco.rollout, {nthread} thread(s)", variant="default",
                    batch=b, nthread=nthread, seconds=t, times=ts, physics_steps_per_s=steps / t,
                    control_steps_per_s=steps / pcfg.n_substeps / t, ratio_vs_loop=steps / t / loop_rate)


def bench_native_full(rec, pcfg, basis, cost, theta, w, batches, loop_rate, repeats):
    """Native backend: JAX schedule -> mujoco.rollout (all threads) -> JAX costs."""
    import jax

    from saphari_jax.engine import native

    f = native.native_batched_rollout(pcfg, basis, cost)
    for b in batches:
        params = _batch_params(theta, b, jax.random.key(b))
        keys = jax.random.split(jax.random.key(0), b)
        t0 = time.perf_counter()
        jax.block_until_ready(f(params, w, keys))
        first = time.perf_counter() - t0
        t, ts, _ = _best(lambda: jax.block_until_ready(f(params, w, keys)), repeats)
        steps = b * pcfg.n_steps * pcfg.n_substeps
        rec.add(kind="throughput", part="e+", what=f"native backend rollout + JAX costs, {f.sim.nthread} threads",
                variant="default", batch=b, seconds=t, times=ts, compile_s=first - t,
                physics_steps_per_s=steps / t, control_steps_per_s=steps / pcfg.n_substeps / t,
                ratio_vs_loop=steps / t / loop_rate)


def raw_replay(mx, dadr):
    """jit(vmap) of raw `mjx.step` replaying per-substep forces (N, n_sub, 3) on the pusher dofs
    `dadr`: (batched data, forces) -> final qpos; the baseline of the full pushing step."""
    import jax

    from saphari_jax._mjx import mjx

    def raw_one(d, f):
        def ctrl_step(d, fi):
            def sub(d, fk):
                d = d.replace(qfrc_applied=d.qfrc_applied.at[dadr].set(fk))
                return mjx.step(mx, d), None

            return jax.lax.scan(sub, d, fi)[0], None

        return jax.lax.scan(ctrl_step, d, f)[0].qpos

    return jax.jit(jax.vmap(raw_one, in_axes=(0, None)))


def bench_mjx(rec, variant, pcfg, basis, cost, theta, w, forces, batches, loop_rate, repeats):
    """(a) raw mjx.step replaying `forces` and (b) the full pushing step, per batch."""
    import jax
    import jax.numpy as jnp
    from saphari_jax._mjx import mjx

    from saphari_jax.cdmp import cdmp_policy
    from saphari_jax.envs import pushing
    from saphari_jax.engine.rollout import batched_rollout

    env = pushing.make_env(pcfg)
    m = pushing.mj_model(pcfg)
    mx = mjx.put_model(m)
    d0 = mjx.make_data(mx)
    _, dadr = pushing.pusher_indices(m)
    dadr = jnp.asarray(dadr)
    dtype = d0.qpos.dtype
    f_all = jnp.asarray(forces, dtype).reshape(pcfg.n_steps, pcfg.n_substeps, 3)

    raw = raw_replay(mx, dadr)
    full = batched_rollout(env, cdmp_policy(basis), cost)
    steps_per = pcfg.n_steps * pcfg.n_substeps
    for b in batches:
        raw_rate = None
        if "raw" not in rec.skip:
            db = jax.tree.map(lambda a: jnp.broadcast_to(a, (b,) + a.shape), d0)
            t0 = time.perf_counter()
            comp = raw.lower(db, f_all).compile()
            c = time.perf_counter() - t0

            def go():
                dd = jax.tree.map(lambda a: jnp.array(jnp.broadcast_to(a, (b,) + a.shape), copy=True), d0)
                jax.block_until_ready(dd)
                t1 = time.perf_counter()
                jax.block_until_ready(comp(dd, f_all))
                return time.perf_counter() - t1

            go()
            ts = [go() for _ in range(repeats)]
            t = min(ts)
            raw_rate = b * steps_per / t
            rec.add(kind="throughput", part="a", what="raw mjx.step replaying recorded controls", variant=variant,
                    batch=b, seconds=t, times=ts, compile_s=c, physics_steps_per_s=raw_rate,
                    control_steps_per_s=raw_rate / pcfg.n_substeps, ratio_vs_loop=raw_rate / loop_rate,
                    config=dataclasses.asdict(pcfg))
        if "full" not in rec.skip:
            params = _batch_params(theta, b, jax.random.key(b))
            keys = jax.random.split(jax.random.key(0), b)
            t0 = time.perf_counter()
            comp = full.lower(params, w, keys).compile()
            c = time.perf_counter() - t0
            mem = comp.memory_analysis()
            jax.block_until_ready(comp(params, w, keys))
            t, ts, res = _best(lambda: jax.block_until_ready(comp(params, w, keys)), repeats)
            rate = b * steps_per / t
            rec.add(kind="throughput", part="b", what="full pushing step (engine, on-device costs)",
                    variant=variant, batch=b, seconds=t, times=ts, compile_s=c, physics_steps_per_s=rate,
                    control_steps_per_s=rate / pcfg.n_substeps,
                    ratio_vs_raw=rate / raw_rate if raw_rate else None, ratio_vs_loop=rate / loop_rate,
                    output_mb=getattr(mem, "output_size_in_bytes", 0) / 2**20,
                    temp_mb=getattr(mem, "temp_size_in_bytes", 0) / 2**20,
                    diverged=int(np.sum(np.asarray(res.diverged))), config=dataclasses.asdict(pcfg))


def _pusher_rate(rec, part, batch):
    """The floating pusher's rate of `part` at `batch` measured earlier in this run (or None)."""
    rates = [r["physics_steps_per_s"] for r in rec.rows
             if r.get("part") == part and r.get("batch") == batch and r.get("variant", "default") == "default"]
    return rates[0] if rates else None


def bench_arm(rec, precision, batches, native_batches, duration, loop_rate, repeats):
    """The 7-DoF arm next to the floating pusher: native backend (CPU threads) and MJX, per batch."""
    import jax

    from experiments.pushing_task import PushConfig
    from saphari_jax.cdmp import cdmp_policy
    from saphari_jax.engine.native import native_batched_rollout
    from saphari_jax.engine.rollout import batched_rollout

    for controller in ("actuators", "projected"):
        cfg = PushConfig(robot="arm", seeds=(0,), demo_t_start=0.0, demo_t_move=min(4.4, float(duration)),
                         total_rollouts=10, physics={"duration": float(duration), "precision": precision,
                                                     "controller": controller})
        env, basis, cost, learner, state, theta, w = _nominal(cfg)
        pcfg = cfg.physics_config()
        steps_per = pcfg.n_steps * pcfg.n_substeps
        runs = []
        if controller == "actuators" and "arm_native" not in rec.skip:
            runs += [("arm-native", b, native_batched_rollout(pcfg, basis, cost), "e+") for b in native_batches]
        if "arm_mjx" not in rec.skip and batches:
            full = batched_rollout(env, cdmp_policy(basis), cost)
            runs += [("arm-mjx", b, full, "b") for b in batches]
        for part, b, f, pusher_part in runs:
            params = _batch_params(theta, b, jax.random.key(b))
            keys = jax.random.split(jax.random.key(0), b)
            t0 = time.perf_counter()
            if part == "arm-mjx":
                f = f.lower(params, w, keys).compile()
            jax.block_until_ready(f(params, w, keys))
            first = time.perf_counter() - t0
            t, ts, res = _best(lambda: jax.block_until_ready(f(params, w, keys)), repeats)
            rate = b * steps_per / t
            ref = _pusher_rate(rec, pusher_part, b)
            what = ("7-DoF arm, native backend rollout + JAX costs" if part == "arm-native"
                    else "7-DoF arm, MJX full step (engine, on-device costs)")
            rec.add(kind="throughput", part=part, what=f"{what}, controller {controller}", variant=controller,
                    batch=b, seconds=t, times=ts, compile_s=first - t, physics_steps_per_s=rate,
                    control_steps_per_s=rate / pcfg.n_substeps, ratio_vs_loop=rate / loop_rate,
                    ratio_vs_pusher=rate / ref if ref else None,
                    diverged=int(np.sum(np.asarray(res.diverged))), duration_s=float(duration))


def bench_update(rec, args, precision, learners, loop_rate, physics, variant, native_too):
    """(c) whole C-PI2 updates: S learners vmapped (MJX) and the native update."""
    import jax

    from saphari_jax.envs import pushing
    from saphari_jax.engine.learn import make_update

    cfg = _push_cfg(args.update_duration, args.update_k, args.update_reuse,
                    {"precision": precision, **physics})
    env, basis, cost, learner, state, theta, w = _nominal(cfg)
    pcfg = cfg.physics_config()
    n_roll = learner.n_new + 1
    # the baseline again, next to the updates and over the same 10 s rollouts (load drifts)
    solver = ("iterations", "ls_iterations", "tolerance", "solver", "cone")
    base = dataclasses.replace(pcfg, **{k: getattr(pushing.PushingConfig(), k) for k in solver})
    loop_rate = bench_loop(rec, base, basis, theta, args.update_duration,
                           f", re-measured next to (c), {args.update_duration:g} s")
    for s in learners:
        states = jax.tree.map(lambda a: jax.numpy.broadcast_to(a, (s,) + a.shape), state)
        ws = jax.tree.map(lambda a: jax.numpy.broadcast_to(a, (s,) + a.shape), w)
        keys = jax.random.split(jax.random.key(1), s)
        steps = s * n_roll * pcfg.n_steps * pcfg.n_substeps
        if "mjx_update" not in rec.skip:
            upd = jax.jit(jax.vmap(make_update(learner, env, basis, cost)))
            t0 = time.perf_counter()
            comp = upd.lower(states, ws, keys).compile()
            c = time.perf_counter() - t0
            jax.block_until_ready(comp(states, ws, keys))
            t, ts, _ = _best(lambda: jax.block_until_ready(comp(states, ws, keys)), args.repeats)
            rec.add(kind="throughput", part="c", what=f"C-PI2 update, MJX, S={s} learners x {n_roll} rollouts x "
                    f"{cfg.physics['duration']:g} s", variant=variant, batch=s * n_roll, learners=s, seconds=t,
                    times=ts, compile_s=c, physics_steps_per_s=steps / t,
                    control_steps_per_s=steps / pcfg.n_substeps / t, ratio_vs_loop=steps / t / loop_rate)
        if native_too:
            from saphari_jax.engine.native import make_native_update

            nupd = make_native_update(learner, pcfg, basis, cost, batched=True)
            t0 = time.perf_counter()
            jax.block_until_ready(nupd(states, ws, keys))
            first = time.perf_counter() - t0
            t, ts, _ = _best(lambda: jax.block_until_ready(nupd(states, ws, keys)), args.repeats)
            rec.add(kind="throughput", part="c-native", what=f"C-PI2 update, native, S={s} learners x {n_roll} "
                    f"rollouts x {cfg.physics['duration']:g} s, {nupd.sim.nthread} threads", variant="default",
                    batch=s * n_roll, learners=s, seconds=t, times=ts, compile_s=first - t,
                    physics_steps_per_s=steps / t, control_steps_per_s=steps / pcfg.n_substeps / t,
                    ratio_vs_loop=steps / t / loop_rate)


def bench_scaling(rec, precision, ks, ns, physics, repeats):
    """Cost vs K x N of the full pushing step (MJX), with compiled memory figures."""
    import jax
    from saphari_jax._mjx import mjx

    from saphari_jax.cdmp import cdmp_policy
    from saphari_jax.envs import pushing
    from saphari_jax.engine.rollout import batched_rollout

    for n in ns:
        cfg = _push_cfg(n * 0.01, physics={"precision": precision, **physics})
        env, basis, cost, learner, state, theta, w = _nominal(cfg)
        pcfg = cfg.physics_config()
        d0 = mjx.make_data(mjx.put_model(pushing.mj_model(pcfg)))
        data_bytes = sum(a.nbytes for a in jax.tree.leaves(d0))
        full = batched_rollout(env, cdmp_policy(basis), cost)
        for k in ks:
            params = _batch_params(theta, k, jax.random.key(k))
            keys = jax.random.split(jax.random.key(0), k)
            comp = full.lower(params, w, keys).compile()
            mem = comp.memory_analysis()
            jax.block_until_ready(comp(params, w, keys))
            t, ts, _ = _best(lambda: jax.block_until_ready(comp(params, w, keys)), repeats)
            steps = k * n * pcfg.n_substeps
            rec.add(kind="scaling", K=k, N=n, KN=k * n, seconds=t, times=ts,
                    us_per_rollout_step=t / (k * n) * 1e6, physics_steps_per_s=steps / t,
                    output_mb=getattr(mem, "output_size_in_bytes", 0) / 2**20,
                    temp_mb=getattr(mem, "temp_size_in_bytes", 0) / 2**20,
                    full_state_mb=k * n * data_bytes / 2**20)


def bench_accuracy(rec, precision, variants):
    """Box pose after the nominal 10 s rollout: MJX per variant vs MuJoCo C float64."""
    import jax
    import jax.numpy as jnp

    from saphari_jax.cdmp import CDMPParams, cdmp_policy
    from saphari_jax.envs import pushing

    cfg = _push_cfg(10.0, physics={"precision": precision})
    env0, basis, cost, learner, state, theta, w = _nominal(cfg)
    ref = None
    for name in ["default"] + [v for v in variants if v != "default"]:
        pcfg = dataclasses.replace(cfg.physics_config(), **VARIANTS[name])
        sim, _, states, _ = _native_nominal(pcfg, basis, theta)
        nq = sim.model.nq
        if ref is None:
            c0 = pushing.box_pose(sim.model, sim.state0[1:1 + nq])[0]  # the free box's start
        travel, x2, yaw = _box_pose(sim.model, states[-1, 1:1 + nq], c0)
        ref = travel if ref is None else ref
        rec.add(kind="accuracy", backend="MuJoCo C float64", variant=name, box_travel_m=travel, box_x2_m=x2,
                box_yaw_deg=yaw, travel_err_mm=abs(travel - ref) * 1e3,
                pusher_x2_m=float(sim.x0[1] + states[-1, sim.iq[1]]))
        env = pushing.make_env(pcfg)
        pol = cdmp_policy(basis)
        params = CDMPParams(theta.theta_x[None], theta.theta_p[None], theta.kappa_v)

        @jax.jit
        def run(params):
            st = env.reset(jax.random.key(0))

            def body(carry, i):
                st, obs = carry
                a, _ = pol.act(params, (), i, obs)
                st = env.step(st, a)
                return (st, env.observe(st)), None

            (st, obs), _ = jax.lax.scan(body, (st, env.observe(st)), jnp.arange(env.n_steps))
            return st.data.qpos, obs.x

        qpos, x = jax.device_get(run(params))
        travel, x2, yaw = _box_pose(sim.model, qpos, c0)
        rec.add(kind="accuracy", backend=f"MJX {precision}", variant=name, box_travel_m=travel, box_x2_m=x2,
                box_yaw_deg=yaw, travel_err_mm=abs(travel - ref) * 1e3, pusher_x2_m=float(x[1]))


# --------------------------------------------------------------------------- main

@inputs.one_line_errors("bench")
def main(args: argparse.Namespace) -> int:
    """Checks every flag and the folder (exit 2 on a refusal), then measures and writes the files."""
    check_args(args)
    if args.tag is not None:
        check_folder(args.out, args.tag, args.overwrite)
    os.environ.setdefault("XLA_FLAGS", "--xla_gpu_triton_gemm_any=True")  # MJX's GPU advice
    import jax

    jax.config.update("jax_cpu_enable_async_dispatch", False)  # a first batched CPU compile once hung on a futex with async dispatch
    backend = jax.default_backend()
    tag = args.tag or backend
    check_folder(args.out, tag, args.overwrite)
    try:
        rec = run(args, backend, tag)
    except KeyboardInterrupt:
        print(f"saphari-jax bench: interrupted; nothing written to {args.out} (the rows measured so far are "
              "printed above)", file=sys.stderr)
        return 130
    print(markdown(rec.data()))
    print(f"Wrote {' and '.join(str(p) for p in rec.written)}")
    return 0


def run(args: argparse.Namespace, backend: str, tag: str) -> Recorder:
    """Measures every part not in `args.skip` and writes the files; returns the recorder."""
    import jax

    gpu = backend == "gpu"
    precision = args.precision or ("float32" if gpu else "float64")
    jax.config.update("jax_enable_x64", precision == "float64")
    batches = args.batches or ([4096, 32768, 131072] if gpu else [1, 16, 64])
    variants = args.variants or (["default", "fast", "upright_fast_pyramidal_ls2"] if gpu else ["default", "fast"])
    duration = args.duration or (2.0 if gpu else 1.0)
    learners = args.learners or ([1024] if gpu else [5])
    ks = args.scaling_k or ([4096, 16384] if gpu else [4, 16])
    ns = args.scaling_n or ([100, 400] if gpu else [50, 200])
    from saphari_jax.envs import pushing

    p0 = pushing.PushingConfig()
    meta = {"tag": tag, "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "device": str(jax.devices()[0].device_kind) + f" ({backend})",
            "host": f"{platform.node()} {platform.machine()}, {os.cpu_count()} CPU cores",
            "load_before": _load(), "versions": report.software(), "precision": precision,
            "physics_dt_s": p0.timestep, "n_substeps": p0.n_substeps,
            "command": " ".join([os.path.basename(sys.argv[0])] + sys.argv[1:]),
            "variants": {v: VARIANTS[v] for v in variants}, "xla_flags": os.environ.get("XLA_FLAGS")}
    try:
        meta["gpu"] = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total,driver_version",
                                      "--format=csv,noheader"], capture_output=True, text=True,
                                     timeout=20).stdout.strip() or None
    except Exception:
        meta["gpu"] = None
    rec = Recorder(Path(args.out), tag, meta, overwrite=args.overwrite)
    rec.skip = set(args.skip)

    cfg = _push_cfg(duration, physics={"precision": precision})
    env, basis, cost, learner, state, theta, w = _nominal(cfg)
    pcfg = cfg.physics_config()

    loop_rate = bench_loop(rec, pcfg, basis, theta, duration) if "loop" not in rec.skip else float("nan")
    if "rollout" not in rec.skip:
        bench_rollout(rec, pcfg, basis, theta, args.native_batches, loop_rate, args.repeats)
    if "native" not in rec.skip:
        bench_native_full(rec, pcfg, basis, cost, theta, w, args.native_batches, loop_rate, args.repeats)
    _, _, _, forces = _native_nominal(pcfg, basis, theta)
    if not ({"raw", "full"} <= rec.skip):
        for v in variants:
            pv = dataclasses.replace(pcfg, **VARIANTS[v])
            bench_mjx(rec, v, pv, basis, cost, theta, w, forces, batches, loop_rate, args.repeats)
    if "arm" not in rec.skip:
        arm_batches = args.arm_batches if args.arm_batches is not None else ([4096] if gpu else [])
        bench_arm(rec, precision, arm_batches, args.native_batches, duration, loop_rate, args.repeats)
    if "update" not in rec.skip:
        uv = args.update_variant or ("fast" if gpu else "default")
        bench_update(rec, args, precision, learners, loop_rate, VARIANTS[uv], uv, native_too=not gpu)
    if "accuracy" not in rec.skip:
        bench_accuracy(rec, precision, variants)
    if "scaling" not in rec.skip:
        bench_scaling(rec, precision, ks, ns, VARIANTS[variants[-1]], args.repeats)
    rec.meta["load_after"] = _load()
    rec.write()
    return rec


if __name__ == "__main__":
    from saphari_jax.cli import main as cli_main

    sys.exit(cli_main(["bench", *sys.argv[1:]]))
