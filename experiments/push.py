"""`saphari-jax push`: the pushing reproduction of Sec. 2.4 (learning curve, Figs. 3-4).

Per random seed: a synthetic demonstration made without the box initialises the CDMP
(p = 10 Gaussians, Sigma^T = 0.3 s^2 over 10 s, kappa = 400 N/m); C-PI2 then learns
attractors and full stiffness (K = 10, sigma = 5 reused, decay 0.99, stiffness noise 2 %)
under the cost of eqs. (22)-(24). The paper's xi_x = 0.01 m and 150 rollouts do not reach
its Fig. 3 here; the defaults (xi_x = 0.04 m, 1000 rollouts) are chosen by measurement
(README, "Where the limit lies"). All random seeds run side by side as one batched call
per update; `experiments.report` checks the paper's claims on the result.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from experiments import inputs, report
from experiments.pushing_task import (  # noqa: F401  (the task's setup, re-exported: push.PushConfig, ...)
    ROBOTS,
    BACKENDS,
    MAX_ROLLOUTS,
    MAX_WEIGHT,
    GPU_PRESET,
    BOX_TOL,
    SWEEP,
    K_DEFAULT,
    SIGMA_DEFAULT,
    PushConfig,
    SWEEPABLE,
    on_gpu,
    resolve_backend,
    warp_usable,
    choose_backend,
    stack_host,
    start_goal,
    target_window,
    make_weights,
    build,
    physics_check,
    preset_fallback_note,
    fallback_config,
    fallback_from_warp,
)
from saphari_jax import config
from saphari_jax.engine import parallel

OUTPUTS = ("metrics.json", "claims.md", "updates.csv", "traces.csv", "learning_curve.png", "velocity*.png", "push*.mp4",
           "ext_force*.png", "ext_torque*.png", "stiffness*.png", inputs.CKPT)




def add_config_flags(p: argparse.ArgumentParser, axes: bool = False) -> None:
    """The flags of every PushConfig field and of the physics fields declared with a flag
    (`PushingConfig`'s scene, duration, precision, box_joint); shared by push and sweep."""
    from saphari_jax.envs.pushing_config import PushingConfig

    config.add_flags(p, PushConfig, axes=axes)
    config.add_flags(p, PushingConfig, dest_prefix="physics_")


def flag_values(args) -> dict:
    """PushConfig overrides the flags give: fields by name, physics fields under "physics"."""
    from saphari_jax.envs.pushing_config import PushingConfig

    d = config.given(args, PushConfig)
    physics = config.given(args, PushingConfig, dest_prefix="physics_")
    if physics:
        d["physics"] = physics
    return d


def merge(d: dict, flags: dict) -> dict:
    """A config dict with flag values over it (physics merged key by key where both are objects)."""
    out = {**d, **{k: v for k, v in flags.items() if k != "physics"}}
    if "physics" in flags:
        base = d.get("physics", {})
        out["physics"] = {**base, **flags["physics"]} if isinstance(base, dict) else base  # else refused later
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="results/push", help="results folder (default: %(default)s)")
    p.add_argument("--config", metavar="FILE", help="JSON file of settings (the keys --print-config shows) "
                   "over the built-in defaults; flags given beside it win")
    add_config_flags(p)
    add_folder_arguments(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--per-seed", action="store_true", help="also draw Figs. 3-4 and the stiffness, and render the "
                   "video, for each random seed")
    p.add_argument("--no-video", action="store_true", help="do not render push.mp4 (the initial and the learned "
                   "policy of the first random seed, side by side)")
    p.add_argument("--print-config", action="store_true", help="print the settings this run would use, as JSON "
                   "for --config, and exit")
    p.epilog = EXAMPLES
    p.formatter_class = argparse.RawDescriptionHelpFormatter


EXAMPLES = """examples:
  saphari-jax push
      the default run: 5 random seeds, 1000 rollouts each, into results/push
  saphari-jax push --seeds 0 1 2 --rollouts 150 --xi-x 0.01
      the paper's settings (3 random seeds, 150 rollouts, xi_x 0.01 m)
  saphari-jax push --rollouts 20 --seeds 0 1 --out results/try_push
      a quick try (about half a minute)
  saphari-jax push --robot arm --backend native
      the 7-joint arm instead of the floating pusher
  saphari-jax push --resume
      continue an interrupted run in results/push from its checkpoint
  saphari-jax push --print-config > my.json
  saphari-jax push --config my.json --out results/mine
      edit the settings in a file, then run them
"""


def add_folder_arguments(p: argparse.ArgumentParser) -> None:
    """--resume and --overwrite (one or the other): what a run may do with a folder holding outputs."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true",
                   help="continue the run whose checkpoint is in --out (a finished one prints its results)")
    g.add_argument("--overwrite", action="store_true",
                   help="replace the outputs of an earlier run in --out (without it or --resume, a folder "
                        "holding any is refused)")


def config_from_args(args) -> PushConfig:
    """The embedded defaults, then the --config file, then the flags; validated."""
    d = inputs.read_json_object(args.config, "PushConfig fields") if args.config else {}
    flags = flag_values(args)
    check_overridden(d, flags, args.config)
    return PushConfig.from_dict(merge(d, flags)).validate()


def check_overridden(d: dict, flags: dict, path) -> None:
    """Checks the --config file's values that flags replace, as if no flag replaced them: a bad value in the
    file is refused even where the command line sets that field (`config.check`'s ranges)."""
    specs = config.settings(PushConfig)
    config.check_replaced(PushConfig, [(k, k, d[k]) for k in flags if k in d and k in specs and k != "physics"],
                          prefix=f"push config {path!r}: ")


@inputs.one_line_errors("push")
def main(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    if args.print_config:
        print(json.dumps(cfg.to_dict(), indent=1))
        return 0
    with parallel.beating("push", enabled=args.no_progress):
        return run(cfg, args.out, resume=args.resume, progress=not args.no_progress, per_seed=args.per_seed,
                   overwrite=args.overwrite, video=not args.no_video)


@inputs.releases_holds  # the folder prepare_folder holds is released when the run ends
def run(cfg: PushConfig, out: str, resume: bool = False, progress: bool = True, per_seed: bool = False,
        overwrite: bool = False, physics_check_failed: dict | None = None, video: bool = True) -> int:
    """Runs the reproduction and writes every output into `out`.

    A folder holding outputs is refused unless `resume` (continue the checkpoint there; a
    finished run only prints its results) or `overwrite` (`inputs.prepare_folder`). The GPU
    preset's physics check, where it runs and fails, reruns the config without the preset
    and records the failed check (`physics_check_failed`).
    """
    notes = []  # lines printed once the folder is accepted (a refusal stays one line)
    if cfg.backend == "auto" and physics_check_failed is None:
        choice = cfg.backend_choice()
        notes.append(f"push: backend auto -> {choice.backend}: {choice.reason}")
    cfg = cfg.resolved().validate()
    if cfg.backend == "warp" and not warp_usable():
        cfg = fallback_from_warp("push", cfg, notes=notes)
    resume_from = inputs.prepare_folder(out, cfg.to_dict(), resume, overwrite, OUTPUTS,  # before any compile
                                        n_learners=len(cfg.learner_labels()), n_tells=cfg.n_tells)
    for line in notes:
        print(line, file=sys.stderr)
    if resume and resume_from is None:
        print(f"push: --resume: {out} holds no checkpoint; starting a new run", file=sys.stderr)
    if resume_from is not None and inputs.updates_done(resume_from) == cfg.n_tells:
        metrics = report.finished_push(out, cfg.to_dict())
        if metrics is not None:
            print(f"push: the run in {out} finished earlier ({cfg.n_tells} updates); its results:")
            report.print_push(metrics, out, wrote=False)
            return 0
    os.makedirs(out, exist_ok=True)
    t_start = time.perf_counter()

    import jax

    jax.config.update("jax_cpu_enable_async_dispatch", False)  # a first batched CPU compile once hung on a futex with async dispatch
    from saphari_jax.engine.learn import make_update, policy_cost

    if cfg.robot == "arm" and cfg.backend == "mjx" and jax.default_backend() == "cpu":
        print("push: note: MJX runs the 7-DoF arm at about 36-190 physics steps/s on a CPU (README, 'The "
              "arm'), so this run may take hours; --backend native runs it in about a minute", file=sys.stderr)
    parallel.phase(f"building the {cfg.backend} backend")
    env, basis, cost, learner, states, theta0, w = build(cfg, with_ablation=True)
    update = make_update(learner, env, basis, cost)
    native_update = None
    # rollouts = 0 on the learning curve: the initial policies, noise-free
    evalf = jax.jit(jax.vmap(lambda th, cp: policy_cost(env, basis, cost, th, cp, jax.random.key(0),
                                                        trace=True)))
    varied = None  # a varied scene: the expected cost over fresh drawn scenes, initial and final
    if cfg.backend in ("native", "warp"):  # learning and evaluation in MuJoCo C, or in MuJoCo Warp
        from saphari_jax.engine import native

        if cfg.varies:
            native_update = native.make_varied_update(learner, cfg.physics_config(), basis, cost, variation(cfg),
                                                      engine=cfg.backend)
            varied = varied_evaluation(cfg, basis, cost, native_update.sim)
        else:
            native_update = native.make_native_update(learner, cfg.physics_config(), basis, cost, batched=True,
                                                      engine=cfg.backend)
        evalf = native.make_native_eval(cfg.physics_config(), basis, cost, sim=native_update.sim)
    labels = cfg.learner_labels()
    t_build = time.perf_counter() - t_start

    t0 = time.perf_counter()
    parallel.phase("compiling and running the initial policies")
    c_init, res_init = evalf(theta0, w)
    jax.block_until_ready(c_init)
    t_eval_first = time.perf_counter() - t0
    check = physics_check_failed
    if cfg.checks_physics() and resume_from is None:
        parallel.phase("checking the physics against MuJoCo C float64")
        check = physics_check(cfg, theta0, jax.device_get(res_init))
        if not check["pass"]:
            print(preset_fallback_note("push", check), file=sys.stderr)
            return run(fallback_config(cfg), out, resume, progress, per_seed, overwrite, physics_check_failed=check,
                       video=video)

    states, rows, timing = parallel.run_learners(update, states, w, [lb["seed"] for lb in labels], labels,
                                                 cfg.n_tells, os.path.join(out, inputs.CKPT),
                                                 inputs.run_meta(cfg.to_dict(), cfg.n_tells), resume_from,
                                                 progress, batched_update=native_update)
    # a Ctrl-C now is taken once every output is written (raised inside XLA it would be lost)
    with parallel.sigint_deferred():
        t0 = time.perf_counter()
        parallel.phase("evaluating the final policies")
        c_final, res_final = evalf(states.theta, w)
        jax.block_until_ready(c_final)
        expected = None if varied is None else (varied(theta0, w), varied(states.theta, w))
        t_eval = time.perf_counter() - t0
        t0 = time.perf_counter()
        parallel.phase("rendering push.mp4" if video else "writing the outputs")
        if video:  # MuJoCo C replays the noise-free policies; a machine without OpenGL gets one line, no video
            from experiments import render

            render.render_push(cfg, out, theta0, states.theta, per_seed=per_seed, rollouts=states.n_rollouts)
        t_video = time.perf_counter() - t0
        report.write_push(out, cfg, target_window(cfg), rows, jax.device_get(c_init), jax.device_get(res_init),
                      jax.device_get(c_final), jax.device_get(res_final),
                      {"build_s": t_build, "eval_compile_and_run_s": t_eval_first, "eval_s": t_eval, "video_s": t_video,
                       **timing, "total_s": time.perf_counter() - t_start}, per_seed=per_seed, physics_check=check,
                      expected=expected)
    return 0


EVAL_KEY = 0xE7A1  # the fresh scenes of the final evaluation: drawn from this key, never from a learning update's


def variation(cfg: PushConfig):
    """The `engine.native.Variation` of a varied run: M draws an update, eq. (24)'s window, one scale a learner."""
    from saphari_jax.engine.native import Variation

    x0, xg = start_goal(cfg)
    return Variation(cfg.n_draws, target_window(cfg), x0, xg, cfg.scene_scale())


def varied_evaluation(cfg: PushConfig, basis, cost, sim):
    """(theta, cost_params) -> (costs (S, n_eval_draws), RolloutResult (S, n_eval_draws)): the noise-free
    policies in fresh drawn scenes, the same ones for every learner of a random seed (its twin and control
    included; the control's scale keeps them nominal)."""
    import jax
    import numpy as np

    from saphari_jax.engine import native

    pcfg = cfg.physics_config()
    var = variation(cfg)._replace(n_draws=cfg.n_eval_draws)
    draw = jax.jit(jax.vmap(native.draws_fn(pcfg, var, basis.h.dtype)))
    seeds = np.array([lb["seed"] for lb in cfg.learner_labels()])
    keys = jax.vmap(lambda s: jax.random.fold_in(jax.random.key(EVAL_KEY), s))(seeds)
    draws = draw(keys, jax.numpy.asarray(var.scale, basis.h.dtype))
    evaluate = native.make_varied_eval(pcfg, basis, cost, sim=sim)
    return lambda theta, w: jax.device_get(evaluate(theta, w, draws, var.scale))
