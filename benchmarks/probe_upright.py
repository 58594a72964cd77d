"""Probe: the upright box (PushingConfig.box_joint="upright") against the free box, in MuJoCo C.

Runs the paper's demonstration policy and B perturbed CDMP policies (theta_x noise xi, as
C-PI2 explores) through the native backend: the free box with the default solver (the
reference) and the upright box with each solver preset of `--variants`. Reports the box's
final position and yaw differences (split by whether the free box tipped, tilt > 5 deg at
any time; "fallen": > 60 deg), the box x2 difference during the push (to 4.5 s), the mean
|f_ext| while pushing, and the mujoco.rollout throughput of each model (one call each,
float64, this machine's threads). The demonstration is the benchmarks' (`bench._push_cfg`:
motion from 0 to 4.4 s).

    python -m benchmarks.probe_upright [--batch 32] [--xi 0.01 0.03] [--out FILE.json]
"""

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np


def main(argv=None):
    import sys

    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--xi", type=float, nargs="+", default=[0.0, 0.01, 0.03])
    p.add_argument("--variants", nargs="+", default=["default"])
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)

    from benchmarks.bench import VARIANTS, _batch_params, _nominal, _push_cfg
    from saphari_jax.engine import native
    from saphari_jax.envs import pushing_native as native_pushing
    from saphari_jax.cdmp import cdmp_policy
    from saphari_jax.envs import pushing

    cfg = _push_cfg(10.0)
    _, basis, _, _, _, theta, _ = _nominal(cfg)
    rows = []
    finals, speed, tipped, traces = {}, {}, {}, {}
    for variant in ["default"] + [v for v in a.variants if v != "default"]:
        for joint in (("free", "upright") if variant == "default" else ("upright",)):
            pcfg = dataclasses.replace(cfg.physics_config(), **{**VARIANTS[variant], "box_joint": joint})
            sim = native_pushing.NativePushing(pcfg)
            sched = jax.jit(jax.vmap(native._schedule_fn(cdmp_policy(basis), pcfg.n_steps, sim.controls,
                                                         jnp.asarray(sim.x0), jnp.float64)))
            for xi in a.xi:
                b = 1 if xi == 0 else a.batch
                pr = _batch_params(theta, b, jax.random.key(7), xi)
                s = sched(pr, jax.random.split(jax.random.key(0), b))
                ctrl = np.asarray(s.ctrl)
                t0 = time.perf_counter()
                states, _ = sim.simulate(ctrl)
                dt = time.perf_counter() - t0
                m = sim.model
                poses = [pushing.box_pose(m, st[-1, 1:1 + m.nq]) for st in states]
                c0, _ = pushing.box_pose(m, sim.state0[1:1 + m.nq])
                finals[(joint, variant, xi)] = (np.array([c for c, _ in poses]), np.degrees([y for _, y in poses]), c0)
                speed[(joint, variant, xi)] = states.shape[0] * states.shape[1] / dt
                # box x2 per control step and mean |f_ext| while pushing (1.5-4.5 s)
                x2 = pushing.box_centres(m, states, pcfg.n_substeps)[..., 1]
                f = sim.trajectories(states, s.x_d, s.k, s.kappa_v)[2]
                push = slice(int(1.5 / pcfg.dt), int(4.5 / pcfg.dt))
                traces[(joint, variant, xi)] = (x2, np.linalg.norm(f[:, push], axis=-1).mean(axis=1))
                if joint == "free":  # tilt of the box's z axis from the quaternion's x, y parts
                    a0 = 1 + int(m.jnt_qposadr[m.joint("box").id])
                    q = states[:, :, a0 + 3:a0 + 7]
                    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (q[..., 1] ** 2 + q[..., 2] ** 2), -1, 1)))
                    tipped[xi] = tilt.max(axis=1)
        for xi in a.xi:
            (cf, yf, c0), (cp, yp, _) = finals[("free", "default", xi)], finals[("upright", variant, xi)]
            err = np.linalg.norm((cf - cp)[:, :2], axis=1)
            travel_f = np.linalg.norm((cf - c0)[:, :2], axis=1)
            travel_p = np.linalg.norm((cp - c0)[:, :2], axis=1)
            up = tipped[xi] <= 5.0  # rollouts whose free box never tilted more than 5 deg
            (x2f, ff), (x2u, fu) = traces[("free", "default", xi)], traces[("upright", variant, xi)]
            end = int(round(4.5 / cfg.physics_config().dt))  # the demonstrated motion ends at 4.4 s
            row = dict(variant=variant, xi=xi, batch=len(err), free_boxes_tipped=int(np.sum(~up)),
                       free_boxes_fallen=int(np.sum(tipped[xi] > 60.0)),
                       box_x2_diff_mm_max_to_4p5s=1e3 * float(np.abs(x2f[:, :end] - x2u[:, :end]).max()),
                       f_ext_push_mean_free_n=float(ff.mean()), f_ext_push_mean_upright_n=float(fu.mean()),
                       box_err_mm_median_untipped=1e3 * float(np.median(err[up])) if up.any() else None,
                       box_err_mm_max_untipped=1e3 * float(err[up].max()) if up.any() else None,
                       box_err_mm_median_tipped=1e3 * float(np.median(err[~up])) if (~up).any() else None,
                       box_err_mm_mean=1e3 * err.mean(), box_err_mm_median=1e3 * np.median(err),
                       box_err_mm_max=1e3 * err.max(), travel_free_m=travel_f.mean(), travel_upright_m=travel_p.mean(),
                       yaw_free_deg_maxabs=float(np.abs(yf).max()), yaw_upright_deg_maxabs=float(np.abs(yp).max()),
                       yaw_diff_deg_max=float(np.abs(yf - yp).max()),
                       steps_per_s_free=speed[("free", "default", xi)],
                       steps_per_s_upright=speed[("upright", variant, xi)])
            rows.append(row)
            print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}))
    if a.out:
        import datetime
        import os
        import platform

        meta = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                "host": f"{platform.node()} {platform.machine()}, {os.cpu_count()} CPU cores",
                "load_after": os.getloadavg(), "command": "python -m benchmarks.probe_upright " + " ".join(argv or [])}
        with open(a.out, "w") as f:
            json.dump({"meta": meta, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
