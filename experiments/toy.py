"""`saphari-jax toy`: C-PI2 on the contact-free via-point task (pure JAX, seconds)."""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import jax
import jax.numpy as jnp

from experiments import inputs
from saphari_jax import config
from saphari_jax.config import setting

OUTPUTS = ("learning_curve.png", "metrics.json")


@dataclasses.dataclass(frozen=True)
class ToyConfig:
    """The toy run: every field declares its range and help (`saphari_jax.config.setting`)."""

    updates: int = setting(40, "C-PI2 updates to run", kind="int", lo=1, hi=100_000)
    seed: int = setting(0, "random seed (of the demonstration and the noise)", kind="int", lo=0, hi=inputs.MAX_SEED)
    noise_model: str = setting("psd", "how the stiffness noise is drawn: psd (the paper's) or sym_proj",
                               choices=("psd", "sym_proj"))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="results/toy", help="results folder (default: %(default)s)")
    config.add_flags(p, ToyConfig)
    p.add_argument("--overwrite", action="store_true", help="replace the outputs of an earlier run in --out")
    p.epilog = ("examples:\n  saphari-jax toy\n      40 updates into results/toy (seconds)\n"
                "  saphari-jax toy --updates 100 --seed 3 --out results/toy3\n")
    p.formatter_class = argparse.RawDescriptionHelpFormatter


def check_args(args: argparse.Namespace) -> ToyConfig:
    """The config of the flags, checked, and the folder refused if it holds earlier outputs (without --overwrite)."""
    cfg = ToyConfig(**config.given(args, ToyConfig))
    config.check(cfg)
    inputs.guard_outputs(args.out, OUTPUTS, args.overwrite)
    return cfg


@inputs.one_line_errors("toy")
def main(args: argparse.Namespace) -> int:
    cfg = check_args(args)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from saphari_jax.basis import make_basis
    from saphari_jax.cpi2 import cpi2, hyper
    from saphari_jax.demos import fit_cdmp, synthetic_demos
    from saphari_jax.envs import toy
    from saphari_jax.engine.learn import make_update, policy_cost

    env, basis = toy.make_env(), make_basis(10, 2.0, 0.01, 0.02)
    demo = synthetic_demos(jax.random.key(cfg.seed), basis.t, jnp.array(toy.X_START),
                           jnp.array(toy.X_GOAL), t_start=0.1, t_move=1.6, lateral_std=0.0,
                           tremor_std=0.0)
    theta = fit_cdmp(demo, basis, kappa_init=200.0, kappa_v=20.0)
    learner = cpi2(basis, 10, 5, noise_model=cfg.noise_model)
    w, cost = toy.toy_weights(), toy.toy_cost()
    state = learner.init(theta, hyper(xi_x=0.05, p_factor=0.05, decay=0.98))
    upd = jax.jit(make_update(learner, env, basis, cost))
    c0, _ = policy_cost(env, basis, cost, theta, w, jax.random.key(1))
    curve = []  # (rollouts learned from, noise-free cost)
    t0 = time.perf_counter()
    for n, k in enumerate(jax.random.split(jax.random.key(cfg.seed + 1), cfg.updates)):
        before = int(state.n_rollouts)
        state, info = upd(state, w, k)
        curve.append((before, float(info.eval_cost)))
    wall = time.perf_counter() - t0
    c_end, _ = policy_cost(env, basis, cost, state.theta, w, jax.random.key(1))
    curve.append((int(state.n_rollouts), float(c_end)))
    _, res0 = policy_cost(env, basis, cost, theta, w, jax.random.key(1), trace=True)
    _, res1 = policy_cost(env, basis, cost, state.theta, w, jax.random.key(1), trace=True)
    os.makedirs(args.out, exist_ok=True)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    r, c = zip(*curve)
    ax[0].semilogy(r, c, "o-")
    ax[0].set(xlabel="rollouts", ylabel="cost S(tau_0) of the noise-free policy", title="toy: learning curve")
    for res, lab in ((res0, "initial"), (res1, "learned")):
        ax[1].plot(res.trace.obs.x[:, 0], res.trace.obs.x[:, 1], label=lab)
    ax[1].plot(*toy.X_VIA, "k*", ms=12, label="via-point")
    ax[1].set(xlabel="x1 [m]", ylabel="x2 [m]", title="paths")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "learning_curve.png"), dpi=100)
    metrics = {"initial_cost": curve[0][1], "final_cost": curve[-1][1],
               "cost_ratio": curve[0][1] / curve[-1][1], "rollouts": curve[-1][0],
               "curve": curve, "timing_s": {"total_s_including_compile": wall}}
    from experiments.report import write_json

    write_json(os.path.join(args.out, "metrics.json"), metrics)
    print(f"toy: cost {curve[0][1]:.1f} -> {curve[-1][1]:.1f} ({metrics['cost_ratio']:.1f}x lower) "
          f"after {curve[-1][0]} rollouts in {wall:.1f} s; wrote {args.out}")
    return 0
