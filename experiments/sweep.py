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

Outputs in `--out` (`experiments.sweep_report`): results.csv (one row per learner and
update, plus a `final` row per learner for the final policy), learning_curves.png,
final_cost.png, summary.json, config.json and the checkpoint.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import sys
import time

import numpy as np

from experiments import inputs, push
from experiments.sweep_report import print_summary, write_outputs

SWEEPABLE = push.SWEEPABLE
TOP_KEYS = ("base", "grid", "settings", "seeds")
# a sweep compares settings with each other, and its twins would more than double its time: off unless
# `--ablation true` (push, whose claims need them, keeps them on)
ABLATION_DEFAULT = False
# what a sweep writes into its folder
OUTPUTS = ("results.csv", "summary.json", "config.json", "learning_curves.png", "final_cost.png", inputs.CKPT)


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
        """The PushConfig of one setting (base + setting), validated; the attractor-only twins off unless the
        base turns them on (`ABLATION_DEFAULT`)."""
        d = {"ablation": ABLATION_DEFAULT, **self.base}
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
        seeds = self.seed_list()  # the number of learners before any setting is listed
        inputs.check_learners(len(self.settings) if self.settings is not None else inputs.grid_size(self.grid),
                              len(seeds) if isinstance(seeds, (list, tuple)) else 1, where="sweep config: ")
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

    def ablation_settings(self) -> list[dict]:
        """The attractor-only twins (p_factor 0) of the settings that explore stiffness, where the base's
        `ablation` is on and the sweep does not already hold the twin; learned beside the others."""
        if not self.push_config().ablation:
            return []
        held = {json.dumps(self._twin_key(s), sort_keys=True) for s in self.setting_list()
                if self.push_config(s).p_factor == 0}
        out = []
        for s in self.setting_list():
            if self.push_config(s).p_factor == 0:
                continue
            key = json.dumps(self._twin_key(s), sort_keys=True)
            if key not in held:
                held.add(key)
                out.append({**{k: v for k, v in s.items() if k != "noise_model"}, "p_factor": 0.0})
        return out

    def _twin_key(self, setting: dict) -> dict:
        """What an attractor-only twin shares with a setting: every swept value but p_factor and the noise
        model (with p_factor 0 no stiffness noise is drawn)."""
        pc = self.push_config(setting)
        return {k: getattr(pc, k) for k in SWEEPABLE if k not in ("p_factor", "noise_model")}

    def twins(self) -> list:
        """Per setting of `all_settings`: the index of its attractor-only twin, None where it explores no
        stiffness or is a twin itself (one pass over the settings)."""
        settings = self.all_settings()
        cfgs = [self.push_config(s) for s in settings]
        keys = [json.dumps(self._twin_key(s), sort_keys=True) for s in settings]
        zero = {keys[i]: i for i, c in reversed(list(enumerate(cfgs))) if c.p_factor == 0}  # the first one wins
        n = len(self.setting_list())
        return [zero.get(keys[j]) if j < n and cfgs[j].p_factor > 0 else None for j in range(len(settings))]

    def twin_of(self, j: int) -> int | None:
        """Index (into `all_settings`) of setting j's attractor-only twin (`twins`)."""
        return self.twins()[j]

    def all_settings(self) -> list[dict]:
        """The sweep's settings, then their attractor-only twins (`ablation_settings`)."""
        return self.setting_list() + self.ablation_settings()

    def learners(self) -> list[dict]:
        """One label per learner: learner index, setting index, seed and every swept value.

        Settings index `all_settings`: the swept ones first, then the attractor-only twins
        (label "ablation" true).
        """
        out = []
        n_swept = len(self.setting_list())
        for j, s in enumerate(self.all_settings()):
            pc = self.push_config(s)
            for seed in self.seed_list():
                lab = {"learner": len(out), "setting": j, "seed": int(seed), "ablation": j >= n_swept}
                lab.update({k: getattr(pc, k) for k in SWEEPABLE})
                out.append(lab)
        return out

    def hash_dict(self) -> dict:
        """What the results depend on (hashed into the checkpoint)."""
        return {"kind": "sweep", "base": self.push_config().to_dict() | {"seeds": None},
                "settings": self.setting_list(), "seeds": list(self.seed_list())}


EXAMPLES = """examples:
  saphari-jax sweep --xi-x 0.01 0.02 0.04 --seeds 0 1 2
      3 noise levels x 3 random seeds = 9 learners side by side, into results/sweep
  saphari-jax sweep --xi-x 0.01 0.04 --p-factor 0.01 0.02
      every combination: 4 settings x 5 random seeds
  saphari-jax sweep --xi-x 0.01 0.04 --p-factor 0.01 0.02 --zip
      in pairs: (0.01, 0.01) and (0.04, 0.02)
  saphari-jax sweep --xi-x 0.01 0.02 --seeds 0 1 --rollouts 15 --out results/try_sweep
      a quick try (about a minute)
  saphari-jax sweep --print-config --xi-x 0.01 0.02 > sweep.json
  saphari-jax sweep --config sweep.json --out results/mine
      edit the sweep in a file, then run it
  saphari-jax sweep --resume
      continue an interrupted sweep in results/sweep
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="results/sweep", help="results folder (default: %(default)s)")
    p.add_argument("--config", metavar="FILE", help="JSON file of the sweep: an object with \"base\" (settings "
                   "as for push --config), \"grid\" (lists of values to cross) or \"settings\" (a list of "
                   "settings), and \"seeds\"; --print-config shows one")
    push.add_config_flags(p, axes=True)  # push's flags; the swept fields take one or more values
    for a in p._actions:  # a sweep's own default
        if a.dest == "ablation":
            a.help = a.help.replace("(default true)", f"(default {str(ABLATION_DEFAULT).lower()} in a sweep)")
    p.add_argument("--zip", action="store_true",
                   help="pair the swept values in order (the first of each, the second of each, ...) instead "
                        "of trying every combination")
    p.add_argument("--base", action="append", default=[], metavar="KEY=JSON",
                   help="set one setting of every learner, its value as JSON, e.g. --base demo_t_move=0.8 "
                        "(give it once per setting)")
    push.add_folder_arguments(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--print-config", action="store_true",
                   help="print the sweep this run would do, as JSON for --config, and exit")
    p.add_argument("--cpu-devices", type=int, metavar="N",
                   help="split the CPU into N devices, to try the spreading of learners over devices")
    p.add_argument("--distributed", action="store_true",
                   help="one sweep over several machines: one process per machine, started on each")
    p.add_argument("--coordinator", metavar="HOST:PORT",
                   help="with --distributed: the address of process 0 (default: found from the cluster's "
                        "environment)")
    p.add_argument("--num-processes", type=int, metavar="N", help="with --distributed: how many processes")
    p.add_argument("--process-id", type=int, metavar="I", help="with --distributed: this process's number, from 0")
    p.epilog = EXAMPLES
    p.formatter_class = argparse.RawDescriptionHelpFormatter


def config_from_args(args) -> SweepConfig:
    """The --config file (or an empty sweep), then the flags: base fields, grid axes, seeds; validated.

    A swept field's flag (`--xi-x 0.01 0.02`) is a grid axis; any other PushConfig flag sets
    the base; `--seeds` sets the sweep's seeds.
    """
    d = inputs.read_json_object(args.config, f"sweep keys {list(TOP_KEYS)}") if args.config is not None else {}
    cfg = SweepConfig.from_dict(d)
    flags = push.flag_values(args)
    seeds = flags.pop("seeds", None)
    axes = {k: list(flags.pop(k)) for k in SWEEPABLE if k in flags}
    check_overridden(cfg, flags, axes, seeds, args.config)
    if isinstance(cfg.base, dict):  # anything else is refused by validate
        base = dict(cfg.base)
        given = set()
        for item in args.base:
            if "=" not in item:
                raise inputs.InputError(f"--base {item!r} is out of range; allowed: KEY=JSON, e.g. --base "
                                        "demo_t_move=0.8", field="--base")
            k, v = item.split("=", 1)
            if k in given:
                raise inputs.InputError(f"--base {k}=... given twice; give each key once", field="--base")
            if k in axes or (k == "seeds" and seeds is not None) or k in flags:
                raise inputs.InputError(f"--base {item!r}: {k} is also set by its own flag on this command line; "
                                        "give it once", field="--base")
            given.add(k)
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


def check_overridden(cfg: SweepConfig, flags: dict, axes: dict, seeds, path) -> None:
    """Checks the values of the --config file that flags replace, as if no flag replaced them: a bad value
    in the file is refused even where the command line sets that field (`config.check`'s ranges)."""
    from saphari_jax import config

    where = f"sweep config {path!r}: "
    specs = config.settings(push.PushConfig)
    base = cfg.base if isinstance(cfg.base, dict) else {}
    replaced = [(f"base.{k}", k, base[k]) for k in [*flags, *axes] if k in base and k in specs]
    replaced += [(f"grid[{k!r}]", k, v) for k in axes if isinstance(cfg.grid, dict) and k in cfg.grid
                 for v in (cfg.grid[k] if isinstance(cfg.grid[k], (list, tuple)) else [cfg.grid[k]])]
    if seeds is not None and cfg.seeds is not None:
        replaced.append(("seeds", "seeds", list(cfg.seeds) if isinstance(cfg.seeds, tuple) else cfg.seeds))
    config.check_replaced(push.PushConfig, replaced, prefix=where)


@inputs.one_line_errors("sweep")
def main(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    check_device_flags(args.cpu_devices, args.distributed, args.coordinator, args.num_processes, args.process_id)
    if args.print_config:  # the file --config reads back; what it amounts to on stderr
        print(json.dumps(cfg.to_dict(), indent=1))
        print(f"sweep: {len(cfg.setting_list())} setting(s), {len(cfg.learners())} learner(s) with the "
              "attractor-only twins", file=sys.stderr)
        return 0
    from saphari_jax.engine import parallel

    with parallel.beating("sweep", enabled=args.no_progress):
        return run(cfg, args.out, resume=args.resume, progress=not args.no_progress,
                   plots=not args.no_plots, cpu_devices=args.cpu_devices,
                   distributed=args.distributed, coordinator=args.coordinator,
                   num_processes=args.num_processes, process_id=args.process_id, overwrite=args.overwrite)


def check_device_flags(cpu_devices=None, distributed=False, coordinator=None, num_processes=None, process_id=None):
    """Refuses device and multi-host flags out of range, or given without --distributed (one line)."""
    if not distributed:
        for flag, v in (("--coordinator", coordinator), ("--num-processes", num_processes), ("--process-id", process_id)):
            if v is not None:
                raise inputs.InputError(f"{flag} = {v!r} means something only with --distributed (a multi-host "
                                        "sweep); add --distributed or drop it", field=flag)
    for flag, v, lo, hi in (("--cpu-devices", cpu_devices, 1, 4096), ("--num-processes", num_processes, 1, 100_000),
                            ("--process-id", process_id, 0, (num_processes or 100_000) - 1)):
        if v is not None and not (inputs.is_int(v) and lo <= v <= hi):
            extra = f" (--num-processes is {num_processes})" if flag == "--process-id" and num_processes else ""
            raise inputs.InputError(f"{flag} = {v!r} is out of range; allowed: an int in [{lo}, {hi}]{extra}",
                                    field=flag)
    if process_id is not None and num_processes is None:
        raise inputs.InputError(f"--process-id = {process_id!r} needs --num-processes (this process's number is "
                                "one of 0 to N - 1); give both, or neither to take them from the cluster's "
                                "environment", field="--process-id")
    if coordinator is not None:
        check_coordinator(coordinator)


def check_coordinator(v) -> None:
    """Refuses a --coordinator that is not HOST:PORT (a host name, an IPv4 address or a bracketed IPv6 one,
    and a port in [1, 65535]) in one line."""
    import ipaddress
    import re

    allowed = "HOST:PORT with a host name or IP address and a port in [1, 65535], e.g. node0:1234"
    host, sep, port = str(v).rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            host = ""
    elif not re.fullmatch(r"[A-Za-z0-9]([A-Za-z0-9-]{0,62})(\.[A-Za-z0-9]([A-Za-z0-9-]{0,62}))*", host):
        host = ""
    if not sep or not host or len(host) > 253:
        raise inputs.InputError(f"--coordinator = {v!r}: no host; allowed: {allowed}", field="--coordinator")
    if not (port.isdigit() and 1 <= int(port) <= 65535):
        raise inputs.InputError(f"--coordinator = {v!r}: port {port!r} is out of range; allowed: {allowed}",
                                field="--coordinator")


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


def background(fn, *args):
    """Starts `fn(*args)` in a thread; returns `wait()`, which joins it and returns its result (or raises
    its exception)."""
    import threading

    box: dict = {}

    def work():
        try:
            box["result"] = fn(*args)
        except BaseException as e:  # handed to the caller of wait()
            box["error"] = e

    t = threading.Thread(target=work, daemon=True)
    t.start()

    def wait():
        t.join()
        if "error" in box:
            raise box["error"]
        return box["result"]

    return wait


def build_groups(cfg: SweepConfig):
    """One parallel.Group per noise model: its learners' states, cost weights, seeds, labels."""
    import jax

    from saphari_jax.engine import parallel
    from saphari_jax.engine.learn import make_update

    labels = cfg.learners()
    models = list(dict.fromkeys(lab["noise_model"] for lab in labels))
    stack = push.stack_host
    groups = []
    for model in models:
        labs = [lab for lab in labels if lab["noise_model"] == model]
        seeds = sorted({lab["seed"] for lab in labs})
        pc = dataclasses.replace(cfg.push_config({"noise_model": model}), seeds=tuple(seeds))
        env, basis, cost, learner, _, theta_b, _ = push.build(pc)
        dt = basis.h.dtype
        idx = np.asarray([seeds.index(lab["seed"]) for lab in labs])
        theta = jax.tree.map(lambda a: a[idx], theta_b)
        settings = cfg.all_settings()
        per_setting = {j: cfg.push_config(settings[j]) for j in sorted({lab["setting"] for lab in labs})}
        hyp = {j: c.hyper(dt) for j, c in per_setting.items()}
        wts = {j: push.make_weights(c, dt) for j, c in per_setting.items()}
        h = jax.tree.map(stack, *(hyp[lab["setting"]] for lab in labs))
        states = jax.vmap(learner.init, in_axes=(0, 0))(theta, h)
        w = jax.tree.map(stack, *(wts[lab["setting"]] for lab in labs))
        batched = None
        if pc.backend in ("native", "warp"):  # all S_g learners in one mujoco.rollout call (or Warp batch)
            from saphari_jax.engine import native

            if pc.varies:  # every learner in the varied scene (a sweep runs no deterministic control)
                var = push.variation(pc)._replace(scale=np.ones(len(labs)))
                batched = native.make_varied_update(learner, pc.physics_config(), basis, cost, var, engine=pc.backend)
            else:
                batched = native.make_native_update(learner, pc.physics_config(), basis, cost, batched=True,
                                                    engine=pc.backend)
        groups.append(parallel.Group(make_update(learner, env, basis, cost), states, w,
                                     [lab["seed"] for lab in labs], labs, batched_update=batched))
    return groups, pc


@inputs.releases_holds  # the folder prepare_folder holds is released when the run ends
def run(cfg: SweepConfig, out: str, resume: bool = False, progress: bool = True, plots: bool = True,
        cpu_devices=None, distributed=False, coordinator=None, num_processes=None,
        process_id=None, overwrite: bool = False, physics_check_failed: dict | None = None) -> int:
    """Runs the sweep and writes every output into `out`.

    A folder holding outputs is refused unless `resume` (continue the checkpoint there; a
    finished sweep only prints its summary) or `overwrite` (`inputs.prepare_folder`).
    """
    cfg.validate()
    check_device_flags(cpu_devices, distributed, coordinator, num_processes, process_id)
    n_learners = len(cfg.learners())
    notes = []  # lines printed once the folder is accepted (a refusal stays one line)
    if cfg.base.get("backend", "auto") == "auto":  # sharding over devices or processes needs MJX
        sharded = distributed or (cpu_devices or 1) > 1
        if sharded and cfg.push_config().varies:
            raise inputs.InputError(f"sweep: {'--distributed' if distributed else '--cpu-devices'} shards the sweep "
                                    "over JAX devices (MJX), which runs no varied scene; a varied sweep runs "
                                    "unsharded on native or warp (drop the flag, or the vary_* and perturb_force "
                                    "physics)")
        if sharded:
            backend = "mjx"
        else:
            choice = cfg.push_config().backend_choice(n_learners)
            backend = choice.backend
            if physics_check_failed is None:
                notes.append(f"sweep: backend auto -> {backend}: {choice.reason}")
        cfg = dataclasses.replace(cfg, base={**cfg.base, "backend": backend})
    if cfg.base.get("backend") in ("native", "warp") and (distributed or (cpu_devices or 1) > 1):
        raise ValueError(f"sweep: base.backend {cfg.base['backend']!r} runs outside JAX (MuJoCo C on CPU threads, or "
                         "MuJoCo Warp on one GPU); it cannot be sharded over devices or processes (drop "
                         "--cpu-devices / --distributed, or use mjx)")
    if cfg.base.get("backend") == "warp" and not push.warp_usable():
        new = push.fallback_from_warp("sweep", cfg.push_config(), n_learners, notes=notes)
        cfg = dataclasses.replace(cfg, base={**cfg.base, "backend": new.backend, "physics": new.physics})
    from saphari_jax.engine import parallel

    # devices start after the folder checks, except where a multi-process run must start them
    # to know its devices; fake CPU devices (--cpu-devices) never take the GPU preset
    mesh = init_devices(cpu_devices, distributed, coordinator, num_processes, process_id) if distributed else None
    if not cpu_devices:
        resolved = cfg.push_config().resolved(n_learners)  # the GPU preset, where it applies
        if resolved.physics != cfg.push_config().physics:
            cfg = dataclasses.replace(cfg, base={**cfg.base, "physics": resolved.physics})
    hcfg = cfg.hash_dict()
    n_tells = cfg.push_config().n_tells
    if mesh is not None:  # a multi-host run: only process 0 holds and writes the folder
        import jax

        writer = jax.process_index() == 0
    else:
        writer = True
    resume_from = inputs.prepare_folder(out, hcfg, resume, overwrite, OUTPUTS,  # before any compile
                                        n_learners=len(cfg.learners()), n_tells=n_tells, writer=writer)
    for line in notes if writer else ():
        print(line, file=sys.stderr)
    if resume and resume_from is None:
        print(f"sweep: --resume: {out} holds no checkpoint; starting a new run", file=sys.stderr)
    if resume_from is not None and inputs.updates_done(resume_from) == n_tells:
        try:
            with open(os.path.join(out, "summary.json")) as fh:
                summary = json.load(fh)
        except (OSError, ValueError):  # no summary yet: the final evaluation below writes it
            summary = None
        if isinstance(summary, dict):
            from saphari_jax.engine import checkpoint

            inputs.check_record(out, "summary.json", summary, checkpoint.read(resume_from)[1])
            print(f"sweep: the sweep in {out} finished earlier ({n_tells} updates); its summary:")
            print_summary(summary, out, wrote=False)
            return 0
    t_start = time.perf_counter()
    if mesh is None:
        mesh = init_devices(cpu_devices, distributed, coordinator, num_processes, process_id)
    import jax

    check = physics_check_failed  # the GPU preset's failed check, where this run is its fallback
    checking = None
    if cfg.push_config().checks_physics() and resume_from is None:
        # the check runs beside the learners' build: its MuJoCo Warp or MJX compile overlaps theirs
        checking = background(push.physics_check, cfg.push_config())

    writer = jax.process_index() == 0
    if writer:
        os.makedirs(out, exist_ok=True)
    parallel.phase(f"building the learners ({cfg.base.get('backend')} backend)"
                   + (" and checking the physics against MuJoCo C float64" if checking else ""))
    groups, pc = build_groups(cfg)
    if checking is not None:
        parallel.phase("checking the physics against MuJoCo C float64")
        check = checking()
        if not check["pass"]:
            print(push.preset_fallback_note("sweep", check), file=sys.stderr)
            base = push.fallback_config(cfg.push_config(), n_learners).to_dict()
            cfg = dataclasses.replace(cfg, base={**cfg.base, "physics": base["physics"], "backend": base["backend"],
                                                 "gpu_preset": base["gpu_preset"]})
            return run(cfg, out, False, progress, plots, cpu_devices, distributed, coordinator, num_processes,
                       process_id, overwrite, physics_check_failed=check)
    t_build = time.perf_counter() - t_start
    native = pc.backend in ("native", "warp")  # host-side updates: plain arrays, no device sharding
    _, rows, timing = parallel.run_groups(groups, pc.n_tells, os.path.join(out, inputs.CKPT),
                                          inputs.run_meta(hcfg, pc.n_tells), resume_from, progress,
                                          mesh=None if native else mesh, final_eval=True)
    rows.sort(key=lambda r: (r["learner"], r["tell"]))
    timing.update(build_s=t_build, total_s=time.perf_counter() - t_start)
    devices = {"backend": jax.default_backend(), "n_devices": jax.device_count(),
               "n_processes": jax.process_count(),
               "device_kind": jax.devices()[0].device_kind}
    if writer:
        parallel.phase("writing the outputs")
        summary = write_outputs(out, cfg, rows, timing, devices, plots, physics_check=check)
        print_summary(summary, out)
    return 0
