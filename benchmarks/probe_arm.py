"""Probe: env-steps/s of the arm pushing scene, batched MJX on this backend vs native MuJoCo.

An env-step is one physics substep (2 ms) under the Cartesian impedance controller, the
pusher driving toward the box at 0.1 m/s (contact after ~0.6 s). Prints one JSON line per
measurement and appends them to benchmarks/results/probe_arm.jsonl.

    python -m benchmarks.probe_arm [--batches 1 4 16] [--steps 20]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_cpu_enable_async_dispatch", False)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--batches", type=int, nargs="+", default=[1, 4, 16])
    p.add_argument("--steps", type=int, default=20, help="control steps timed per MJX call")
    p.add_argument("--native-steps", type=int, default=300)
    p.add_argument("--unroll", action="store_true", help="ArmConfig.unroll_substeps")
    p.add_argument("--no-native", action="store_true")
    p.add_argument("--precision", default="float64", choices=["float32", "float64"])
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "probe_arm.jsonl"))
    a = p.parse_args()

    from saphari_jax.envs import arm
    from saphari_jax.engine.rollout import Action

    cfg = arm.ArmConfig(precision=a.precision, unroll_substeps=a.unroll)
    arm.enable_precision(cfg)
    rows = []
    base = dict(probe="arm", backend=jax.default_backend(), precision=a.precision,
                n_substeps=cfg.n_substeps, timestep=cfg.timestep, unroll_substeps=a.unroll,
                load_avg_1min=os.getloadavg()[0])

    k = 400.0 * np.eye(3)
    if not a.no_native:
        # the NumPy twin of the env's step lives with the tests
        sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests"))
        import arm_twins

        m = arm.mj_model(cfg)
        ix = arm.arm_indices(m)
        d = arm.native_data(m)
        t0 = time.perf_counter()
        for i in range(a.native_steps):
            x_d = arm.X_START + np.array([0.0, 0.1 * (i + 1) * cfg.dt, 0.0])
            arm_twins.native_step(m, d, x_d, k, 40.0, cfg, ix)
        el = time.perf_counter() - t0
        rows.append(dict(base, impl="native_python_loop", batch=1,
                         env_steps_per_s=a.native_steps * cfg.n_substeps / el))
        print(json.dumps(rows[-1]), flush=True)

    env = arm.make_env(cfg)
    kj = jnp.asarray(k)

    def one(state, xds):
        def body(s, x_d):
            act = Action(x_d=x_d, k=kj, command=jnp.zeros(3), kappa_v=jnp.asarray(40.0))
            return env.step(s, act), None
        return jax.lax.scan(body, state, xds)[0]

    for b in a.batches:
        run = jax.jit(jax.vmap(one))
        state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), b))
        xds = np.tile(arm.X_START, (b, a.steps, 1))
        xds[..., 1] += 0.1 * cfg.dt * np.arange(1, a.steps + 1)
        xds = jnp.asarray(xds)
        t0 = time.perf_counter()
        jax.block_until_ready(run(state, xds))
        compile_s = time.perf_counter() - t0
        # time the same inputs again: the output state's leaves can differ in weak type
        # from reset's, and feeding it back would time a recompile
        t0 = time.perf_counter()
        jax.block_until_ready(run(state, xds))
        el = time.perf_counter() - t0
        assert run._cache_size() == 1
        rows.append(dict(base, impl="mjx", batch=b, load_avg_1min=os.getloadavg()[0], compile_plus_first_s=compile_s,
                         env_steps_per_s=b * a.steps * cfg.n_substeps / el))
        print(json.dumps(rows[-1]), flush=True)

    with open(a.out, "a") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")


if __name__ == "__main__":
    main()
