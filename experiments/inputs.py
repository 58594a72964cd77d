"""Input checks shared by the experiments: config fields, JSON config files, results folders.

Every refusal is an `InputError` (a ValueError) whose message is one line naming the
field, the value and what is allowed, e.g. ``total_rollouts = 20.0 is out of range;
allowed: ...``. `one_line_errors` turns it into the command line's answer: that line on
stderr and exit code 2. All checks run on the host before any model is built or compiled.
"""

from __future__ import annotations

import fnmatch
import functools
import hashlib
import json
import os
import sys

import numpy as np

from saphari_jax.config import InputError, is_int, is_real, json_kind as _json_kind, short_repr  # noqa: F401

CKPT = "checkpoint.npz"  # a run's checkpoint in its results folder
EXIT_REFUSED = 2  # exit code of a refused input (argparse's own)
MAX_SEED = 10**9  # random seeds stay int32 (the demonstrations draw from 10000 + seed)


class Fields:
    """Checks the fields of a config object; messages read ``{prefix}{field} = value ...``.

    With `flags` the object is an argparse namespace and fields are named as flags
    (``--t-final = ...``).
    """

    def __init__(self, obj, prefix: str = "", flags: bool = False):
        self.obj, self.prefix, self.flags = obj, prefix, flags

    def refuse(self, name: str, allowed, value=None) -> None:
        value = getattr(self.obj, name) if value is None else value
        label = "--" + name.replace("_", "-") if self.flags else name
        raise InputError(f"{self.prefix}{label} = {short_repr(value)} is out of range; allowed: {allowed}",
                         field=name)

    def check(self, name: str, ok: bool, allowed) -> None:
        if not ok:
            self.refuse(name, allowed)

    def num(self, name: str, lo: float, hi: float, lo_open: bool = False, allowed: str | None = None) -> None:
        """A finite real number in [lo, hi] ((lo, hi] with lo_open)."""
        v = getattr(self.obj, name)
        ok = is_real(v) and (v > lo if lo_open else v >= lo) and v <= hi
        self.check(name, ok, allowed or f"a number in {'(' if lo_open else '['}{lo}, {hi}]")

    def integer(self, name: str, lo: int, hi: int, allowed: str | None = None) -> None:
        v = getattr(self.obj, name)
        self.check(name, is_int(v) and lo <= v <= hi, allowed or f"an int in [{lo}, {hi}]")

    def choice(self, name: str, options) -> None:
        v = getattr(self.obj, name)
        self.check(name, isinstance(v, str) and v in options, list(options))

    def flag(self, name: str) -> None:
        self.check(name, isinstance(getattr(self.obj, name), bool), "true or false")

    def seeds(self, name: str = "seeds") -> None:
        """A non-empty list of distinct non-negative ints (each one learner's random seed)."""
        v = getattr(self.obj, name)
        ok = (isinstance(v, (list, tuple)) and len(v) > 0 and all(is_int(s) and 0 <= s <= MAX_SEED for s in v)
              and len(set(v)) == len(v))
        self.check(name, ok, f"a non-empty list of distinct ints in [0, {MAX_SEED}]")


def one_line_errors(command: str):
    """Decorates an experiment's `main(args) -> int`: a ValueError becomes one line on stderr, exit 2.

    Every refusal of a value in this code base is a ValueError naming the value (the
    experiments' `InputError`, the envs' and the maths' own checks), so none shows a
    traceback; other exceptions (bugs, a full disk) still do.
    """
    def wrap(main):
        @functools.wraps(main)
        def run(args) -> int:
            try:
                return main(args)
            except ValueError as e:
                print(f"saphari-jax {command}: error: {' '.join(str(e).split())}", file=sys.stderr)
                return EXIT_REFUSED
        return run
    return wrap


def read_json_object(path: str, what: str) -> dict:
    """The JSON object in file `path` (`what` names its fields in the messages)."""
    try:
        with open(path) as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"--config {path!r}: cannot read it ({getattr(e, 'strerror', None) or e})",
                         field="--config") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"--config {path!r} is not valid JSON ({e})", field="--config") from None
    if not isinstance(d, dict):
        raise InputError(f"--config {path!r} holds {_json_kind(d)} at the top level; allowed: an object "
                         f"of {what}", field="--config")
    return d


def object_of(d, what: str, where: str = "") -> None:
    """Refuses a config `d` that is not a dict (a JSON object)."""
    if not isinstance(d, dict):
        raise InputError(f"{where}the config is {_json_kind(d)}; allowed: an object of {what}")


def unknown_keys(d: dict, allowed, what: str = "key", where: str = "", hint: str = "") -> None:
    """Refuses keys of `d` not in `allowed`: ``{where}unknown {what}(s) [...]{hint}; allowed: [...]``."""
    unknown = sorted(set(d) - set(allowed), key=str)
    if unknown:
        raise InputError(f"{where}unknown {what}(s) {unknown}{hint}; allowed: {sorted(allowed)}")


def matching(folder: str, patterns) -> list[str]:
    """Names in `folder` matching any of the glob `patterns` (sorted; [] if no folder)."""
    try:
        names = os.listdir(folder)
    except (FileNotFoundError, NotADirectoryError):
        return []
    return sorted(n for n in names if any(fnmatch.fnmatch(n, p) for p in patterns))


def check_writable(out: str) -> None:
    """Refuses an `--out` that is not a folder, or a folder (or, not there yet, its parent) we cannot write."""
    if not out:
        raise InputError("--out '' is out of range; allowed: a folder name", field="--out")
    if os.path.lexists(out) and not os.path.isdir(out):
        raise InputError(f"--out {out!r} exists and is not a folder; allowed: a folder (new or of this run)",
                         field="--out")
    probe = os.path.abspath(out)
    while not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        raise InputError(f"--out {out!r} cannot be made: {probe!r} is not a folder", field="--out")
    if not os.access(probe, os.W_OK | os.X_OK):
        where = "" if probe == os.path.abspath(out) else f" ({probe!r}, where it would be made)"
        raise InputError(f"--out {out!r} is not writable{where}", field="--out")


def guard_outputs(out: str, outputs, overwrite: bool) -> None:
    """Refuses a folder holding any of `outputs` (glob patterns) unless `overwrite`; with it, removes them.

    For experiments without a checkpoint (toy, modulation): their outputs are never replaced
    silently.
    """
    check_writable(out)
    found = matching(out, outputs)
    if found and not overwrite:
        raise InputError(f"results folder {out!r} already holds outputs ({', '.join(found[:4])}"
                         f"{', ...' if len(found) > 4 else ''}); pass --overwrite to replace them or choose "
                         "another --out", field="--out")
    remove(out, found)


def remove(folder: str, names) -> None:
    for n in names:
        try:
            os.remove(os.path.join(folder, n))
        except FileNotFoundError:  # another process of a multi-host run removed it first
            pass


def config_hash(cfg: dict) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()[:16]


def prepare_folder(out: str, cfg: dict, resume: bool, overwrite: bool = False, outputs=(CKPT,),
                   n_learners: int | None = None, n_tells: int | None = None) -> str | None:
    """Checks the results folder before any compile; returns the checkpoint to resume or None.

    Nothing is ever overwritten silently. Refuses (`InputError`) an `out` that is a
    file or not writable; a folder holding any of the run's `outputs` (glob patterns, the
    checkpoint among them) unless `resume` continues the checkpoint found there or
    `overwrite` is set; a checkpoint of another run (another config hash), even with
    `resume`; and a damaged checkpoint (`verify_checkpoint`; `n_learners` and `n_tells`, where
    given, fix its row count and length). `overwrite` removes the outputs found. Once the
    folder is accepted, temporary files a killed checkpoint write left behind are removed.
    """
    from saphari_jax.engine import checkpoint

    check_writable(out)
    if resume and overwrite:
        raise InputError("--resume and --overwrite exclude each other: continue the run in "
                                f"{out!r} or replace it")
    found = matching(out, outputs)
    path = os.path.join(out, CKPT)
    again = "; pass --overwrite to replace it or choose another --out"
    if overwrite:
        remove(out, found)
    elif os.path.exists(path):
        try:
            arrays, meta = checkpoint.read(path)
        except ValueError as e:  # a foreign or damaged file is never overwritten either
            raise InputError(f"results folder {out!r}: {e}{again}") from None
        if meta.get("config_hash") != config_hash(cfg):
            raise InputError(f"results folder {out!r} holds the checkpoint of another run (config hash "
                                    f"{meta.get('config_hash')} != {config_hash(cfg)}){again}")
        if not resume:
            raise InputError(f"results folder {out!r} already holds this run's checkpoint "
                                    f"({meta.get('n_done')} updates done); pass --resume to continue it, "
                                    "--overwrite to start afresh, or choose another --out")
        try:
            verify_checkpoint(arrays, meta, n_learners, n_tells)
        except ValueError as e:
            raise InputError(f"results folder {out!r}: checkpoint {path} is damaged ({e}){again}") from None
    elif found:
        raise InputError(f"results folder {out!r} holds the outputs of an earlier run "
                                f"({', '.join(found[:4])}{', ...' if len(found) > 4 else ''}) and no checkpoint "
                                f"to {'resume' if resume else 'continue'}; pass --overwrite to replace them or "
                                "choose another --out")
    checkpoint.remove_orphans(out)
    return path if os.path.exists(path) else None


def verify_checkpoint(arrays: dict, meta: dict, n_learners: int | None = None, n_tells: int | None = None) -> None:
    """Raises ValueError unless a checkpoint's content is one a run of this module wrote.

    Learner states must be finite (the rollout buffer excepted: it keeps failed rollouts'
    infinite costs, marked invalid); `n_done` is an int in [1, n_tells] and `rows` holds
    `n_done` rows per learner. Shapes and dtypes are checked against the learners' states
    when the run loads it (`checkpoint.load`).
    """
    for k, a in arrays.items():
        if np.issubdtype(a.dtype, np.floating) and ".buffer." not in k and not np.all(np.isfinite(a)):
            raise ValueError(f"{k} holds {int(np.sum(~np.isfinite(a)))} non-finite value(s)")
    n_done, rows = meta.get("n_done"), meta.get("rows")
    top = n_tells if n_tells is not None else float("inf")
    if not (isinstance(n_done, int) and not isinstance(n_done, bool) and 1 <= n_done <= top):
        raise ValueError(f"n_done = {n_done!r}; allowed: an int in [1, {top}]")
    if not (isinstance(rows, list) and all(isinstance(r, dict) for r in rows)):
        raise ValueError("its rows are not a list of objects")
    if n_learners is not None and len(rows) != n_done * n_learners:
        raise ValueError(f"{len(rows)} rows for {n_done} updates of {n_learners} learner(s); expected "
                         f"{n_done * n_learners}")


def updates_done(path: str) -> int:
    """Updates a (verified) checkpoint holds."""
    from saphari_jax.engine import checkpoint

    return int(checkpoint.read(path)[1]["n_done"])
