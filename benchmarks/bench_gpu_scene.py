"""GPU throughput and accuracy of the default pushing scene: MJX, the engine, MuJoCo Warp.

    python -m benchmarks.bench_gpu_scene [--quick] [--parts mjx acc warp mjxwarp] [--variants ...]
    python -m benchmarks.bench_gpu_scene --combine a.json b.json --tag 20261215

On `PushingConfig()` (scene "edge") and its `box_joint="upright"` form, float32
(`jax_enable_x64` off, `precision="float32"`), per solver variant (`VARIANTS`):

  mjx      (a) raw `mjx.step` replaying recorded per-physics-step forces (the nominal CDMP's,
           from MuJoCo C) vs (b) the full pushing step through the engine
           (`rollout.batched_rollout`: CDMP policy, impedance law at every substep, MJX
           physics, on-device costs), as `benchmarks.bench.bench_mjx`, per batch;
           env-steps/s and the ratio (b)/(a).
  acc      the noise-free demonstration policy for 10 s in MJX float32 on the device, its
           final box position and yaw against MuJoCo C float64 (plain `mj_step` loop with
           the impedance law in NumPy, on this machine's CPU) of the same scene: (A) with the
           same solver settings, (B) with the default solver (4 / 8, elliptic) and (C) against
           the free box with the default solver.
  warp     MuJoCo Warp (`mujoco_warp`) on the native model (`saphari_jax.envs.pushing_native.native_model`: the
           impedance law inside MuJoCo actuators, so the controls are an open-loop schedule
           replayed per control step through one CUDA graph), same timestep and solver
           settings: env-steps/s per batch, and the same 10 s accuracy check against MuJoCo C
           float64 of the native model.
  mjxwarp  MJX with `impl="warp"` (`mjx.put_model(m, impl="warp")`): raw replay as (a), the
           full pushing step through the engine on an env built like `pushing.make_env`
           around the Warp model, and the 10 s accuracy check.

env-steps/s = physics steps (2 ms) per second summed over the batch. Timed calls: one
warm-up, then `--repeats` calls; the best is kept (all are recorded). Throughput rollouts
are `--duration` s long with the demonstration compressed into them as in `bench.py`
(`bench._push_cfg`: motion from 0 to min(4.4, duration) s). MJX programs are lowered and
compiled in a thread pool (XLA compiles without the GIL) before anything is timed.
Results: benchmarks/results/gpu_scene_<tag>.json and .md (tag: the date, YYYYMMDD).
"""

import argparse
import concurrent.futures
import dataclasses
import datetime
import json
import os
import platform
import subprocess
import sys
import time
import traceback
from pathlib import Path

import numpy as np

from experiments import report
from experiments.bench import _fmt

VARIANTS = {  # PushingConfig overrides; names as in benchmarks/bench.py where they exist there
    "default": {},  # 4 / 8, elliptic
    "ls4": {"iterations": 4, "ls_iterations": 4},
    "fast": {"iterations": 2, "ls_iterations": 4},
    "fast_pyramidal_ls2": {"iterations": 2, "ls_iterations": 2, "cone": "pyramidal"},
    "iter1": {"iterations": 1, "ls_iterations": 4},
    "upright": {"box_joint": "upright"},
    "upright_fast": {"box_joint": "upright", "iterations": 2, "ls_iterations": 4},
    "upright_fast_pyramidal_ls2": {"box_joint": "upright", "iterations": 2, "ls_iterations": 2, "cone": "pyramidal"},
    "upright_iter1": {"box_joint": "upright", "iterations": 1, "ls_iterations": 4},
    "upright_iter1_pyramidal_ls2": {"box_joint": "upright", "iterations": 1, "ls_iterations": 2, "cone": "pyramidal"},
}
GPU_VARIANTS = ["default", "fast", "fast_pyramidal_ls2", "upright", "upright_fast", "upright_fast_pyramidal_ls2",
                "upright_iter1"]
QUICK_VARIANTS = ["default", "upright_fast_pyramidal_ls2"]
SOLVER_KEYS = ("solver", "iterations", "ls_iterations", "tolerance", "cone")
GOAL_RATE = 2e7  # env-steps/s
GOAL_DIST_MM = 10.0
GOAL_YAW_DEG = 1.0
GOAL_RATIO = 0.9
NCONMAX = 24  # contacts per world for MuJoCo Warp (MuJoCo C peaks at 8 on the nominal push)
NJMAX = 64  # constraint rows per world (MuJoCo C peaks at 24)

T0 = time.perf_counter()


def log(*a):
    print(f"[{time.perf_counter() - T0:7.1f} s]", *a, flush=True)


# --------------------------------------------------------------------------- records

class Recorder:
    """Rows -> JSON + Markdown, rewritten after each row (a killed run keeps its rows)."""

    def __init__(self, out: Path, tag: str, meta: dict):
        self.out, self.tag, self.meta, self.rows = out, tag, meta, []
        out.mkdir(parents=True, exist_ok=True)

    def add(self, **row):
        row["t_run_s"] = round(time.perf_counter() - T0, 1)
        self.rows.append(row)
        print(json.dumps(row, default=str), flush=True)
        self.write()

    def write(self):
        data = {"meta": self.meta, "rows": self.rows}
        (self.out / f"gpu_scene_{self.tag}.json").write_text(json.dumps(data, indent=1, default=str))
        (self.out / f"gpu_scene_{self.tag}.md").write_text(markdown(data))


def _f(v, nd=3):
    """A table cell: `experiments.bench._fmt`, with yes / no for flags and inf / nan unscaled."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float) and not np.isfinite(v):
        return str(v)
    return _fmt(v, nd)


def _solver_str(ov: dict) -> str:
    it, ls = ov.get("iterations", 4), ov.get("ls_iterations", 8)
    return f"{ov.get('solver', 'newton')} {it}/{ls} {ov.get('cone', 'elliptic')}"


def markdown(data: dict) -> str:
    metas = data["meta"] if isinstance(data["meta"], list) else [data["meta"]]
    rows = data["rows"]
    m0 = metas[0]
    lines = [f"# Pushing scene on the GPU: MJX, the engine, MuJoCo Warp ({m0.get('tag')})", ""]
    for m in metas:
        lines += [f"- run `{m.get('command')}`: {m.get('date')}, device {m.get('device')} "
                  f"({m.get('gpu')}), host {m.get('host')}, versions {m.get('versions')}, "
                  f"precision {m.get('precision')}, throughput duration {m.get('duration_s')} s, "
                  f"repeats {m.get('repeats')}, XLA_FLAGS {m.get('xla_flags')!r}"]
    lines += ["", "env-steps/s = 2 ms physics steps per second summed over the batch. (a) raw `mjx.step` "
              "replaying recorded forces; (b) the full pushing step through the engine (policy, impedance, "
              "physics, on-device costs); Warp: `mujoco_warp.step` on the native model (impedance in MuJoCo "
              "actuators, open-loop controls), one CUDA graph per 10 ms control step; MJX-Warp: "
              "`mjx.put_model(impl=\"warp\")`. Accuracy: the noise-free demonstration for 10 s, final box "
              "centre distance and yaw difference against MuJoCo C float64: (A) same scene and solver "
              "settings, (B) same scene (box joint) with the default solver 4/8 elliptic, (C) the free box "
              "with the default solver.", ""]
    tp = [r for r in rows if r.get("kind") == "throughput"]
    if tp:
        lines += ["## Throughput", "",
                  "| engine | path | variant | solver | batch | env-steps/s | (b)/(a) | vs MJX (a) | compile s | "
                  "times s | note |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in tp:
            times = r.get("times")
            ts = " ".join(f"{t:.3g}" for t in times) if times else ""
            lines.append("| " + " | ".join([
                _f(r.get("engine")), _f(r.get("path")), _f(r.get("variant")), _f(r.get("solver")),
                _f(r.get("batch")), _f(r.get("env_steps_per_s")), _f(r.get("ratio_full_raw")),
                _f(r.get("ratio_vs_mjx_raw")), _f(r.get("compile_s")), ts, _f(r.get("note") or r.get("error"))])
                + " |")
        lines.append("")
    ac = [r for r in rows if r.get("kind") == "accuracy"]
    if ac:
        lines += ["## Accuracy after 10 s (noise-free demonstration)", "",
                  "| engine | variant | solver | box x1 m | box x2 m | yaw deg | travel m | (A) mm | (A) deg | "
                  "(B) mm | (B) deg | (C) mm | (C) deg | s | note |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in ac:
            c = r.get("box_centre_m") or [None, None, None]
            lines.append("| " + " | ".join([
                _f(r.get("engine")), _f(r.get("variant")), _f(r.get("solver")), _f(c[0], 5), _f(c[1], 5),
                _f(r.get("yaw_deg"), 3), _f(r.get("travel_m"), 4),
                _f(r.get("dist_same_mm"), 3), _f(r.get("dyaw_same_deg"), 3),
                _f(r.get("dist_default_mm"), 3), _f(r.get("dyaw_default_deg"), 3),
                _f(r.get("dist_free_mm"), 3), _f(r.get("dyaw_free_deg"), 3),
                _f(r.get("seconds"), 3), _f(r.get("note") or r.get("error"))]) + " |")
        lines.append("")
    summ = summary(rows)
    if summ:
        lines += ["## Summary: goals >= 2e7 env-steps/s (largest batch), box within 1 cm and 1 deg", "",
                  "| engine | variant | solver | batch | env-steps/s | (b)/(a) | (A) mm / deg | (B) mm / deg | "
                  "rate | (A) ok | (B) ok | all (A) | all (B) |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for s in summ:
            lines.append("| " + " | ".join([
                s["engine"], s["variant"], _f(s["solver"]), _f(s["batch"]), _f(s["rate"]), _f(s["ratio"]),
                f"{_f(s['dist_same_mm'], 3)} / {_f(s['dyaw_same_deg'], 3)}",
                f"{_f(s['dist_default_mm'], 3)} / {_f(s['dyaw_default_deg'], 3)}",
                _f(s["rate_ok"]), _f(s["acc_same_ok"]), _f(s["acc_default_ok"]), _f(s["all_same"]),
                _f(s["all_default"])]) + " |")
        lines.append("")
    errs = [r for r in rows if r.get("kind") == "error"]
    if errs:
        lines += ["## Errors and skips", ""] + [f"- {r.get('where')}: {r.get('error')}" for r in errs] + [""]
    return "\n".join(lines)


def summary(rows):
    """Per (engine, variant): the rate at the largest batch (full step for MJX) and the accuracy."""
    out = []
    tp = [r for r in rows if r.get("kind") == "throughput" and r.get("env_steps_per_s")]
    ac = {(r["engine"], r["variant"]): r for r in rows if r.get("kind") == "accuracy" and "dist_same_mm" in r}
    pairs = {}
    for r in tp:
        eng = r["engine"]
        if r["path"] == "raw" and eng in ("MJX", "MJX-Warp"):
            continue  # the summary takes the full step of MJX; Warp's only path is its step
        pairs.setdefault((eng, r["variant"]), []).append(r)
    for (eng, var), rs in pairs.items():
        r = max(rs, key=lambda x: (x["batch"], x["env_steps_per_s"]))
        a = ac.get((eng, var), {})
        rate_ok = r["env_steps_per_s"] >= GOAL_RATE

        def ok(key):
            d, y = a.get(f"dist_{key}_mm"), a.get(f"dyaw_{key}_deg")
            return None if d is None else bool(d <= GOAL_DIST_MM and abs(y) <= GOAL_YAW_DEG)

        out.append({"engine": eng, "variant": var, "solver": r.get("solver"), "batch": r["batch"],
                    "rate": r["env_steps_per_s"], "ratio": r.get("ratio_full_raw"),
                    "dist_same_mm": a.get("dist_same_mm"), "dyaw_same_deg": a.get("dyaw_same_deg"),
                    "dist_default_mm": a.get("dist_default_mm"), "dyaw_default_deg": a.get("dyaw_default_deg"),
                    "rate_ok": rate_ok, "acc_same_ok": ok("same"), "acc_default_ok": ok("default"),
                    "all_same": bool(rate_ok and ok("same")), "all_default": bool(rate_ok and ok("default"))})
    return out


def _gpu():
    try:
        return subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total,driver_version,clocks.max.sm",
                               "--format=csv,noheader"], capture_output=True, text=True, timeout=20).stdout.strip()
    except Exception:
        return None


def _scene_meta():
    """The scene this run measured (the tree may change between runs) and a hash of the env sources."""
    import hashlib

    from saphari_jax.envs import pushing

    c = pushing.PushingConfig()
    src = Path(pushing.__file__).parent
    h = hashlib.sha256()
    for f in sorted(src.glob("*.py")) + sorted((src / "assets").glob("*")):
        h.update(f.read_bytes())
    return {"scene": {"name": c.scene, **dataclasses.asdict(c.scene_spec), "box_z": c.box_z},
            "envs_sha256": h.hexdigest()[:16]}


# --------------------------------------------------------------------------- shared setup

def _setup(duration, precision):
    """(cfg, basis, cost, theta, w) of the demonstration for `duration` s (bench.py's convention)."""
    from benchmarks.bench import _nominal, _push_cfg

    cfg = _push_cfg(duration, physics={"precision": precision})
    env, basis, cost, learner, state, theta, w = _nominal(cfg)
    return cfg, basis, cost, theta, w


def _pcfg(cfg, variant):
    return dataclasses.replace(cfg.physics_config(), **VARIANTS[variant])


def _schedule(basis, theta, m, pcfg):
    """float64 NumPy: x_d (N, 3), K (N, 3, 3), kappa_v, x0 (3,), gcomp (3,) of the nominal CDMP."""
    h = np.asarray(basis.h, np.float64)
    x_d = h @ np.asarray(theta.theta_x, np.float64)
    k = np.einsum("ij,jab->iab", h, np.asarray(theta.theta_p, np.float64))
    x0 = np.array(m.body_pos[m.body("pusher").id], np.float64)
    g = np.array([0.0, 0.0, pcfg.pusher_mass * -m.opt.gravity[2]])
    return x_d, k, float(theta.kappa_v), x0, g


def _native_ctrl(x_d, k, kv, x0, g):
    """(N, 12) controls of `saphari_jax.envs.pushing_native.native_model` per control step (float64)."""
    from saphari_jax.envs._stiffness import stiffness_controls

    rows = []
    for i in range(x_d.shape[0]):
        ff = k[i] @ (x_d[i] - x0) + g
        rows.append(np.concatenate([ff, np.full(3, -kv), stiffness_controls(k[i], xp=np)]))
    return np.asarray(rows)


def c_loop(pcfg, basis, theta, record_forces=False):
    """MuJoCo C float64, impedance in NumPy at every physics step (the MJX env's model).

    Returns (model, final qpos, per-physics-step forces (N n_sub, 3) or None, max ncon, max nefc).
    """
    import mujoco

    from saphari_jax.envs import pushing

    m = pushing.mj_model(pcfg)
    d = mujoco.MjData(m)
    qadr, dadr = pushing.pusher_indices(m)
    x_d, k, kv, x0, g = _schedule(basis, theta, m, pcfg)
    forces = [] if record_forces else None
    nc = ne = 0
    for i in range(pcfg.n_steps):
        for _ in range(pcfg.n_substeps):
            f = k[i] @ (x_d[i] - (x0 + d.qpos[qadr])) - kv * d.qvel[dadr] + g
            d.qfrc_applied[dadr] = f
            if record_forces:
                forces.append(f.copy())
            mujoco.mj_step(m, d)
            nc, ne = max(nc, d.ncon), max(ne, d.nefc)
    return m, d.qpos.copy(), (np.asarray(forces) if record_forces else None), nc, ne


def c_native(pcfg, basis, theta):
    """MuJoCo C float64 on the native model (actuators), controls held per control step."""
    import mujoco

    from saphari_jax.envs import pushing_native as native_pushing

    m = native_pushing.native_model(pcfg)
    d = mujoco.MjData(m)
    ctrl = _native_ctrl(*_schedule(basis, theta, m, pcfg))
    for i in range(pcfg.n_steps):
        d.ctrl[:] = ctrl[i]
        for _ in range(pcfg.n_substeps):
            mujoco.mj_step(m, d)
    return m, d.qpos.copy()


def _pose(m, qpos):
    from saphari_jax.envs import pushing

    c, yaw = pushing.box_pose(m, np.asarray(qpos, np.float64))
    return np.asarray(c, np.float64), float(np.degrees(yaw))


def _dyaw(a, b):
    return float((a - b + 180.0) % 360.0 - 180.0)


class Refs:
    """MuJoCo C float64 references of the 10 s demonstration: per variant (A), per box joint (B), free (C)."""

    def __init__(self, rec, cfg10, basis10, theta10, variants, native_too):
        self.cfg, self.basis, self.theta = cfg10, basis10, theta10
        self.same, self.default, self.native = {}, {}, {}
        self.c0 = None
        for joint in ("free", "upright"):
            if joint == "free" or any(VARIANTS[v].get("box_joint") == "upright" for v in variants):
                p = dataclasses.replace(cfg10.physics_config(), box_joint=joint)
                t = time.perf_counter()
                m, q, _, nc, ne = c_loop(p, basis10, theta10)
                c, yaw = _pose(m, q)
                if self.c0 is None:
                    self.c0 = _pose(m, m.qpos0)[0]
                self.default[joint] = (c, yaw)
                rec.add(kind="reference", engine="MuJoCo C float64", variant=f"{joint} default", box_joint=joint,
                        solver=_solver_str({}), box_centre_m=c.tolist(), yaw_deg=yaw, max_ncon=nc, max_nefc=ne,
                        seconds=time.perf_counter() - t)
                # the default solver against a converged one (how far 4 / 8 is from the solution itself)
                pc = dataclasses.replace(p, iterations=100, ls_iterations=50, tolerance=1e-12)
                m2, q2, _, _, _ = c_loop(pc, basis10, theta10)
                c2, y2 = _pose(m2, q2)
                rec.add(kind="reference", engine="MuJoCo C float64", variant=f"{joint} converged 100/50 tol 1e-12",
                        box_joint=joint, box_centre_m=c2.tolist(), yaw_deg=y2,
                        dist_vs_default_mm=float(np.linalg.norm(c2 - c) * 1e3), dyaw_vs_default_deg=_dyaw(y2, yaw))
        for v in variants:
            p = _pcfg(cfg10, v)
            m, q, _, nc, ne = c_loop(p, basis10, theta10)
            self.same[v] = _pose(m, q)
            row = self.compare(v, q, m)
            rec.add(kind="reference", engine="MuJoCo C float64", variant=v, solver=_solver_str(VARIANTS[v]),
                    max_ncon=nc, max_nefc=ne, **{k: row[k] for k in row if k != "dist_same_mm" and k != "dyaw_same_deg"})
            if native_too:
                mn, qn = c_native(p, basis10, theta10)
                self.native[v] = _pose(mn, qn)
                cn, yn = self.native[v]
                rec.add(kind="reference", engine="MuJoCo C float64, native model (actuators)", variant=v,
                        box_centre_m=cn.tolist(), yaw_deg=yn,
                        dist_vs_loop_mm=float(np.linalg.norm(cn - self.same[v][0]) * 1e3),
                        dyaw_vs_loop_deg=_dyaw(yn, self.same[v][1]))

    def compare(self, v, qpos, m, native=False):
        c, yaw = _pose(m, qpos)
        joint = VARIANTS[v].get("box_joint", "free")
        cs, ys = (self.native if native and v in self.native else self.same)[v]
        cd, yd = self.default[joint]
        cf, yf = self.default["free"]
        return {"box_centre_m": c.tolist(), "yaw_deg": yaw,
                "travel_m": float(np.linalg.norm((c - self.c0)[:2])),
                "dist_same_mm": float(np.linalg.norm(c - cs) * 1e3), "dyaw_same_deg": _dyaw(yaw, ys),
                "dist_default_mm": float(np.linalg.norm(c - cd) * 1e3), "dyaw_default_deg": _dyaw(yaw, yd),
                "dist_free_mm": float(np.linalg.norm(c - cf) * 1e3), "dyaw_free_deg": _dyaw(yaw, yf)}


def _timed(fn, repeats):
    """One warm-up call, then `repeats` timed calls of fn() (which blocks); (best, all)."""
    fn()
    ts = []
    for _ in range(max(1, repeats)):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts), ts


class Budget:
    def __init__(self, seconds):
        self.seconds = seconds

    def left(self):
        return self.seconds - (time.perf_counter() - T0)

    def ok(self, rec, where, need=0.0):
        if self.left() < need:
            rec.add(kind="error", where=where, error=f"skipped: run budget ({self.seconds:g} s) spent")
            return False
        return True


# --------------------------------------------------------------------------- MJX programs

def _warp_data(m, b, nconmax=NCONMAX, njmax=NJMAX):
    """Batched MJX data of the Warp implementation (contacts pooled over the batch)."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    init = jax.jit(jax.vmap(lambda _: mjx.make_data(m, impl="warp", naconmax=b * nconmax, njmax=njmax)))
    return init(jnp.arange(b))


def make_env_impl(pcfg, impl, batch=1):
    """A `rollout.Env` as `pushing.make_env(pcfg)` builds it, around an MJX model of `impl`.

    impl "jax" returns `pushing.make_env` itself; "warp" rebuilds its step on `mjx.put_model(m,
    impl="warp")` with data from `make_data(impl="warp")` sized for `batch` worlds.
    """
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from saphari_jax.envs import pushing
    from saphari_jax.engine.rollout import Env, Obs

    if impl == "jax":
        return pushing.make_env(pcfg)
    m = pushing.mj_model(pcfg)
    qadr, dadr = (jnp.asarray(a) for a in pushing.pusher_indices(m))
    x0 = jnp.asarray(m.body_pos[m.body("pusher").id], jnp.float32)
    gcomp = jnp.asarray([0.0, 0.0, pcfg.pusher_mass * -m.opt.gravity[2]], jnp.float32)
    mx = mjx.put_model(m, impl="warp")
    data0 = mjx.make_data(m, impl="warp", naconmax=batch * NCONMAX, njmax=NJMAX)
    state0 = pushing.PushState(data=data0, f_ext=jnp.zeros(3, jnp.float32))
    b_idx, b_off = (jnp.asarray(a) for a in pushing.box_centre_map(m))
    n_sub = pcfg.n_substeps

    def observe(state):
        d = state.data
        return Obs(x=x0 + d.qpos[qadr], xd=d.qvel[dadr], xdd=jnp.zeros(3, jnp.float32), f_ext=state.f_ext,
                   x_obj=b_off.astype(jnp.float32) + d.qpos[b_idx])

    def step(state, action):
        x_d, k = jnp.asarray(action.x_d, jnp.float32), jnp.asarray(action.k, jnp.float32)
        kv = jnp.asarray(action.kappa_v, jnp.float32)

        def substep(carry, _):
            d, f_sum = carry
            force = k @ (x_d - (x0 + d.qpos[qadr])) - kv * d.qvel[dadr] + gcomp
            d = d.replace(qfrc_applied=d.qfrc_applied.at[dadr].set(force))
            d = mjx.step(mx, d)
            return (d, f_sum + d.qfrc_constraint[dadr]), None

        (d, f_sum), _ = jax.lax.scan(substep, (state.data, jnp.zeros(3, jnp.float32)), None, length=n_sub)
        return pushing.PushState(data=d, f_ext=f_sum / n_sub)

    return Env(name="pushing-mjx-warp", m=3, dt=pcfg.dt, n_steps=pcfg.n_steps, reset=lambda key: state0,
               observe=observe, step=step, bound=pcfg.bound)


def raw_job(pcfg, forces, b, impl):
    """-> () -> (timed fn, compile s): raw `mjx.step` replaying `forces` (N n_sub, 3), batch b."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from saphari_jax.envs import pushing

    def build():
        m = pushing.mj_model(pcfg)
        _, dadr = pushing.pusher_indices(m)
        dadr = jnp.asarray(dadr)
        mx = mjx.put_model(m, impl=impl)
        if impl == "warp":
            db = _warp_data(m, b)
        else:
            d0 = mjx.make_data(mx)
            db = jax.tree.map(lambda a: jnp.array(jnp.broadcast_to(a, (b,) + a.shape)), d0)
        dtype = db.qpos.dtype
        f_all = jnp.asarray(forces, dtype).reshape(pcfg.n_steps, pcfg.n_substeps, 3)

        from benchmarks.bench import raw_replay

        raw = raw_replay(mx, dadr)
        t = time.perf_counter()
        comp = raw.lower(db, f_all).compile()
        c = time.perf_counter() - t
        return (lambda: jax.block_until_ready(comp(db, f_all))), c

    return build


def full_job(pcfg, basis, cost, theta, w, b, impl):
    """-> () -> (timed fn, compile s): the full pushing step through the engine, batch b."""
    import jax

    from benchmarks.bench import _batch_params
    from saphari_jax.cdmp import cdmp_policy
    from saphari_jax.engine.rollout import batched_rollout

    def build():
        env = make_env_impl(pcfg, impl, b)
        full = batched_rollout(env, cdmp_policy(basis), cost)
        params = _batch_params(theta, b, jax.random.key(b))
        keys = jax.random.split(jax.random.key(0), b)
        t = time.perf_counter()
        comp = full.lower(params, w, keys).compile()
        c = time.perf_counter() - t

        def go():
            res = comp(params, w, keys)
            jax.block_until_ready(res)
            go.diverged = int(np.sum(np.asarray(res.diverged)))

        go.diverged = None
        return go, c

    return build


def acc_job(pcfg, basis, theta, impl):
    """-> () -> (fn returning final qpos (nq,), compile s): the 10 s demonstration, one world."""
    import jax
    import jax.numpy as jnp

    from saphari_jax.cdmp import CDMPParams, cdmp_policy

    def build():
        env = make_env_impl(pcfg, impl, 1)
        pol = cdmp_policy(basis)
        params = CDMPParams(theta.theta_x[None], theta.theta_p[None], theta.kappa_v)

        def run_one(params, _):  # as benchmarks.bench.bench_accuracy
            st = env.reset(jax.random.key(0))

            def body(carry, i):
                st, obs = carry
                a, _ = pol.act(params, (), i, obs)
                st = env.step(st, a)
                return (st, env.observe(st)), None

            (st, obs), _ = jax.lax.scan(body, (st, env.observe(st)), jnp.arange(env.n_steps))
            return st.data.qpos

        run = jax.jit(jax.vmap(run_one, in_axes=(None, 0)))
        t = time.perf_counter()
        comp = run.lower(params, jnp.arange(1)).compile()
        c = time.perf_counter() - t
        return (lambda: np.asarray(jax.device_get(comp(params, jnp.arange(1))))[0]), c

    return build


def compile_all(jobs, workers, rec):
    """Builds {key: (fn, compile_s) or exception} with a thread pool."""
    out = {}
    t = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, workers)) as ex:
        futs = {ex.submit(build): key for key, build in jobs.items()}
        for f in concurrent.futures.as_completed(futs):
            key = futs[f]
            try:
                out[key] = f.result()
            except Exception as e:  # noqa: BLE001 - recorded, the run goes on
                out[key] = e
                rec.add(kind="error", where=f"compile {key}", error=f"{type(e).__name__}: {e}",
                        trace=traceback.format_exc()[-3000:])
    log(f"compiled {len(jobs)} programs in {time.perf_counter() - t:.1f} s ({workers} threads)")
    return out


def run_mjx(rec, args, impl, variants, batches, budget, refs, setups):
    """Parts mjx / acc (impl "jax") or mjxwarp (impl "warp")."""
    engine = "MJX" if impl == "jax" else "MJX-Warp"
    cfg, basis, cost, theta, w = setups["tp"]
    cfg10, basis10, cost10, theta10, w10 = setups["acc"]
    jobs = {}
    do_tp = ("mjx" in args.parts) if impl == "jax" else True
    do_acc = ("acc" in args.parts) if impl == "jax" else True
    forces = {}
    for v in variants:
        pv = _pcfg(cfg, v)
        if do_tp:
            if pv.box_joint not in forces:  # the nominal's forces in MuJoCo C, per box joint
                forces[pv.box_joint] = c_loop(dataclasses.replace(cfg.physics_config(), box_joint=pv.box_joint),
                                              basis, theta, record_forces=True)[2]
            for b in batches:
                jobs[("raw", v, b)] = raw_job(pv, forces[pv.box_joint], b, impl)
                if impl == "jax" or args.warp_full:
                    jobs[("full", v, b)] = full_job(pv, basis, cost, theta, w, b, impl)
        if do_acc:
            jobs[("acc", v, 1)] = acc_job(_pcfg(cfg10, v), basis10, theta10, impl)
    if not jobs:
        return
    progs = compile_all(jobs, args.compile_threads, rec)
    steps_per = cfg.physics_config().n_steps * cfg.physics_config().n_substeps
    raw_rates = {}
    if do_acc:
        for v in variants:
            p = progs.get(("acc", v, 1))
            if not isinstance(p, tuple) or not budget.ok(rec, f"{engine} accuracy {v}"):
                continue
            fn, c = p
            try:
                t = time.perf_counter()
                q = fn()
                s = time.perf_counter() - t
                from saphari_jax.envs import pushing

                m = pushing.mj_model(_pcfg(cfg10, v))
                rec.add(kind="accuracy", engine=engine, variant=v, solver=_solver_str(VARIANTS[v]),
                        box_joint=VARIANTS[v].get("box_joint", "free"), compile_s=c, seconds=s,
                        finite=bool(np.all(np.isfinite(q))), **refs.compare(v, q, m))
            except Exception as e:  # noqa: BLE001
                rec.add(kind="error", where=f"{engine} accuracy {v}", error=f"{type(e).__name__}: {e}")
    if do_tp:
        for v in variants:
            for b in batches:
                for path in ("raw", "full"):
                    p = progs.get((path, v, b))
                    if p is None:
                        continue
                    if not isinstance(p, tuple) or not budget.ok(rec, f"{engine} {path} {v} {b}"):
                        continue
                    fn, c = p
                    try:
                        t, ts = _timed(fn, args.repeats)
                    except Exception as e:  # noqa: BLE001
                        rec.add(kind="error", where=f"{engine} {path} {v} {b}", error=f"{type(e).__name__}: {e}")
                        continue
                    rate = b * steps_per / t
                    row = dict(kind="throughput", engine=engine, path=path, variant=v,
                               solver=_solver_str(VARIANTS[v]), box_joint=VARIANTS[v].get("box_joint", "free"),
                               batch=b, seconds=t, times=ts, compile_s=c, env_steps_per_s=rate,
                               duration_s=args.duration)
                    if path == "raw":
                        raw_rates[(v, b)] = rate
                        if impl == "warp":
                            mr = _mjx_raw_rate(rec, v, b)
                            row["ratio_vs_mjx_raw"] = rate / mr if mr else None
                    else:
                        rr = raw_rates.get((v, b))
                        row["ratio_full_raw"] = rate / rr if rr else None
                        row["diverged"] = getattr(fn, "diverged", None)
                    rec.add(**row)
                    progs[(path, v, b)] = None  # free the executable


def _mjx_raw_rate(rec, v, b):
    r = [x["env_steps_per_s"] for x in rec.rows if x.get("kind") == "throughput" and x.get("engine") == "MJX"
         and x.get("path") == "raw" and x.get("variant") == v and x.get("batch") == b]
    return r[0] if r else None


# --------------------------------------------------------------------------- MuJoCo Warp

def run_warp(rec, args, variants, batches, budget, refs, setups, on_gpu):
    """Part warp: `mujoco_warp.step` on the native model, open-loop controls per control step."""
    try:
        import warp as wp

        import mujoco_warp as mjw
    except Exception as e:  # noqa: BLE001
        rec.add(kind="error", where="warp import", error=f"{type(e).__name__}: {e}")
        return
    from saphari_jax.envs import pushing_native as native_pushing

    wp.config.quiet = True
    wp.init()
    device = "cuda:0" if on_gpu else "cpu"

    @wp.kernel
    def set_ctrl(sched: wp.array2d(dtype=wp.float32), counter: wp.array(dtype=wp.int32),
                 ctrl: wp.array2d(dtype=wp.float32)):
        wid, aid = wp.tid()
        ctrl[wid, aid] = sched[counter[0], aid]

    @wp.kernel
    def bump(counter: wp.array(dtype=wp.int32)):
        counter[0] = counter[0] + 1

    def simulator(mjm, sched, nworld, n_sub):
        """(mw, dw, run(n) -> None stepping n control steps from the reset state, first-call s)."""
        mw = mjw.put_model(mjm)
        dw = mjw.make_data(mjm, nworld=nworld, nconmax=NCONMAX, njmax=NJMAX)
        s = wp.array(np.asarray(sched, np.float32), dtype=wp.float32, device=device)
        counter = wp.zeros(1, dtype=wp.int32, device=device)

        def one_control_step():
            wp.launch(set_ctrl, dim=(nworld, mjm.nu), inputs=[s, counter], outputs=[dw.ctrl], device=device)
            for _ in range(n_sub):
                mjw.step(mw, dw)
            wp.launch(bump, dim=1, inputs=[counter], device=device)

        t = time.perf_counter()
        one_control_step()  # compiles and loads every kernel
        wp.synchronize_device(device)
        graph = None
        if on_gpu and not args.no_graph:
            with wp.ScopedCapture(device=device) as cap:
                one_control_step()
            graph = cap.graph
        first = time.perf_counter() - t

        def reset():
            mjw.reset_data(mw, dw)
            counter.zero_()
            wp.synchronize_device(device)

        def run(n):
            for _ in range(n):
                if graph is not None:
                    wp.capture_launch(graph)
                else:
                    one_control_step()
            wp.synchronize_device(device)

        return mw, dw, reset, run, first

    cfg, basis, cost, theta, w = setups["tp"]
    cfg10, basis10, cost10, theta10, w10 = setups["acc"]
    with wp.ScopedDevice(device):
        for v in variants:
            # accuracy: one world, 10 s
            if budget.ok(rec, f"Warp accuracy {v}", 30):
                try:
                    p = _pcfg(cfg10, v)
                    mjm = native_pushing.native_model(p)
                    sched = _native_ctrl(*_schedule(basis10, theta10, mjm, p))
                    mw, dw, reset, run, first = simulator(mjm, sched, 1, p.n_substeps)
                    reset()
                    q0 = dw.qpos.numpy()[0]
                    t = time.perf_counter()
                    run(p.n_steps)
                    s = time.perf_counter() - t
                    q = dw.qpos.numpy()[0]
                    rec.add(kind="accuracy", engine="MuJoCo Warp", variant=v, solver=_solver_str(VARIANTS[v]),
                            box_joint=p.box_joint, compile_s=first, seconds=s,
                            reset_ok=bool(np.allclose(q0, mjm.qpos0, atol=1e-6)),
                            finite=bool(np.all(np.isfinite(q))), **refs.compare(v, q, mjm, native=True))
                    del mw, dw
                except Exception as e:  # noqa: BLE001
                    rec.add(kind="error", where=f"Warp accuracy {v}", error=f"{type(e).__name__}: {e}",
                            trace=traceback.format_exc()[-3000:])
            # throughput per batch
            p = _pcfg(cfg, v)
            mjm = native_pushing.native_model(p)
            sched = _native_ctrl(*_schedule(basis, theta, mjm, p))
            for b in batches:
                if not budget.ok(rec, f"Warp step {v} {b}", 20):
                    continue
                try:
                    mw, dw, reset, run, first = simulator(mjm, sched, b, p.n_substeps)
                    ts = []
                    for _ in range(1 + args.repeats):
                        reset()
                        t = time.perf_counter()
                        run(p.n_steps)
                        ts.append(time.perf_counter() - t)
                    ts = ts[1:]
                    best = min(ts)
                    rate = b * p.n_steps * p.n_substeps / best
                    mr = _mjx_raw_rate(rec, v, b)
                    nan = int(np.sum(~np.all(np.isfinite(dw.qpos.numpy()), axis=1)))
                    rec.add(kind="throughput", engine="MuJoCo Warp", path="step (native model, CUDA graph)"
                            if on_gpu and not args.no_graph else "step (native model)", variant=v,
                            solver=_solver_str(VARIANTS[v]), box_joint=p.box_joint, batch=b, seconds=best,
                            times=ts, compile_s=first, env_steps_per_s=rate,
                            ratio_vs_mjx_raw=rate / mr if mr else None, nonfinite_worlds=nan,
                            duration_s=args.duration, nacon_last=int(dw.nacon.numpy()[0]),
                            nefc_max_last=int(np.max(dw.nefc.numpy())))
                    del mw, dw
                except Exception as e:  # noqa: BLE001
                    rec.add(kind="error", where=f"Warp step {v} {b}", error=f"{type(e).__name__}: {e}",
                            trace=traceback.format_exc()[-3000:])


# --------------------------------------------------------------------------- main

def combine(paths, out, tag):
    metas, rows = [], []
    for p in paths:
        d = json.loads(Path(p).read_text())
        metas += d["meta"] if isinstance(d["meta"], list) else [d["meta"]]
        rows += d["rows"]
    for m in metas:
        m["tag"] = tag
    data = {"meta": metas, "rows": rows}
    out.mkdir(parents=True, exist_ok=True)
    (out / f"gpu_scene_{tag}.json").write_text(json.dumps(data, indent=1, default=str))
    (out / f"gpu_scene_{tag}.md").write_text(markdown(data))
    print(markdown(data))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_gpu_scene", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="tiny CPU smoke test (small batches, short rollouts)")
    p.add_argument("--parts", nargs="+", default=["mjx", "acc", "warp", "mjxwarp"],
                   choices=["mjx", "acc", "warp", "mjxwarp"])
    p.add_argument("--variants", nargs="+", default=None, choices=sorted(VARIANTS))
    p.add_argument("--warp-variants", nargs="+", default=None, choices=sorted(VARIANTS),
                   help="variants of the warp / mjxwarp parts (default: --variants)")
    p.add_argument("--mjxwarp-variants", nargs="+", default=None, choices=sorted(VARIANTS),
                   help="variants of the mjxwarp part (default: --warp-variants)")
    p.add_argument("--mjxwarp-batches", type=int, nargs="+", default=None)
    p.add_argument("--batches", type=int, nargs="+", default=None)
    p.add_argument("--warp-batches", type=int, nargs="+", default=None)
    p.add_argument("--duration", type=float, default=None, help="s simulated per timed throughput call")
    p.add_argument("--acc-duration", type=float, default=None, help="s of the accuracy rollout (10)")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--compile-threads", type=int, default=None)
    p.add_argument("--budget-s", type=float, default=1e9, help="skip what starts after this many seconds")
    p.add_argument("--no-graph", action="store_true", help="Warp: launch kernels instead of CUDA graphs")
    p.add_argument("--no-warp-full", dest="warp_full", action="store_false",
                   help="mjxwarp: skip the full engine step")
    p.add_argument("--out", default="benchmarks/results")
    p.add_argument("--tag", default=None, help="gpu_scene_<tag>.json (default: today, YYYYMMDD)")
    p.add_argument("--combine", nargs="+", default=None, help="merge result JSONs into gpu_scene_<tag>")
    args = p.parse_args(argv)
    tag = args.tag or datetime.date.today().strftime("%Y%m%d")
    if args.combine:
        return combine(args.combine, Path(args.out), tag)

    os.environ.setdefault("XLA_FLAGS", "--xla_gpu_triton_gemm_any=True")  # as benchmarks/bench.py
    if {"warp", "mjxwarp"} & set(args.parts):  # leave GPU memory to Warp's own allocations
        os.environ.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.5")
    import jax

    jax.config.update("jax_enable_x64", False)  # float32 MJX
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    backend = jax.default_backend()
    on_gpu = backend == "gpu"
    quick = args.quick
    variants = args.variants or (QUICK_VARIANTS if quick else GPU_VARIANTS)
    wvariants = args.warp_variants or variants
    batches = args.batches or ([2] if quick else [32768, 131072])
    wbatches = args.warp_batches or batches
    args.duration = args.duration or (0.05 if quick else 1.0)
    acc_duration = args.acc_duration or (0.2 if quick else 10.0)
    args.compile_threads = args.compile_threads or min(8, os.cpu_count() or 1)
    meta = {"tag": tag, "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "device": f"{jax.devices()[0].device_kind} ({backend})", "gpu": _gpu(),
            "host": f"{platform.node()} {platform.machine()}, {os.cpu_count()} CPU cores",
            "versions": report.software(("mujoco-warp", "warp-lang")), "precision": "float32", "duration_s": args.duration,
            "acc_duration_s": acc_duration, "repeats": args.repeats, "parts": args.parts,
            "variants": {v: VARIANTS[v] for v in variants}, "warp_variants": wvariants, "batches": batches,
            "warp_batches": wbatches, "command": " ".join(["python -m benchmarks.bench_gpu_scene"] + sys.argv[1:]),
            "xla_flags": os.environ.get("XLA_FLAGS"), "quick": quick, "nconmax": NCONMAX, "njmax": NJMAX,
            **_scene_meta()}
    rec = Recorder(Path(args.out), tag, meta)
    budget = Budget(args.budget_s)
    log("device", meta["device"], meta["gpu"], meta["versions"])

    setups = {"tp": _setup(args.duration, "float32"), "acc": _setup(acc_duration, "float32")}
    need_refs = bool({"acc", "warp", "mjxwarp"} & set(args.parts))
    refs = None
    if need_refs:
        t = time.perf_counter()
        cfg10, basis10, _, theta10, _ = setups["acc"]
        allv = set(variants) | set(wvariants) | set(args.mjxwarp_variants or [])
        refs = Refs(rec, cfg10, basis10, theta10, sorted(allv, key=list(VARIANTS).index),
                    native_too="warp" in args.parts)
        log(f"MuJoCo C references: {time.perf_counter() - t:.1f} s")
    if {"mjx", "acc"} & set(args.parts):
        run_mjx(rec, args, "jax", variants, batches, budget, refs, setups)
    if "warp" in args.parts:
        run_warp(rec, args, wvariants, wbatches, budget, refs, setups, on_gpu)
    if "mjxwarp" in args.parts:
        try:
            from mujoco.mjx import warp as mjxw

            if not mjxw.WARP_INSTALLED:
                raise ImportError("warp-lang not importable")
            run_mjx(rec, args, "warp", args.mjxwarp_variants or wvariants, args.mjxwarp_batches or wbatches,
                    budget, refs, setups)
        except Exception as e:  # noqa: BLE001
            rec.add(kind="error", where="mjxwarp", error=f"{type(e).__name__}: {e}",
                    trace=traceback.format_exc()[-3000:])
    rec.meta["wall_s"] = round(time.perf_counter() - T0, 1)
    rec.write()
    print(markdown({"meta": rec.meta, "rows": rec.rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
