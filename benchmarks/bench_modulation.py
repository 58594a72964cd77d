"""Modulated-velocity evaluations per second for a batch of 10^6 points (the paper's example).

Prints and writes JSON to --out. Times the plain modulated velocity M f and the optimal
modulated velocity f' = M f + u* (eqs. (2)-(5)) of the paper's A and sphere, jitted and vmapped.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from saphari_jax import modulation as mod


def _time(fn, x, repeats):
    fn(x).block_until_ready()  # compile
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(x).block_until_ready()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/bench_modulation.json")
    parser.add_argument("--n", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    a = jnp.asarray(mod.SEED_A)
    p_hat = jnp.zeros(3)
    obs = mod.sphere(mod.SEED_CENTER, mod.SEED_RADIUS)
    f = mod.linear_ds(a, p_hat)
    v = mod.quadratic_lyapunov(mod.solve_lyapunov(a), p_hat)
    params = mod.gamma_params()
    pts = jax.random.uniform(jax.random.PRNGKey(0), (args.n, 3), minval=-1.0, maxval=1.0)

    plain = jax.jit(jax.vmap(mod.modulated_field(f, obs), in_axes=(None, 0)))
    optimal = jax.jit(jax.vmap(mod.optimal_field(f, obs, v, p_hat, params), in_axes=(None, 0)))
    res = {"n_points": args.n, "backend": jax.default_backend(), "device": str(jax.devices()[0]),
           "cpu_count": os.cpu_count(), "machine": platform.processor() or platform.machine()}
    for name, fn in (("plain_M_f", plain), ("optimal_f_prime", optimal)):
        dt = _time(lambda x, fn=fn: fn(0.0, x), pts, args.repeats)
        res[name] = {"seconds": dt, "evals_per_s": args.n / dt}
        print(f"{name}: {args.n / dt:.3e} evaluations/s ({dt * 1e3:.1f} ms for {args.n} points)")
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
