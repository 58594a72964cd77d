"""Throughput of the three engines on the pushing task, through the backends a run uses; fits `--backend auto`.

Each engine steps the same open-loop schedules (the noise-free initial policies of four
random seeds, tiled over the batch) through the code path a learning update takes:

* native: `NativePushing.simulate` + `observations` (MuJoCo C, `mujoco.rollout` over all
  CPU threads);
* warp: `WarpPushing.simulate` + `observations` (MuJoCo Warp, float32, one CUDA graph a
  control step; the default solver);
* mjx: the MJX env's whole rollout, `batched_rollout` (float32 with the GPU preset).

env-steps/s = physics steps summed over the batch, per second of the second call at that
batch (the first call, compile or graph capture included, is reported beside it). The
arm's native model is timed the same way in MuJoCo C and in MuJoCo Warp. `--accuracy`
runs the four policies for the full 10 s in MuJoCo Warp and in MuJoCo C float64 and
reports the box's final distance and yaw difference.

With `--fit` the throughput model of `saphari_jax.engine.choice` is fitted to the rows
(native: rate per thread at a batch of at least one rollout a thread; mjx and warp:
batch / rate = t0 + batch / r_max by least squares over the batches up to each engine's
fastest) and written to `saphari_jax/engine/throughput.json`.

    python -m benchmarks.bench_engines --out benchmarks/results/gpu [--fit] [--accuracy]
"""

import argparse
import dataclasses
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent
PACKAGE_MODEL = ROOT.parent / "saphari_jax" / "engine" / "throughput.json"


def schedules(physics: dict, batch: int, seeds=(0, 1, 2, 3), robot: str = "pusher"):
    """(cfg, basis, cost, sim-independent schedule function, theta (batch, ...), weights) for `batch` rollouts."""
    import jax

    from experiments import push

    t_start = min(push.PushConfig.demo_t_start, physics.get("duration", 10.0) / 4)
    cfg = push.PushConfig(seeds=tuple(seeds), physics=physics, ablation=False, robot=robot, demo_t_start=t_start,
                          backend="native" if robot == "arm" else "auto").validate()
    env, basis, cost, _, _, theta, w = push.build(cfg)
    idx = np.arange(batch) % len(seeds)
    return cfg, env, basis, cost, jax.tree.map(lambda a: a[idx], theta), jax.tree.map(lambda a: a[idx], w)


def controls_of(sim, basis, theta):
    """ctrl (B, N, nu) of the noise-free CDMPs `theta` for `sim` (as the native backend computes them)."""
    import jax
    import jax.numpy as jnp

    from saphari_jax.cdmp import CDMPParams, cdmp_policy
    from saphari_jax.engine import native

    dtype = jnp.result_type(float)
    one = native._schedule_fn(cdmp_policy(basis), sim.n_steps, sim.controls, jnp.asarray(sim.x0, dtype), dtype)
    params = CDMPParams(theta.theta_x[:, None], theta.theta_p[:, None], theta.kappa_v)
    keys = jax.random.split(jax.random.key(0), theta.kappa_v.shape[0])
    return jax.jit(jax.vmap(one))(params, keys).ctrl


def timed(f, reps: int = 1):
    t0 = time.perf_counter()
    for _ in range(reps):
        f()
    return (time.perf_counter() - t0) / reps


def bench_sim(engine: str, robot: str, physics: dict, batches, reps: int = 1, buffers=None) -> list[dict]:
    """Rows {engine, robot, batch, env_steps_per_s, first_call_s} for a native or Warp simulator.

    `buffers`: (nconmax, njmax) per world in place of the task's own (Warp only; the row's engine
    is then "warp (nconmax/njmax)")."""
    import jax

    from saphari_jax.engine.native import make_simulator

    rows = []
    cfg, _, basis, _, theta_all, _ = schedules(physics, max(batches), robot=robot)
    pcfg = cfg.physics_config()
    sim = _ArmInWarp(pcfg) if (engine, robot) == ("warp", "arm") else make_simulator(pcfg, None, engine)
    label = engine
    if buffers:
        sim.stepper.nconmax, sim.stepper.njmax = buffers
        label = f"warp ({buffers[0]}/{buffers[1]})"
    ctrl_all = controls_of(sim, basis, theta_all)
    for b in batches:
        ctrl = ctrl_all[:b] if engine == "warp" else np.asarray(ctrl_all[:b])

        def once():
            states, sens = sim.simulate(ctrl)
            if robot == "pusher":
                jax.block_until_ready(sim.observations(states, sens, _sched_stub(b, sim.n_steps, ctrl)))
            else:
                jax.block_until_ready(states)
        first = timed(once)
        dt = timed(once, reps)
        steps = b * sim.n_steps * pcfg.n_substeps
        rows.append({"engine": label, "robot": robot, "batch": b, "nconmax": getattr(getattr(sim, "stepper", None), "nconmax", None),
                     "njmax": getattr(getattr(sim, "stepper", None), "njmax", None), "env_steps_per_s": steps / dt,
                     "first_call_s": first, "call_s": dt, "threads": getattr(sim, "nthread", None)})
        print(_row_text(rows[-1]), flush=True)
    return rows


class _ArmInWarp:
    """The arm's native model (its impedance in MuJoCo's actuators) stepped by `WarpStepper`: throughput only."""

    def __init__(self, pcfg):
        from saphari_jax.engine.native import make_simulator
        from saphari_jax.engine.warp import WarpStepper

        self.native = make_simulator(pcfg, 1, "native")
        self.controls, self.x0, self.n_steps = self.native.controls, self.native.x0, self.native.n_steps
        self.nthread = 1
        self.stepper = WarpStepper(self.native.model, pcfg.n_substeps, nconmax=32, njmax=128)

    def simulate(self, ctrl):
        return self.stepper.records(self.stepper.run(ctrl)), None


def bench_warp_raw(physics: dict, batches) -> list[dict]:
    """Rows for bare `mujoco_warp.step` on the same model and batch: n_sub steps a CUDA graph, no controls
    copied and nothing recorded (the reference of the engine's full step)."""
    from saphari_jax.engine.native import make_simulator

    rows = []
    cfg, _, basis, _, theta_all, _ = schedules(physics, max(batches))
    pcfg = cfg.physics_config()
    sim = make_simulator(pcfg, None, "warp")
    st, wp, mjw = sim.stepper, sim.stepper.wp, sim.stepper.mjw
    ctrl_all = controls_of(sim, basis, theta_all)
    for b in batches:
        st.run(ctrl_all[:b])  # the batch's data, kernels compiled
        w = st._world(b, sim.n_steps)
        d = w["d"]
        with wp.ScopedDevice(st.device):
            wp.copy(d.ctrl, wp.from_jax(ctrl_all[:b, sim.n_steps // 2]) if st.device != "cpu" else
                    wp.array(np.asarray(ctrl_all[:b, sim.n_steps // 2]), dtype=wp.float32))
            mjw.reset_data(st.m, d)

            def steps():
                for _ in range(pcfg.n_substeps):
                    mjw.step(st.m, d)
            graph = None
            if wp.get_device(st.device).is_cuda:
                with wp.ScopedCapture() as cap:
                    steps()
                graph = cap.graph

            def once():
                for _ in range(sim.n_steps):
                    wp.capture_launch(graph) if graph is not None else steps()
                wp.synchronize_device()
            dt = timed(once)
        rows.append({"engine": "warp raw", "robot": "pusher", "batch": b,
                     "env_steps_per_s": b * sim.n_steps * pcfg.n_substeps / dt, "first_call_s": 0.0, "call_s": dt,
                     "threads": None})
        print(_row_text(rows[-1]), flush=True)
    return rows


def _sched_stub(b, n, ctrl):
    """The schedule fields `observations` reads (x_d, k, kappa_v): a hold at zero (only timed here)."""
    from saphari_jax.engine.native import Schedule
    import jax.numpy as jnp

    z = jnp.zeros((b, n, 3))
    return Schedule(z, jnp.zeros((b, n, 3, 3)), jnp.zeros((b, n)), ctrl, jnp.asarray(False), jnp.asarray(0.0))


def bench_mjx(physics: dict, batches) -> list[dict]:
    """Rows for the MJX env's whole batched rollout (the path `--backend mjx` takes)."""
    import jax

    from saphari_jax.cdmp import CDMPParams, cdmp_policy
    from saphari_jax.engine.rollout import batched_rollout

    rows = []
    for b in batches:
        cfg, env, basis, cost, theta, w = schedules(physics, b)
        params = CDMPParams(theta.theta_x[:, None], theta.theta_p[:, None], theta.kappa_v)
        f = batched_rollout(env, cdmp_policy(basis), cost)
        keys = jax.random.split(jax.random.key(0), b)
        w0 = jax.tree.map(lambda a: a[0], w)
        first = timed(lambda: jax.block_until_ready(f(params, w0, keys)))
        dt = timed(lambda: jax.block_until_ready(f(params, w0, keys)))
        steps = b * env.n_steps * cfg.physics_config().n_substeps
        rows.append({"engine": "mjx", "robot": "pusher", "batch": b, "env_steps_per_s": steps / dt,
                     "first_call_s": first, "call_s": dt, "threads": None})
        print(_row_text(rows[-1]), flush=True)
    return rows


def accuracy(seeds=(0, 1, 2, 3)) -> dict:
    """The box after 10 s of the four initial policies: MuJoCo Warp (float32) against MuJoCo C float64."""
    from saphari_jax.engine.native import make_simulator
    from saphari_jax.envs.scene import box_centre_map

    out = {}
    cfg, _, basis, _, theta, _ = schedules({}, len(seeds), seeds)
    pcfg = cfg.physics_config()
    nat = make_simulator(pcfg, None, "native")
    ctrl = np.asarray(controls_of(nat, basis, theta))
    states, _ = nat.simulate(ctrl)
    m = nat.model
    idx, offset = box_centre_map(m)
    c_pos = offset + states[:, -1, 1 + idx]
    c_quat = states[:, -1, 1 + idx[-1] + 1:1 + idx[-1] + 5] if pcfg.box_joint == "free" else None
    w = make_simulator(dataclasses.replace(pcfg, precision="float32"), None, "warp")
    rec = w.stepper.records(w.stepper.run(ctrl))
    qpos = np.asarray(rec.qpos[:, -1], np.float64)
    w_pos = offset + qpos[:, idx]
    out["box_diff_m"] = [float(v) for v in np.linalg.norm(w_pos - c_pos, axis=-1)]
    if c_quat is not None:
        w_quat = qpos[:, idx[-1] + 1:idx[-1] + 5]
        dots = np.abs(np.sum(w_quat * c_quat, axis=-1)) / np.linalg.norm(w_quat, axis=-1)
        out["box_angle_diff_deg"] = [float(v) for v in np.degrees(2 * np.arccos(np.clip(dots, -1, 1)))]
    out["box_travel_m"] = [float(v) for v in np.linalg.norm(c_pos - (offset + m.qpos0[idx]), axis=-1)]
    return out


def fit(rows: list[dict], device: str) -> dict:
    """The `saphari_jax.engine.choice` model from the pusher's rows."""
    model = {"device": device}
    nat = [r for r in rows if r["engine"] == "native" and r["robot"] == "pusher" and r["batch"] >= r["threads"]]
    if nat:
        model["native"] = {"r_thread": max(r["env_steps_per_s"] / r["threads"] for r in nat)}
    for name in ("mjx", "warp"):
        rs = sorted((r for r in rows if r["engine"] == name and r["robot"] == "pusher"), key=lambda r: r["batch"])
        if len(rs) < 2:
            continue
        best = int(np.argmax([r["env_steps_per_s"] for r in rs]))
        rs = rs[:max(best + 1, 2)]
        b = np.array([r["batch"] for r in rs], float)
        y = b / np.array([r["env_steps_per_s"] for r in rs])
        slope, t0 = np.polyfit(b, y, 1)
        model[name] = {"t0_s": float(max(t0, 1e-9)), "r_max": float(1.0 / max(slope, 1e-15))}
    return model


def _row_text(r: dict) -> str:
    return (f"{r['engine']:>6} {r['robot']:>6} batch {r['batch']:>7}: {r['env_steps_per_s'] / 1e6:8.3f} M env-steps/s "
            f"(first call {r['first_call_s']:.1f} s, then {r['call_s']:.2f} s)")


def write_md(path: Path, res: dict) -> None:
    lines = [f"# Engine throughput on the pushing task ({res['device']})", "",
             f"- date: {res['date']}", f"- host: {res['host']}", f"- versions: {res['software']}",
             f"- rollouts: {res['duration_s']} s each; env-steps/s of the second call at each batch", "",
             "| engine | robot | batch | env-steps/s | first call s | call s |", "|---|---|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {r['engine']} | {r['robot']} | {r['batch']} | {r['env_steps_per_s'] / 1e6:.3f} M | "
                     f"{r['first_call_s']:.1f} | {r['call_s']:.2f} |")
    if res.get("accuracy"):
        a = res["accuracy"]
        lines += ["", "Box after 10 s, MuJoCo Warp float32 against MuJoCo C float64 (4 initial policies): "
                  f"largest distance {1e3 * max(a['box_diff_m']):.3f} mm"
                  + (f", largest angle {max(a['box_angle_diff_deg']):.4f} deg" if "box_angle_diff_deg" in a else "")
                  + f"; the box travelled {min(a['box_travel_m']):.3f}-{max(a['box_travel_m']):.3f} m."]
    if res.get("model"):
        lines += ["", f"Fitted model (`--backend auto`): `{json.dumps(res['model'])}`"]
    path.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="folder for engines.json and engines.md")
    p.add_argument("--duration", type=float, default=2.0, help="s per rollout for the throughput rows")
    p.add_argument("--native-batches", type=int, nargs="*", default=[1, 16, 64, 512])
    p.add_argument("--warp-batches", type=int, nargs="*", default=[16, 64, 512, 2048, 8192, 32768, 131072])
    p.add_argument("--mjx-batches", type=int, nargs="*", default=[512, 8192])
    p.add_argument("--arm-batches", type=int, nargs="*", default=[512, 8192])
    p.add_argument("--parts", nargs="+", choices=("native", "warp", "mjx", "arm"), default=["native", "warp", "mjx", "arm"],
                   help="engines to time (arm: the arm's native model, natively and in MuJoCo Warp)")
    p.add_argument("--buffer-batches", type=int, nargs="*", default=[],
                   help="also time Warp with MuJoCo Warp's default contact buffers (48 contacts, 64 rows a world) here")
    p.add_argument("--raw-batches", type=int, nargs="*", default=[],
                   help="also time bare mujoco_warp.step at these batches (the full step's reference)")
    p.add_argument("--merge", action="store_true", help="keep the rows of an earlier engines.json in --out")
    p.add_argument("--fit", action="store_true", help="write the fitted model to saphari_jax/engine/throughput.json")
    p.add_argument("--accuracy", action="store_true")
    p.add_argument("--fit-only", action="store_true", help="refit the model from --out's engines.json, time nothing")
    a = p.parse_args(argv)

    import jax

    from experiments.report import software

    phys = {"duration": a.duration}
    out = Path(a.out)
    if a.fit_only:
        res = json.loads((out / "engines.json").read_text())
        res["model"] = fit(res["rows"], res["device"])
        PACKAGE_MODEL.write_text(json.dumps(res["model"], indent=1) + "\n")
        (out / "engines.json").write_text(json.dumps(res, indent=1) + "\n")
        write_md(out / "engines.md", res)
        print(json.dumps(res["model"]))
        return 0
    old = json.loads((out / "engines.json").read_text()) if a.merge and (out / "engines.json").exists() else {}
    rows = list(old.get("rows", []))
    if "native" in a.parts and a.native_batches:
        rows += bench_sim("native", "pusher", phys, a.native_batches)
    if "warp" in a.parts and a.warp_batches:
        rows += bench_sim("warp", "pusher", {**phys, "precision": "float32"}, a.warp_batches)
    if "warp" in a.parts and a.raw_batches:
        rows += bench_warp_raw({**phys, "precision": "float32"}, a.raw_batches)
    if "warp" in a.parts and a.buffer_batches:
        rows += bench_sim("warp", "pusher", {**phys, "precision": "float32"}, a.buffer_batches, buffers=(48, 64))
    if "mjx" in a.parts and a.mjx_batches:
        from experiments.push import GPU_PRESET

        jax.config.update("jax_enable_x64", False)
        rows += bench_mjx({**phys, **GPU_PRESET}, a.mjx_batches)
    if "arm" in a.parts and a.arm_batches:
        arm = {**phys, "controller": "actuators"}
        rows += bench_sim("native", "arm", arm, [b for b in a.arm_batches if b <= 512])
        if "warp" in a.parts:
            rows += bench_sim("warp", "arm", arm, a.arm_batches)
    dev = jax.devices()[0]
    device = f"{dev.device_kind} ({jax.default_backend()}), {os.cpu_count()} CPU threads"
    res = {"date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "device": device,
           "host": f"{platform.machine()}, {os.cpu_count()} CPU threads", "software": software(("mujoco-warp", "warp-lang")),
           "duration_s": a.duration, "rows": rows}
    if old.get("accuracy"):
        res["accuracy"] = old["accuracy"]
    if a.accuracy:
        res["accuracy"] = accuracy()
        print("accuracy", res["accuracy"], flush=True)
    if a.fit:
        res["model"] = fit(rows, device)
        PACKAGE_MODEL.write_text(json.dumps(res["model"], indent=1) + "\n")
    out.mkdir(parents=True, exist_ok=True)
    (out / "engines.json").write_text(json.dumps(res, indent=1) + "\n")
    write_md(out / "engines.md", res)
    print(f"wrote {out / 'engines.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
