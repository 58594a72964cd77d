"""Measurements behind the pushing env's defaults (saphari_jax/envs/pushing.py).

    python benchmarks/probe_pushing.py scene            # native: mass/friction/damping sweep
    python benchmarks/probe_pushing.py compare float64  # MJX vs native MuJoCo, 10 s
    python benchmarks/probe_pushing.py compare float32
    python benchmarks/probe_pushing.py speed float64 [batches] [settings...]

Each run prints its numbers and appends a JSON line to benchmarks/results/probe_pushing.jsonl.
The fixed policy: x_d moves at 0.1 m/s from X_START along the line to X_GOAL and stops
there; K = 400 I N/m; kappa_v = config.kappa_v.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

PRECISION = sys.argv[2] if len(sys.argv) > 2 and sys.argv[1] != "scene" else "float64"

import jax  # noqa: E402

jax.config.update("jax_enable_x64", PRECISION == "float64")
jax.config.update("jax_cpu_enable_async_dispatch", False)
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402

from saphari_jax.envs import pushing  # noqa: E402
from saphari_jax.engine.rollout import Action  # noqa: E402

K_INIT = 400.0  # N/m
V_PUSH = 0.1  # m/s
OUT = Path(__file__).parent / "results" / "probe_pushing.jsonl"


def x_desired(t):
    u = pushing.X_GOAL - pushing.X_START
    length = np.linalg.norm(u)
    return pushing.X_START + u / length * np.minimum(V_PUSH * np.asarray(t), length)[..., None]


def native(config, n_steps):
    """Native MuJoCo float64 with the same controller in NumPy at the same rates."""
    m = pushing.mj_model(config)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    qa, da = pushing.pusher_indices(m)
    x0 = m.body_pos[m.body("pusher").id].copy()
    g = np.array([0.0, 0.0, config.pusher_mass * -m.opt.gravity[2]])
    xs, vs, box, fs = [], [], [], []
    xd_all = x_desired(np.arange(n_steps) * config.dt)
    for i in range(n_steps):
        f = np.zeros(3)
        for _ in range(config.n_substeps):
            x, v = x0 + d.qpos[qa], d.qvel[da]
            d.qfrc_applied[da] = K_INIT * (xd_all[i] - x) - config.kappa_v * v + g
            mujoco.mj_step(m, d)
            f += d.qfrc_constraint[da]
        xs.append(x0 + d.qpos[qa]); vs.append(d.qvel[da].copy()); box.append(d.qpos[:7].copy())
        fs.append(f / config.n_substeps)
    return dict(x=np.array(xs), xd=np.array(vs), box=np.array(box), f=np.array(fs))


def mjx_rollout_fn(config, n_steps):
    env = pushing.make_env(config)
    dtype = jnp.float64 if config.precision == "float64" else jnp.float32
    xd_all = jnp.asarray(x_desired(np.arange(n_steps) * config.dt), dtype)
    k = K_INIT * jnp.eye(3, dtype=dtype)
    kv = jnp.asarray(config.kappa_v, dtype)

    def one(key, scale):
        def body(s, x_d):
            o = env.observe(s)
            cmd = k @ (x_d - o.x) - kv * o.xd
            s = env.step(s, Action(x_d=x_d, k=k * scale, command=cmd, kappa_v=kv))
            o = env.observe(s)
            return s, (o.x, o.xd, s.data.qpos[:7], o.f_ext)

        _, (x, v, box, f) = jax.lax.scan(body, env.reset(key), xd_all)
        return x, v, box, f

    return jax.jit(jax.vmap(one))


def yaw_deg(q):
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.degrees(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def summary(r, dt):
    v = r["xd"][:, 1]
    fn = np.linalg.norm(r["f"], axis=1)
    return dict(
        box_dx2=float(r["box"][-1, 1] - r["box"][0, 1]),
        box_yaw_deg=float(np.abs(yaw_deg(r["box"][:, 3:7])).max()),
        v2_max=float(v.max()),
        v2_std_1_4s=float(v[int(1 / dt):int(4.4 / dt)].std()),
        stall_s=float((v[int(0.3 / dt):int(2 / dt)] < 0.05).sum() * dt),
        f_max=float(fn.max()),
        f_mean_1_4s=float(fn[int(1 / dt):int(4.4 / dt)].mean()),
        x_final=r["x"][-1].tolist(),
    )


def log(rec):
    OUT.parent.mkdir(exist_ok=True)
    with OUT.open("a") as fh:
        fh.write(json.dumps(rec) + "\n")
    print(json.dumps(rec))


def scene():
    base = pushing.PushingConfig()
    for mass, mu, kv in [(1, 0.5, 40), (2, 0.5, 40), (2, 0.8, 40), (3, 0.6, 40), (2, 0.8, 20), (4, 0.6, 30)]:
        c = dataclasses.replace(base, box_mass=float(mass), box_friction=mu, kappa_v=float(kv))
        log(dict(probe="scene", box_mass=mass, box_friction=mu, kappa_v=kv, **summary(native(c, c.n_steps), c.dt)))


def compare(precision, **overrides):
    c = dataclasses.replace(pushing.PushingConfig(), precision=precision, **overrides)
    n = c.n_steps
    ref = native(c, n)
    f = mjx_rollout_fn(c, n)
    t0 = time.perf_counter()
    x, v, box, fe = jax.block_until_ready(f(jax.random.split(jax.random.PRNGKey(0), 1), jnp.ones(1)))
    t_compile = time.perf_counter() - t0
    r = dict(x=np.asarray(x[0]), xd=np.asarray(v[0]), box=np.asarray(box[0]), f=np.asarray(fe[0]))
    out = dict(probe="compare", precision=precision, **overrides, compile_run_s=round(t_compile, 1))
    for tmax in (1.0, 3.0, 10.0):
        j = int(tmax / c.dt)
        out[f"pusher_err_{tmax:g}s"] = float(np.abs(r["x"][:j] - ref["x"][:j]).max())
        out[f"box_err_{tmax:g}s"] = float(np.abs(r["box"][:j, :3] - ref["box"][:j, :3]).max())
        out[f"f_err_max_{tmax:g}s"] = float(np.abs(r["f"][:j] - ref["f"][:j]).max())
        fs = lambda a: np.convolve(np.linalg.norm(a[:j], axis=1), np.ones(10) / 10, "valid")  # noqa: E731
        out[f"fnorm_100ms_err_{tmax:g}s"] = float(np.abs(fs(r["f"]) - fs(ref["f"])).max())
    out["mjx"] = summary(r, c.dt)
    out["native"] = summary(ref, c.dt)
    log(out)


def speed(precision, batches, settings):
    n = 300  # 3 s of pushing, contact from ~0.6 s
    for s in settings:
        solver, it, ls, cone = s.split(":")
        c = dataclasses.replace(
            pushing.PushingConfig(), precision=precision, solver=solver, iterations=int(it),
            ls_iterations=int(ls), cone=cone)
        f = mjx_rollout_fn(c, n)
        for b in batches:
            keys = jax.random.split(jax.random.PRNGKey(0), b)
            scale = jnp.ones(b)
            t0 = time.perf_counter()
            out = jax.block_until_ready(f(keys, scale))
            t_first = time.perf_counter() - t0
            t0 = time.perf_counter()
            out = jax.block_until_ready(f(keys, scale * 1.0001))
            t_run = time.perf_counter() - t0
            box = np.asarray(out[2])
            log(dict(probe="speed", precision=precision, setting=s, batch=b, compile_s=round(t_first - t_run, 1),
                     run_s=round(t_run, 3), control_steps_per_s=round(b * n / t_run),
                     physics_steps_per_s=round(b * n * c.n_substeps / t_run),
                     box_dx2_3s=float(box[0, -1, 1] - box[0, 0, 1]),
                     box_yaw_deg=float(np.abs(yaw_deg(box[0, :, 3:7])).max())))


if __name__ == "__main__":
    what = sys.argv[1]
    if what == "scene":
        scene()
    elif what == "compare":
        extra = dict(a.split("=") for a in sys.argv[3:])
        extra = {k: (int(v) if v.isdigit() else v) for k, v in extra.items()}
        compare(PRECISION, **extra)
    elif what == "speed":
        batches = [int(b) for b in (sys.argv[3] if len(sys.argv) > 3 else "1,16,64").split(",")]
        settings = sys.argv[4:] or ["newton:4:8:elliptic"]
        speed(PRECISION, batches, settings)
