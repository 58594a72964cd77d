"""`saphari-jax sweep`: sweeps of C-PI2 hyperparameters on the pushing task, whole learners
side by side, sharded over every device JAX sees, checkpointed after every update.

A sweep is a set of settings (a cartesian grid, or an explicit list) over the swept keys
(`SWEEPABLE`: xi_x, p_factor, decay, h_lambda, noise_model and the cost weights) times a
list of seeds; every (setting, seed) pair is one whole learner. The task is the `push`
experiment's (`push.PushConfig`, its defaults unless `base` overrides them).

Compiles: xi_x, p_factor, decay and h_lambda live in each learner's `CPI2Hyper` and the
cost weights in its `PushingWeights` (arrays), so learners differing only in those share
one traced program: a sweep of 64 such learners is one compile and one batched call per
update. `noise_model` changes the traced program (it is static), so learners are grouped
by noise model: one compile, and one batched call per update, per noise model.

Config file (JSON; every key optional)::

    {"base": {"total_rollouts": 20, "physics": {"duration": 1.0}},   # PushConfig overrides
     "grid": {"xi_x": [0.005, 0.01, 0.02], "noise_model": ["psd"]},  # cartesian product
     "seeds": [0, 1, 2]}

or `"settings": [{"xi_x": 0.005, "p_factor": 0.01}, {"xi_x": 0.02}]` instead of `grid`
(an explicit list; keys a setting leaves out take the base value). Command-line axes
(`--xi-x 0.005 0.01 ...`) replace the file's axes of the same name; `--zip` pairs the
axes element-wise instead of crossing them.

Outputs in `--out`: results.csv (one row per learner and update, plus a `final` row per
learner for the final policy), learning_curves.png, final_cost.png, summary.json,
config.json and the checkpoint.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import math
import os
import sys
import time

import numpy as np

from experiments import inputs, push, report
from saphari_jax import config

# the PushConfig fields a sweep may vary: CPI2Hyper and PushingWeights values (arrays) and noise_model
SWEEPABLE = tuple(k for k, s in config.settings(push.PushConfig).items() if s.sweep)
TOP_KEYS = ("base", "grid", "settings", "seeds")
# what a sweep writes into its folder
OUTPUTS = ("results.csv", "summary.json", "config.json", "learning_curves.png", "final_cost.png", inputs.CKPT)
BOX_SHORT = 0.1  # m, a learned policy leaving the box farther than this from its goal stopped pushing it


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """A sweep: base task config, settings (grid or list) and seeds."""

    base: dict = dataclasses.field(default_factory=dict)  # PushConfig overrides
    grid: dict = dataclasses.field(default_factory=dict)  # swept key -> list of values
    settings: list | None = None  # explicit list of settings (dicts), instead of `grid`
    seeds: tuple | None = None  # one learner per seed and setting; None: the base's seeds

    @classmethod
    def from_dict(cls, d: dict) -> "SweepConfig":
        """A sweep from a dict (e.g. JSON); unknown keys are refused, values by `validate`."""
        inputs.object_of(d, f"sweep keys {list(TOP_KEYS)}", where="sweep config: ")
        inputs.unknown_keys(d, TOP_KEYS, where="sweep config: ", hint=" (swept keys go under 'grid' or 'settings')")
        d = dict(d)
        for k, empty in (("base", {}), ("grid", {})):
            if d.get(k, empty) is None:
                d[k] = empty  # null: none given
        if isinstance(d.get("seeds"), list):
            d["seeds"] = tuple(d["seeds"])
        return cls(**d)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["seeds"] = None if self.seeds is None else list(self.seeds)
        return d

    def push_config(self, setting: dict | None = None) -> push.PushConfig:
        """The PushConfig of one setting (base + setting), validated."""
        d = dict(self.base)
        d.update(setting or {})
        d["seeds"] = self.seed_list()
        return push.PushConfig.from_dict(d).validate()

    def seed_list(self) -> tuple:
        """The sweep's seeds, else the base's, else PushConfig's (a tuple once validated)."""
        seeds = self.seeds if self.seeds is not None else self.base.get("seeds", push.PushConfig().seeds)
        return tuple(seeds) if isinstance(seeds, (list, tuple)) else seeds

    def setting_list(self) -> list[dict]:
        """Every setting as a dict of the swept keys that vary (grid order: last key fastest)."""
        if self.settings is not None:
            if self.grid:
                raise ValueError("sweep config: give 'grid' or 'settings', not both")
            return [dict(s) for s in self.settings]
        keys = list(self.grid)
        return [dict(zip(keys, vals)) for vals in itertools.product(*(self.grid[k] for k in keys))]

    def validate(self) -> "SweepConfig":
        """Checks everything on the host (no JAX); raises `inputs.InputError` naming the bad entry."""
        f = inputs.Fields(self, "sweep config: ")
        f.check("base", isinstance(self.base, dict), "an object of push config fields")
        inputs.unknown_keys(self.base, [x.name for x in dataclasses.fields(push.PushConfig)],
                            where="sweep config: base: ")
        f.check("grid", isinstance(self.grid, dict), "an object mapping swept keys to lists of values")
        inputs.unknown_keys(self.grid, SWEEPABLE, what="grid key", where="sweep config: ")
        for k, vals in self.grid.items():
            if not isinstance(vals, (list, tuple)) or len(vals) == 0:
                f.refuse(f"grid[{k!r}]", "a non-empty list of values", value=vals)
        if self.settings is not None:
            f.check("settings", isinstance(self.settings, (list, tuple)) and len(self.settings) > 0,
                    "a non-empty list of objects of swept keys (the sweep holds no setting otherwise)")
            f.check("grid", not self.grid, "empty when 'settings' is given (give 'grid' or 'settings', not both)")
            for i, s in enumerate(self.settings):
                if not isinstance(s, dict):
                    f.refuse(f"settings[{i}]", "an object of swept keys", value=s)
                inputs.unknown_keys(s, SWEEPABLE, where=f"sweep config: settings[{i}]: ")
        elif not self.grid:
            f.refuse("grid", "at least one swept key with a list of values (or 'settings', or an axis such "
                     "as --xi-x): an empty grid holds no setting to sweep")
        if self.seeds is not None:
            f.seeds("seeds")
        settings = self.setting_list()
        for s in settings:  # every value through PushConfig.validate, like the base's
            try:
                self.push_config(s)
            except inputs.InputError as e:  # a field the setting sweeps, or one of the base's
                where = f"setting {s}: " if e.field in s else "base." if e.field else "base: "
                raise inputs.InputError(f"sweep config: {where}{e}", field=e.field) from None
        canon = [json.dumps(s, sort_keys=True) for s in settings]
        if len(set(canon)) != len(canon):
            raise inputs.InputError("sweep config: the settings repeat a setting")
        return self

    def learners(self) -> list[dict]:
        """One label per learner: learner index, setting index, seed and every swept value."""
        out = []
        for j, s in enumerate(self.setting_list()):
            pc = self.push_config(s)
            for seed in self.seed_list():
                lab = {"learner": len(out), "setting": j, "seed": int(seed)}
                lab.update({k: getattr(pc, k) for k in SWEEPABLE})
                out.append(lab)
        return out

    def hash_dict(self) -> dict:
        """What the results depend on (hashed into the checkpoint)."""
        return {"kind": "sweep", "base": self.push_config().to_dict() | {"seeds": None},
                "settings": self.setting_list(), "seeds": list(self.seed_list())}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="results/sweep", help="results folder (default: %(default)s)")
    p.add_argument("--config", help="JSON sweep config: {base, grid | settings, seeds}")
    push.add_config_flags(p, axes=True)  # push's flags; the swept fields take one or more values
    p.add_argument("--zip", action="store_true",
                   help="pair the grid's axes element-wise (an explicit list) instead of crossing them")
    p.add_argument("--base", action="append", default=[], metavar="KEY=JSON",
                   help="override one PushConfig field, e.g. --base demo_t_move=0.8 (repeatable)")
    push.add_folder_arguments(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--print-config", action="store_true", help="print the effective sweep and exit")
    p.add_argument("--cpu-devices", type=int, help="split the host CPU into N JAX devices (testing sharding)")
    p.add_argument("--distributed", action="store_true",
                   help="multi-host: call jax.distributed.initialize (one process per host)")
    p.add_argument("--coordinator", help="with --distributed: host:port of process 0 (else auto-detected)")
    p.add_argument("--num-processes", type=int, help="with --distributed: number of processes")
    p.add_argument("--process-id", type=int, help="with --distributed: this process's index")


def config_from_args(args) -> SweepConfig:
    """The --config file (or an empty sweep), then the flags: base fields, grid axes, seeds; validated.

    A swept field's flag (`--xi-x 0.01 0.02`) is a grid axis; any other PushConfig flag sets
    the base; `--seeds` sets the sweep's seeds.
    """
    d = inputs.read_json_object(args.config, f"sweep keys {list(TOP_KEYS)}") if args.config else {}
    cfg = SweepConfig.from_dict(d)
    flags = push.flag_values(args)
    seeds = flags.pop("seeds", None)
    axes = {k: list(flags.pop(k)) for k in SWEEPABLE if k in flags}
    if isinstance(cfg.base, dict):  # anything else is refused by validate
        base = dict(cfg.base)
        for item in args.base:
            if "=" not in item:
                raise inputs.InputError(f"--base {item!r} is out of range; allowed: KEY=JSON, e.g. --base "
                                        "demo_t_move=0.8", field="--base")
            k, v = item.split("=", 1)
            try:
                base[k] = json.loads(v)
            except json.JSONDecodeError:
                base[k] = v
        cfg = dataclasses.replace(cfg, base=push.merge(base, flags))
    if axes and isinstance(cfg.grid, dict):
        cfg = dataclasses.replace(cfg, grid={**cfg.grid, **axes})
    if seeds is not None:
        cfg = dataclasses.replace(cfg, seeds=tuple(seeds))
    if args.zip and isinstance(cfg.grid, dict) and all(isinstance(v, (list, tuple)) for v in cfg.grid.values()):
        # (any other grid is refused by validate as it stands)
        if cfg.settings is not None:
            raise inputs.InputError("--zip: the config already gives an explicit 'settings' list", field="--zip")
        lens = {k: len(v) for k, v in cfg.grid.items()}
        if len(set(lens.values())) > 1:
            raise inputs.InputError(f"--zip: every axis needs the same number of values, got {lens}", field="--zip")
        n = next(iter(lens.values()), 0)
        cfg = dataclasses.replace(cfg, grid={}, settings=[{k: cfg.grid[k][i] for k in cfg.grid} for i in range(n)])
    return cfg.validate()


@inputs.one_line_errors("sweep")
def main(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    if args.print_config:
        print(json.dumps({"sweep": cfg.to_dict(), "n_learners": len(cfg.learners()),
                          "n_settings": len(cfg.setting_list())}, indent=1))
        return 0
    return run(cfg, args.out, resume=args.resume, progress=not args.no_progress,
               plots=not args.no_plots, cpu_devices=args.cpu_devices,
               distributed=args.distributed, coordinator=args.coordinator,
               num_processes=args.num_processes, process_id=args.process_id, overwrite=args.overwrite)


def init_devices(cpu_devices=None, distributed=False, coordinator=None, num_processes=None,
                 process_id=None):
    """Starts the JAX backend (optionally multi-process) and returns the learner mesh."""
    import jax

    from saphari_jax.engine import parallel

    if cpu_devices:
        jax.config.update("jax_num_cpu_devices", int(cpu_devices))
    if distributed:
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                                   process_id=process_id)
    jax.config.update("jax_cpu_enable_async_dispatch", False)  # a first batched CPU compile once hung on a futex with async dispatch
    devices = jax.devices()
    return jax.make_mesh((len(devices),), (parallel.AXIS,), devices=devices)


def build_groups(cfg: SweepConfig):
    """One parallel.Group per noise model: its learners' states, cost weights, seeds, labels."""
    import jax
    import jax.numpy as jnp

    from saphari_jax.engine import parallel
    from saphari_jax.engine.learn import make_update

    labels = cfg.learners()
    models = list(dict.fromkeys(lab["noise_model"] for lab in labels))
    stack = lambda *a: jnp.stack(a)  # noqa: E731
    groups = []
    for model in models:
        labs = [lab for lab in labels if lab["noise_model"] == model]
        seeds = sorted({lab["seed"] for lab in labs})
        pc = dataclasses.replace(cfg.push_config({"noise_model": model}), seeds=tuple(seeds))
        env, basis, cost, learner, _, theta_b, _ = push.build(pc)
        dt = basis.h.dtype
        idx = np.asarray([seeds.index(lab["seed"]) for lab in labs])
        theta = jax.tree.map(lambda a: a[idx], theta_b)
        learner_cfgs = [cfg.push_config(cfg.setting_list()[lab["setting"]]) for lab in labs]
        h = jax.tree.map(stack, *(c.hyper(dt) for c in learner_cfgs))
        states = jax.vmap(learner.init, in_axes=(0, 0))(theta, h)
        w = jax.tree.map(stack, *(push.make_weights(c, dt) for c in learner_cfgs))
        batched = None
        if pc.backend == "native":  # all S_g learners in one mujoco.rollout call per update
            from saphari_jax.engine.native import make_native_update

            batched = make_native_update(learner, pc.physics_config(), basis, cost, batched=True)
        groups.append(parallel.Group(make_update(learner, env, basis, cost), states, w,
                                     [lab["seed"] for lab in labs], labs, batched_update=batched))
    return groups, pc


def run(cfg: SweepConfig, out: str, resume: bool = False, progress: bool = True, plots: bool = True,
        cpu_devices=None, distributed=False, coordinator=None, num_processes=None,
        process_id=None, overwrite: bool = False) -> int:
    """Runs the sweep and writes every output into `out`.

    A folder holding outputs is refused unless `resume` (continue the checkpoint there; a
    finished sweep only prints its summary) or `overwrite` (`inputs.prepare_folder`).
    """
    cfg.validate()
    for flag, v, lo, hi in (("--cpu-devices", cpu_devices, 1, 4096), ("--num-processes", num_processes, 1, 100_000),
                            ("--process-id", process_id, 0, (num_processes or 100_000) - 1)):
        if v is not None and not (inputs.is_int(v) and lo <= v <= hi):
            raise inputs.InputError(f"{flag} = {v!r} is out of range; allowed: an int in [{lo}, {hi}]", field=flag)
    if cfg.base.get("backend", "auto") == "auto":  # sharding over devices or processes needs MJX
        sharded = distributed or (cpu_devices or 1) > 1
        cfg = dataclasses.replace(cfg, base={**cfg.base, "backend": "mjx" if sharded else push.resolve_backend("auto")})
    if cfg.base.get("backend") == "native" and (distributed or (cpu_devices or 1) > 1):
        raise ValueError("sweep: base.backend 'native' runs on this host's CPU threads; it cannot be "
                         "sharded over devices or processes (drop --cpu-devices / --distributed, or use mjx)")
    from saphari_jax.engine import parallel

    # devices start after the folder checks, except where a multi-process run must start them
    # to know its devices; fake CPU devices (--cpu-devices) never take the GPU preset
    mesh = init_devices(cpu_devices, distributed, coordinator, num_processes, process_id) if distributed else None
    if not cpu_devices:
        resolved = cfg.push_config().resolved()  # the GPU preset, where it applies
        if resolved.physics != cfg.push_config().physics:
            cfg = dataclasses.replace(cfg, base={**cfg.base, "physics": resolved.physics})
    hcfg = cfg.hash_dict()
    n_tells = cfg.push_config().n_tells
    resume_from = inputs.prepare_folder(out, hcfg, resume, overwrite, OUTPUTS,  # before any compile
                                        n_learners=len(cfg.learners()), n_tells=n_tells)
    if resume_from is not None and inputs.updates_done(resume_from) == n_tells:
        try:
            with open(os.path.join(out, "summary.json")) as fh:
                summary = json.load(fh)
        except (OSError, ValueError):  # no summary yet: the final evaluation below writes it
            summary = None
        if summary is not None:
            print(f"sweep: the sweep in {out} finished earlier ({n_tells} updates); its summary:")
            print_summary(summary, out)
            return 0
    t_start = time.perf_counter()
    if mesh is None:
        mesh = init_devices(cpu_devices, distributed, coordinator, num_processes, process_id)
    import jax

    check = None
    if cfg.push_config().uses_preset() and cfg.push_config().backend == "mjx" and resume_from is None:
        check = push.physics_check(cfg.push_config())
        if not check["pass"]:
            print(push.preset_fallback_note("sweep", check), file=sys.stderr)
            base = cfg.push_config().without_preset().to_dict()
            cfg = dataclasses.replace(cfg, base={**cfg.base, "physics": base["physics"], "gpu_preset": False})
            return run(cfg, out, False, progress, plots, cpu_devices, distributed, coordinator, num_processes,
                       process_id, overwrite)

    writer = jax.process_index() == 0
    if writer:
        os.makedirs(out, exist_ok=True)
    groups, pc = build_groups(cfg)
    t_build = time.perf_counter() - t_start
    native = pc.backend == "native"  # host-side updates: plain arrays, no device sharding
    _, rows, timing = parallel.run_groups(groups, pc.n_tells, os.path.join(out, inputs.CKPT),
                                          {"config_hash": inputs.config_hash(hcfg)}, resume_from, progress,
                                          mesh=None if native else mesh, final_eval=True)
    rows.sort(key=lambda r: (r["learner"], r["tell"]))
    timing.update(build_s=t_build, total_s=time.perf_counter() - t_start)
    devices = {"backend": jax.default_backend(), "n_devices": jax.device_count(),
               "n_processes": jax.process_count(),
               "device_kind": jax.devices()[0].device_kind}
    if writer:
        summary = write_outputs(out, cfg, rows, timing, devices, plots, physics_check=check)
        print_summary(summary, out)
    return 0


def _ci95(x: np.ndarray) -> float:
    return float(report.ci95(np.asarray(x, float)))


def noise_axis(settings: list[dict]) -> str:
    """The swept key plotted as the noise level: xi_x if it varies, else the first numeric one."""
    varying = [k for k in SWEEPABLE if len({json.dumps(s.get(k)) for s in settings}) > 1]
    for k in ("xi_x",) + tuple(k for k in varying if k != "noise_model"):
        if k in varying:
            return k
    return "xi_x"


def _window_err(row: dict) -> float:
    """m/s, a row's mean |v - v_target| over eq. (24)'s window (its time means over in_window)."""
    w = row.get("in_window", 0.0)
    return float(row["window_speed_err"] / w) if w and "window_speed_err" in row else float("nan")


def _setting_table(cfg: SweepConfig, rows: list[dict]) -> list[dict]:
    final = [r for r in rows if r["phase"] == "final"]
    first = {r["learner"]: r for r in rows if r["tell"] == 1}
    out = []
    for j, s in enumerate(cfg.setting_list()):
        fr = sorted((r for r in final if r["setting"] == j), key=lambda r: r["seed"])
        c = np.asarray([r["cost"] for r in fr], float)
        c0 = np.asarray([first[r["learner"]]["cost"] for r in fr], float)
        bad = ~np.isfinite(c)
        cf = np.where(bad, np.inf, c)
        vals = {k: fr[0][k] for k in SWEEPABLE}
        out.append({
            "setting": j, "values": vals, "swept": s, "seeds": [r["seed"] for r in fr],
            "final_cost": c.tolist(), "cost_mean": float(np.mean(cf)),
            "cost_std": float(np.std(cf, ddof=1)) if len(c) > 1 else 0.0,
            "cost_ci95": _ci95(cf), "cost_min": float(np.min(cf)), "cost_max": float(np.max(cf)),
            "cost_cv": float(np.std(cf) / np.mean(cf)) if np.all(np.isfinite(cf)) else float("inf"),
            "improvement_mean": float(np.mean(c0 / cf)),
            "vel_err_mean": float(np.mean([r["vel_err"] for r in fr])),
            # m/s, eq. (24) window: mean |v - v_target| over the planned movement, initial and final
            "window_speed_err_initial": float(np.mean([_window_err(first[r["learner"]]) for r in fr])),
            "window_speed_err_mean": float(np.mean([_window_err(r) for r in fr])),
            "f_ext_mean": float(np.mean([r["f_ext"] for r in fr])),
            # m, where the final policies leave the box (the paper's cost never mentions it)
            "box_dist_mean": float(np.mean([r.get("final_box_dist", np.nan) for r in fr])),
            "box_dist_max": float(np.max([r.get("final_box_dist", np.nan) for r in fr])),
            "n_box_short": int(sum(r.get("final_box_dist", 0.0) > BOX_SHORT for r in fr)),
            "k_eig_mean": [float(np.mean([r[f"k_eig_{i}"] for r in fr])) for i in range(3)],
            "n_nonfinite": int(np.sum(bad)),
            "n_rollouts_diverged": int(sum(r["n_diverged"] for r in rows if r["setting"] == j)),
        })
    return out


def write_outputs(out, cfg: SweepConfig, rows, timing, devices, plots=True, physics_check=None) -> dict:
    fields = list(rows[0].keys())
    for r in rows:
        fields += [k for k in r if k not in fields]
    with open(os.path.join(out, "results.csv"), "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=fields)
        wr.writeheader()
        wr.writerows(rows)
    with open(os.path.join(out, "config.json"), "w") as f:
        json.dump({"sweep": cfg.to_dict(), "effective_base": cfg.push_config().to_dict()}, f, indent=1)
    table = _setting_table(cfg, rows)
    best = min(table, key=lambda t: t["cost_mean"])
    robust = min(table, key=lambda t: t["cost_max"])
    rank_by_seed = []
    for i, seed in enumerate(best["seeds"]):
        order = sorted(table, key=lambda t: t["final_cost"][i] if np.isfinite(t["final_cost"][i]) else np.inf)
        rank_by_seed.append(1 + [t["setting"] for t in order].index(best["setting"]))
    summary = {
        "best": best,
        "best_robustness": {
            "cost_std_over_seeds": best["cost_std"], "cost_ci95": best["cost_ci95"],
            "cost_cv": best["cost_cv"], "worst_seed_cost": best["cost_max"],
            "rank_per_seed": rank_by_seed,  # rank of the best setting among all settings, per seed
        },
        "most_robust_worst_case": {"setting": robust["setting"], "swept": robust["swept"],
                                   "worst_seed_cost": robust["cost_max"], "cost_mean": robust["cost_mean"]},
        "n_settings": len(table), "n_seeds": len(cfg.seed_list()), "n_learners": len(table) * len(cfg.seed_list()),
        "noise_axis": noise_axis(cfg.setting_list()),
        "settings": sorted(table, key=lambda t: t["cost_mean"]),
        "devices": devices,
        **({"physics_check": physics_check} if physics_check is not None else {}),
        "software": report.software(),
        "timing_s": timing,
    }
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1, default=float)
    if plots:
        plot(out, cfg, rows, table, summary["noise_axis"])
    return summary


def _others_label(vals: dict, varying: list[str], skip: str) -> str:
    return ", ".join(f"{k}={vals[k]}" for k in varying if k != skip) or "mean over seeds"


def _log_worthy(values) -> bool:
    """A log axis only where the positive values span a decade or more."""
    v = np.asarray([x for x in values if np.isfinite(x)], float)
    return v.size > 0 and v.min() > 0 and v.max() / v.min() >= 10


def plot(out, cfg: SweepConfig, rows, table, axis: str) -> None:
    from matplotlib.figure import Figure

    varying = [k for k in SWEEPABLE if len({json.dumps(t["values"][k]) for t in table}) > 1]
    levels = sorted({t["values"][axis] for t in table})
    n_tells = max(r["tell"] for r in rows)
    by_setting: dict[int, np.ndarray] = {}
    rolls = np.zeros(n_tells)
    seeds = list(cfg.seed_list())
    n = len(seeds)
    for t in table:
        by_setting[t["setting"]] = np.full((n, n_tells), np.nan)
    for r in rows:
        by_setting[r["setting"]][seeds.index(r["seed"]), r["tell"] - 1] = r["cost"]
        rolls[r["tell"] - 1] = r["rollouts"]
    log_cost = _log_worthy([r["cost"] for r in rows])
    others = sorted({_others_label(t["values"], varying, axis) for t in table})
    colour = {o: f"C{i % 10}" for i, o in enumerate(others)}
    seeds_txt = "1 random seed (no band)" if n == 1 else f"mean, band: min-max over {n} random seeds"

    ncol = min(len(levels), 3)
    nrow = math.ceil(len(levels) / ncol)
    fig = Figure(figsize=(4.2 * ncol, 3.3 * nrow))
    axes = fig.subplots(nrow, ncol, squeeze=False, sharey=True)
    for ax, lev in zip(axes.ravel(), levels):
        for t in table:
            if t["values"][axis] != lev:
                continue
            c = by_setting[t["setting"]]
            o = _others_label(t["values"], varying, axis)
            ax.plot(rolls, np.nanmean(c, axis=0), "-", color=colour[o], lw=1.5, label=o)
            if n > 1:
                ax.fill_between(rolls, np.nanmin(c, axis=0), np.nanmax(c, axis=0), color=colour[o], alpha=0.2)
        ax.set(title=f"{axis} = {lev}", xlabel="rollouts")
        if log_cost:
            ax.set_yscale("log")
    for ax in axes.ravel()[len(levels):]:
        ax.set_visible(False)
    axes[0, 0].set_ylabel("cost S(τ₀) of the noise-free policy")
    axes[0, 0].legend(fontsize=7, title=seeds_txt, title_fontsize=7)
    fig.suptitle("C-PI² sweep on pushing: learning curves")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "learning_curves.png"), dpi=110)

    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    for o in others:
        ts = sorted((t for t in table if _others_label(t["values"], varying, axis) == o),
                    key=lambda t: t["values"][axis])
        x = np.asarray([t["values"][axis] for t in ts], float)
        m = np.asarray([t["cost_mean"] for t in ts])
        ax.plot(x, m, "o-", color=colour[o], label=o)
        if n > 1:
            ci = np.asarray([t["cost_ci95"] for t in ts])
            ax.fill_between(x, m - ci, m + ci, color=colour[o], alpha=0.2)
        for t in ts:
            ax.scatter([t["values"][axis]] * len(t["final_cost"]), t["final_cost"], s=8,
                       color=colour[o], alpha=0.5)
    if _log_worthy([t["values"][axis] for t in table]):
        ax.set_xscale("log")
    if _log_worthy([c for t in table for c in t["final_cost"]]):
        ax.set_yscale("log")
    unit = {"xi_x": " [m]", "h_lambda": "", "decay": "", "p_factor": ""}.get(axis, "")
    what = "1 random seed, no CI" if n == 1 else f"mean ± 95 % CI over {n} random seeds"
    ax.set(xlabel=axis + unit, ylabel="final cost S(τ₀) (noise-free policy)", title=f"final cost: {what}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "final_cost.png"), dpi=110)


def print_summary(summary: dict, out: str) -> None:
    b, rob = summary["best"], summary["best_robustness"]
    t = summary["timing_s"]
    n = summary["n_seeds"]
    spread = (f"± {rob['cost_ci95']:.3g} (95 % CI), std {rob['cost_std_over_seeds']:.3g} over random seeds, "
              f"worst random seed {rob['worst_seed_cost']:.4g}, rank per random seed {rob['rank_per_seed']}"
              if n > 1 else "(1 random seed: no spread)")
    print(f"sweep: {summary['n_learners']} learners ({summary['n_settings']} settings x "
          f"{n} random seed{'s' if n != 1 else ''}) on {summary['devices']['n_devices']} "
          f"{summary['devices']['backend']} device(s), {t['total_s']:.0f} s total")
    print(f"best setting {b['swept'] or '(base)'}: final cost {b['cost_mean']:.4g} {spread}, "
          f"improvement {b['improvement_mean']:.2f}x; window |v - v_target| {b['window_speed_err_initial']:.4f} -> "
          f"{b['window_speed_err_mean']:.4f} m/s; the box ends {b['box_dist_mean']:.3f} m from its goal on average, "
          f"{b['n_box_short']} learner(s) more than {BOX_SHORT} m short")
    r = summary["most_robust_worst_case"]
    print(f"lowest worst-random-seed cost: {r['swept'] or '(base)'} ({r['worst_seed_cost']:.4g}). Wrote {out}")
