"""Input checks shared by the experiments: config fields, JSON config files, results folders.

Every refusal is an `InputError` (a ValueError) whose message is one line naming the
field, the value and what is allowed, e.g. ``total_rollouts = 20.0 is out of range;
allowed: ...``. `one_line_errors` turns it into the command line's answer: that line on
stderr and exit code 2 (Ctrl-C: one line, exit code 130). All checks run on the host
before any model is built or compiled.

A results folder is held by the run writing it (`hold_folder`): a lock file (`LOCK`) made
atomically in the folder records the holder's host, pid and start time, and a second run
into a held folder is refused naming the holder. A lock left by a process that no longer
runs on this host is taken over with a one-line note; one from another host is refused
(remove the file once that run is gone). Only the writing process of a multi-host run
(process 0, on a shared file system) holds the folder. The hold ends when the run ends:
normally, by an error or by Ctrl-C.
"""

from __future__ import annotations

import atexit
import contextlib
import datetime
import errno
import fnmatch
import functools
import hashlib
import json
import math
import os
import socket
import stat
import sys
import time
import uuid

import numpy as np

from saphari_jax.config import (MAX_LEARNERS, InputError, is_int, is_real, json_kind as _json_kind,  # noqa: F401
                                short_repr)

CKPT = "checkpoint.npz"  # a run's checkpoint in its results folder
LOCK = ".saphari-lock.json"  # the lock file of a held results folder
EXIT_REFUSED = 2  # exit code of a refused input (argparse's own)
EXIT_INTERRUPTED = 130  # exit code after Ctrl-C (128 + SIGINT, the shell's)
EXIT_NO_ROOM = 1  # exit code when a write fails for want of room or permission (a full disk, a read-only folder)
# the errors of a write that the machine refused, not the program: one line, never a traceback
NO_ROOM = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG)
MAX_SEED = 10**9  # random seeds stay int32 (the demonstrations draw from 10000 + seed)
MAX_CONFIG_BYTES = 1_000_000  # largest --config file
MAX_CONFIG_DEPTH = 16  # deepest nesting of objects and lists in a --config file
KERNEL_FOLDERS = ("/proc", "/sys", "/dev")  # never a results folder (/dev/shm excepted)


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
        """A non-empty list of at most `MAX_LEARNERS` distinct non-negative ints (one learner's seed each)."""
        v = getattr(self.obj, name)
        ok = (isinstance(v, (list, tuple)) and 0 < len(v) <= MAX_LEARNERS
              and all(is_int(s) and 0 <= s <= MAX_SEED for s in v) and len(set(v)) == len(v))
        self.check(name, ok, f"a non-empty list of at most {MAX_LEARNERS} distinct ints in [0, {MAX_SEED}]")


def check_learners(n_settings: int, n_seeds: int, where: str = "") -> None:
    """Refuses a run of more than `MAX_LEARNERS` learners (settings x seeds), before any is listed."""
    n = n_settings * n_seeds
    if n > MAX_LEARNERS:
        raise InputError(f"{where}{n_settings} setting(s) x {n_seeds} seed(s) = {n} learners; allowed: at most "
                         f"{MAX_LEARNERS} in one run (split it over several --out folders)")


def grid_size(grid: dict) -> int:
    """Settings a cartesian grid of lists holds (computed, never listed)."""
    return math.prod(len(v) for v in grid.values() if isinstance(v, (list, tuple)))


def one_line_errors(command: str):
    """Decorates an experiment's `main(args) -> int`: a ValueError becomes one line on stderr, exit 2.

    Every refusal of a value in this code base is a ValueError naming the value (the
    experiments' `InputError`, the envs' and the maths' own checks), so none shows a
    traceback; a write the machine refuses (a full disk, a folder made read-only: `NO_ROOM`)
    prints one line saying what the checkpoint holds (`no_room_line`) and returns 1; other
    exceptions (bugs) still show theirs. Ctrl-C prints one line
    saying what the checkpoint holds (`interrupted_line`) and returns 130. Folders this
    call came to hold are released when it returns (`releases_holds`).
    """
    def wrap(main):
        @functools.wraps(main)
        @releases_holds
        def run(args) -> int:
            before = set(_HELD)
            try:
                return main(args)
            except ValueError as e:
                print(f"saphari-jax {command}: error: {' '.join(str(e).split())}", file=sys.stderr)
                return EXIT_REFUSED
            except KeyboardInterrupt as e:
                held = getattr(e, "held", None) or [h for k, h in _HELD.items() if k not in before]
                print(f"saphari-jax {command}: {interrupted_line(e, held)}", file=sys.stderr)
                return EXIT_INTERRUPTED
            except OSError as e:
                if isinstance(e, BrokenPipeError):
                    return _quiet_pipe()
                if e.errno not in NO_ROOM:
                    raise
                held = getattr(e, "held", None) or [h for k, h in _HELD.items() if k not in before]
                print(f"saphari-jax {command}: error: {no_room_line(e, held)}", file=sys.stderr)
                return EXIT_NO_ROOM
        return run
    return wrap


def _quiet_pipe() -> int:
    """stdout closed early (`| head`): stop quietly, as the shell's tools do."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 141  # 128 + SIGPIPE


def no_room_line(e: OSError, held=()) -> str:
    """The line a write refused by the machine prints: what failed, and what the checkpoint holds."""
    what = f"cannot write {e.filename}" if e.filename else "a write failed"
    line = f"{what} ({e.strerror or e})"
    for h in held:
        path = os.path.join(h.folder, CKPT)
        if h.checkpointed and os.path.isfile(path):
            try:
                n = updates_done(path)
            except ValueError:
                break
            return (f"{line}; the checkpoint {path} is intact ({n} update(s)): make room or fix the folder, then "
                    "--resume completes the run")
    return line


def releases_holds(fn):
    """Decorates a run function: the folders it came to hold (`prepare_folder`, `guard_outputs`) are
    released when it returns, raises or is interrupted; folders held before the call stay held."""
    @functools.wraps(fn)
    def call(*args, **kwargs):
        before = set(_HELD)
        try:
            return fn(*args, **kwargs)
        except (KeyboardInterrupt, OSError) as e:  # `interrupted_line` and `no_room_line` describe the folders
            if not getattr(e, "held", None):
                e.held = [h for k, h in _HELD.items() if k not in before]
            raise
        finally:
            for k in [k for k in _HELD if k not in before]:
                _release(k)
    return call


def interrupted_line(e: BaseException, held=()) -> str:
    """The line Ctrl-C prints: how many updates the checkpoint holds and what --resume does.

    `e` is the KeyboardInterrupt (`parallel.Interrupted` carries `done` and `total`);
    `held`: the folders held, whose checkpoint a plain interrupt describes.
    """
    done, total = getattr(e, "done", None), getattr(e, "total", None)
    if done is not None and total is not None:
        if done == 0:
            return f"interrupted during update 1 of {total}, before the first checkpoint; nothing to resume"
        if done >= total:
            return (f"interrupted after update {done} of {total}, the last; the checkpoint is intact, --resume "
                    "writes the results")
        return f"interrupted after update {done} of {total}; the checkpoint is intact, --resume continues"
    for h in held:
        path = os.path.join(h.folder, CKPT)
        if h.checkpointed and os.path.isfile(path):
            return f"interrupted; the checkpoint {path} is intact, --resume continues"
    return "interrupted"


def read_json_object(path: str, what: str) -> dict:
    """The JSON object in file `path` (`what` names its fields in the messages).

    Refused in one line: a file that cannot be read or is not a file (a FIFO is read, never
    waited on at open), more than `MAX_CONFIG_BYTES`, nesting deeper than
    `MAX_CONFIG_DEPTH`, invalid JSON, a key given twice in one object, and anything but an
    object at the top level.
    """
    where = f"--config {path!r}"
    text = _read_config(path, where)

    def unique(pairs):
        d = {}
        for k, v in pairs:
            if k in d:
                raise InputError(f"{where} gives the key {k!r} twice in one object; allowed: each key once",
                                 field="--config")
            d[k] = v
        return d

    too_deep = f"; allowed: at most {MAX_CONFIG_DEPTH}"
    try:
        d = json.loads(text, object_pairs_hook=unique)
    except InputError:
        raise
    except RecursionError:  # deeper than the parser's own limit
        raise InputError(f"{where} nests objects and lists too deep to read{too_deep}", field="--config") from None
    except ValueError as e:  # JSONDecodeError, an int of too many digits
        raise InputError(f"{where} is not valid JSON ({' '.join(str(e).split())})", field="--config") from None
    depth = _json_depth(d)
    if depth > MAX_CONFIG_DEPTH:
        raise InputError(f"{where} nests objects and lists {depth} deep{too_deep}", field="--config")
    if not isinstance(d, dict):
        raise InputError(f"{where} holds {_json_kind(d)} at the top level; allowed: an object "
                         f"of {what}", field="--config")
    return d


def _read_config(path: str, where: str) -> str:
    try:
        st = os.stat(path)
        if stat.S_ISDIR(st.st_mode):
            raise IsADirectoryError(21, "it is a folder")
        if not (stat.S_ISREG(st.st_mode) or stat.S_ISFIFO(st.st_mode)):
            raise InputError(f"{where} is not a file; allowed: a JSON file", field="--config")
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # a FIFO without a writer does not block here
        try:
            os.set_blocking(fd, True)
            with os.fdopen(fd, "rb", closefd=False) as f:
                raw = f.read(MAX_CONFIG_BYTES + 1)
        finally:
            os.close(fd)
        if len(raw) > MAX_CONFIG_BYTES:
            size = f"{st.st_size / 1e6:.1f} MB" if stat.S_ISREG(st.st_mode) else f"over {MAX_CONFIG_BYTES} bytes"
            raise InputError(f"{where} is {size}; allowed: at most {MAX_CONFIG_BYTES // 1_000_000} MB",
                             field="--config")
        return raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{where}: cannot read it ({getattr(e, 'strerror', None) or e})",
                         field="--config") from None


def _json_depth(v) -> int:
    """Deepest nesting of objects and lists in a parsed JSON value (walked without recursion)."""
    deepest, todo = 0, [(v, 1)]
    while todo:
        v, d = todo.pop()
        if isinstance(v, (dict, list)):
            deepest = max(deepest, d)
            todo += [(x, d + 1) for x in (v.values() if isinstance(v, dict) else v)]
    return deepest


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
    real = os.path.realpath(out)
    for top in KERNEL_FOLDERS:
        if (real == top or real.startswith(top + "/")) and not (real + "/").startswith("/dev/shm/"):
            raise InputError(f"--out {out!r} lies under {top}, a kernel file system; allowed: a folder on a disk",
                             field="--out")
    probe = os.path.abspath(out)
    while not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        raise InputError(f"--out {out!r} cannot be made: {probe!r} is not a folder", field="--out")
    if not os.access(probe, os.W_OK | os.X_OK):
        where = "" if probe == os.path.abspath(out) else f" ({probe!r}, where it would be made)"
        raise InputError(f"--out {out!r} is not writable{where}", field="--out")


class Hold:
    """This process's hold of a results folder: its lock file, its token, the folders it made."""

    def __init__(self, folder: str, lock: str, token: str, made: list):
        self.folder, self.lock, self.token, self.made = folder, lock, token, made
        self.pid = os.getpid()
        self.checkpointed = False  # the folder is a checkpointed run's (`prepare_folder`)


_HELD: dict[str, Hold] = {}  # real path of a folder -> this process's hold of it


def _key(out: str) -> str:
    return os.path.realpath(out)


def is_held(out: str) -> bool:
    """Whether this process holds the folder `out`."""
    return _key(out) in _HELD


@contextlib.contextmanager
def hold_folder(out: str, writer: bool = True):
    """Holds the results folder `out` for the block (making it if need be), then releases it.

    Refuses (`InputError`) a folder another live run holds. Nested holds of one folder in
    one process are one hold; `writer=False` (a process of a multi-host run other than
    process 0) holds nothing. A folder the hold made is removed again if it is left empty.
    """
    if writer:
        check_writable(out)
    took = _acquire(out, writer)
    try:
        yield
    finally:
        if took:
            _release(_key(out))


def _acquire(out: str, writer: bool = True) -> bool:
    """Takes the lock of `out` unless this process holds it already; returns whether it took it."""
    key = _key(out)
    if not writer or key in _HELD:
        return False
    made = []
    probe = os.path.abspath(out)
    while not os.path.isdir(probe):
        made.append(probe)
        probe = os.path.dirname(probe)
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as e:
        raise InputError(f"--out {out!r} cannot be made ({e.strerror or e})", field="--out") from None
    made.reverse()  # outermost first
    lock = os.path.join(out, LOCK)
    host, pid = socket.gethostname(), os.getpid()
    token = uuid.uuid4().hex
    record = {"host": host, "pid": pid, "since": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
              "argv": sys.argv[1:], "token": token}
    try:
        for _ in range(100):
            try:
                fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                text, holder = _read_lock(lock)
                if text is None:
                    continue  # released meanwhile
                if not _stale(holder, host, key):
                    gone = "" if holder.get("host") == host else f" (once that run is gone, remove {lock})"
                    raise InputError(f"results folder {out!r} is held by another run ({_holder(holder)}); wait "
                                     f"for it to end or choose another --out{gone}", field="--out")
                print(f"saphari-jax: note: results folder {out!r} was held by a run that no longer runs "
                      f"({_holder(holder)}); taking it over", file=sys.stderr)
                _take_over(lock, text)
                continue
            with os.fdopen(fd, "w") as f:
                json.dump(record, f)
                f.flush()
                os.fsync(f.fileno())
            _HELD[key] = Hold(out, lock, token, made)
            return True
        raise InputError(f"results folder {out!r}: its lock {lock} keeps changing; choose another --out",
                         field="--out")
    except BaseException:
        _remove_empty(made)
        raise


def _read_lock(lock: str):
    """(text, holder dict) of a lock file; (None, None) once it is gone. A lock being written is waited for."""
    text = ""
    for _ in range(40):  # the holder writes its record right after making the file
        try:
            with open(lock) as f:
                text = f.read()
        except FileNotFoundError:
            return None, None
        except OSError:
            break
        try:
            holder = json.loads(text)
            if isinstance(holder, dict):
                return text, holder
        except ValueError:
            pass
        time.sleep(0.025)
    return text, {}


def _holder(h: dict) -> str:
    if not h:
        return "a lock file this program did not write"
    return f"pid {h.get('pid')} on host {h.get('host')}, since {h.get('since')}"


def _stale(h: dict, host: str, key: str) -> bool:
    """A lock of this host whose process no longer runs (or a lock of this pid this process does not hold)."""
    pid = h.get("pid")
    if h.get("host") != host or not is_int(pid) or pid <= 0:
        return False
    if pid == os.getpid():
        return key not in _HELD
    from saphari_jax.engine import checkpoint

    return not checkpoint.alive(pid)


def _take_over(lock: str, stale: str) -> None:
    """Removes a stale lock, unless another run replaced it meanwhile (then it is put back)."""
    aside = f"{lock}.{os.getpid()}.stale"
    try:
        os.rename(lock, aside)
    except FileNotFoundError:
        return
    try:
        with open(aside) as f:
            moved = f.read()
    except OSError:
        moved = None
    if moved != stale:  # a live run's fresh lock: back into place
        try:
            os.link(aside, lock)
        except OSError:
            pass
    os.remove(aside)


def _release(key: str) -> None:
    h = _HELD.pop(key, None)
    if h is None or h.pid != os.getpid():  # (a forked child does not release its parent's hold)
        return
    try:
        with open(h.lock) as f:
            mine = json.load(f).get("token") == h.token
    except (OSError, ValueError, AttributeError):
        mine = False
    if mine:
        try:
            os.remove(h.lock)
        except FileNotFoundError:
            pass
    _remove_empty(h.made)


def _remove_empty(made) -> None:
    for d in reversed(made):
        try:
            os.rmdir(d)
        except OSError:  # not empty (or gone): kept
            break


@atexit.register
def _release_all() -> None:
    for k in list(_HELD):
        _release(k)


def guard_outputs(out: str, outputs, overwrite: bool, writer: bool = True) -> None:
    """Holds `out` and refuses it if it holds any of `outputs` (glob patterns) unless `overwrite`.

    For experiments without a checkpoint (toy, modulation): their outputs are never replaced
    silently; with `overwrite` they are removed. The hold lasts until the call decorated
    with `releases_holds` (`one_line_errors` is one) or the `hold_folder` block around it ends.
    """
    check_writable(out)
    took = _acquire(out, writer)
    try:
        found = matching(out, outputs)
        _plain_files(out, found)
        found += _other_outputs(out, found, overwrite)
        if found and not overwrite:
            raise InputError(f"results folder {out!r} already holds outputs ({_names(found)}); pass --overwrite "
                             "to replace them or choose another --out", field="--out")
        if writer:
            remove(out, found)
    except BaseException:
        if took:
            _release(_key(out))
        raise


RUN_COMMANDS = ("toy", "push", "modulation", "sweep")  # the commands writing a results folder (their OUTPUTS)


def all_outputs() -> tuple:
    """The glob patterns of every file any command writes into its results folder."""
    import importlib

    return tuple(dict.fromkeys(p for c in RUN_COMMANDS for p in importlib.import_module(f"experiments.{c}").OUTPUTS))


def _other_outputs(out: str, found, overwrite: bool) -> list[str]:
    """Outputs of another command's run in `out` (beyond `found`, this command's): with `overwrite` they
    are replaced along with it (returned), else refused, so that a folder never ends up half one run and
    half another. (A checkpoint there is judged by its own refusals first: `overwrite` is true then.)"""
    others = [n for n in matching(out, all_outputs()) if n not in found]
    _plain_files(out, others)
    if others and not overwrite:
        raise InputError(f"results folder {out!r} holds the outputs of another command's run ({_names(others)}); "
                         "pass --overwrite to replace all of them or choose another --out", field="--out")
    return others


def _names(found) -> str:
    return f"{', '.join(found[:4])}{', ...' if len(found) > 4 else ''}"


def _plain_files(out: str, found) -> None:
    """Refuses outputs that are folders (never removed, never written over)."""
    for n in found:
        p = os.path.join(out, n)
        if os.path.isdir(p) and not os.path.islink(p):
            raise InputError(f"results folder {out!r}: {n} is a folder where the run writes a file; move it "
                             "away or choose another --out", field="--out")


def remove(folder: str, names) -> None:
    for n in names:
        try:
            os.remove(os.path.join(folder, n))
        except FileNotFoundError:  # another process of a multi-host run removed it first
            pass


def config_hash(cfg: dict) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()[:16]


def run_meta(cfg: dict, n_tells: int | None = None) -> dict:
    """What a run's checkpoint records of it: its config (hash and fields) and its number of updates.

    `prepare_folder` names the fields where another run's config differs from this one's.
    """
    meta = {"config_hash": config_hash(cfg), "config": json.loads(json.dumps(cfg, sort_keys=True, default=str))}
    if n_tells is not None:
        meta["n_tells"] = int(n_tells)
    return meta


def config_diff(old, new, prefix: str = "") -> list[tuple[str, object, object]]:
    """(field, old value, new value) of every field where two config dicts differ (dotted names for nested ones)."""
    missing = "(not set)"
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new), key=str):
            out += config_diff(old.get(k, missing), new.get(k, missing), f"{prefix}{k}.")
        return out
    norm = lambda v: json.loads(json.dumps(v, sort_keys=True, default=str))  # noqa: E731 (tuples as lists)
    return [] if norm(old) == norm(new) else [(prefix[:-1], old, new)]


def _another_run(out: str, meta: dict, cfg: dict) -> str:
    """The refusal of a folder holding another run's checkpoint: its state and the fields that differ."""
    n_done, n_tells = meta.get("n_done"), meta.get("n_tells")
    state = ("" if not is_int(n_tells) or not is_int(n_done) else " (finished)" if n_done >= n_tells else
             f" (unfinished: {n_done} of {n_tells} updates)")
    old = meta.get("config")
    if not isinstance(old, dict):
        return f"results folder {out!r} holds the checkpoint of another run{state} (it does not record its config)"
    kinds = old.get("kind", "push"), cfg.get("kind", "push")
    if kinds[0] != kinds[1]:
        return f"results folder {out!r} holds another run{state}: a {kinds[0]}; this one is a {kinds[1]}"
    diff = config_diff(old, cfg)
    if not diff:
        return f"results folder {out!r} holds the checkpoint of another run{state}"

    def fields(i):
        return ", ".join(f"{d[0]}={short_repr(d[i], 40)}" for d in diff[:3])

    more = f" (and {len(diff) - 3} more field(s))" if len(diff) > 3 else ""
    return f"results folder {out!r} holds another run{state} with {fields(1)}; this one has {fields(2)}{more}"


def prepare_folder(out: str, cfg: dict, resume: bool, overwrite: bool = False, outputs=(CKPT,),
                   n_learners: int | None = None, n_tells: int | None = None, writer: bool = True) -> str | None:
    """Holds the results folder and checks it before any compile; returns the checkpoint to resume or None.

    Nothing is ever overwritten silently. Refuses (`InputError`) an `out` that is a
    file, not writable or held by another live run (`hold_folder`); a folder holding any of
    the run's `outputs` (glob patterns, the checkpoint among them) unless `resume` continues
    the checkpoint found there or `overwrite` is set; a checkpoint of another run (another
    config: the message names the fields that differ where the checkpoint records its
    config, `run_meta`), even with `resume`; and a damaged checkpoint (`verify_checkpoint`;
    `n_learners` and `n_tells`, where given, fix its row count and length). `overwrite`
    removes the outputs found. Once the folder is accepted, temporary files a killed
    checkpoint write left behind are removed. The hold lasts until the call decorated with
    `releases_holds` (`one_line_errors` is one) or the `hold_folder` block around it ends
    (at the latest, when the process exits); a refusal releases it at once. With
    `writer` False (not process 0 of a multi-host run) the folder is checked, not held,
    and nothing is removed.
    """
    check_writable(out)
    if resume and overwrite:
        raise InputError("--resume and --overwrite exclude each other: continue the run in "
                         f"{out!r} or replace it")
    took = _acquire(out, writer)
    try:
        path = _prepare(out, cfg, resume, overwrite, outputs, n_learners, n_tells, writer)
    except BaseException:
        if took:
            _release(_key(out))
        raise
    if _key(out) in _HELD:
        _HELD[_key(out)].checkpointed = True
    return path


def _prepare(out, cfg, resume, overwrite, outputs, n_learners, n_tells, writer) -> str | None:
    from saphari_jax.engine import checkpoint

    found = matching(out, outputs)
    path = os.path.join(out, CKPT)
    again = "; pass --overwrite to replace it or choose another --out"
    if os.path.lexists(path) and not os.path.isfile(path):
        raise InputError(f"results folder {out!r}: {CKPT} is not a file (a folder or a broken link); move it "
                         "away or choose another --out", field="--out")
    _plain_files(out, found)
    others = _other_outputs(out, found, overwrite or os.path.exists(path))
    if overwrite:
        if writer:
            remove(out, found + others)
    elif os.path.exists(path):
        try:
            arrays, meta = checkpoint.read(path)
        except ValueError as e:  # a foreign or damaged file is never overwritten either
            raise InputError(f"results folder {out!r}: {e}{again}") from None
        if meta.get("config_hash") != config_hash(cfg):
            raise InputError(_another_run(out, meta, cfg) + again)
        n_done = meta.get("n_done")
        if not resume:
            if is_int(n_done) and n_tells is not None and n_done >= n_tells:
                raise InputError(f"results folder {out!r} holds this run, finished ({n_done} updates); pass "
                                 "--resume to print its results, --overwrite to run it again, or choose another "
                                 "--out")
            of = f" of {n_tells}" if n_tells is not None else ""
            raise InputError(f"results folder {out!r} holds this run, unfinished ({n_done}{of} updates done); "
                             "--resume continues it, --overwrite starts it afresh, or choose another --out")
        try:
            verify_checkpoint(arrays, meta, n_learners, n_tells)
        except ValueError as e:
            raise InputError(f"results folder {out!r}: checkpoint {path} is damaged ({e}){again}") from None
        _other_outputs(out, found, False)  # this run's checkpoint beside another command's outputs
    elif found:
        raise InputError(f"results folder {out!r} holds the outputs of an earlier run ({_names(found)}) and no "
                         f"checkpoint to {'resume' if resume else 'continue'}; pass --overwrite to replace them "
                         "or choose another --out")
    if writer:
        checkpoint.remove_orphans(out)
    return path if os.path.exists(path) else None


# the learned parameters a checkpoint may hold: stiffness eigenvalues up to 10x the largest initial
# stiffness a config takes (`PushConfig.kappa_init`, 1e5 N/m; learning moves it by a few percent per
# update), attractors within 100 m of the origin (every task's workspace lies within 2 m of it)
MAX_STIFFNESS = 1e6  # N/m
MAX_ATTRACTOR = 100.0  # m


def verify_checkpoint(arrays: dict, meta: dict, n_learners: int | None = None, n_tells: int | None = None) -> None:
    """Raises ValueError unless a checkpoint's content is one a run of this module wrote.

    Learner states must be finite (the rollout buffer excepted: it keeps failed rollouts'
    infinite costs, marked invalid); `n_done` is an int in [1, n_tells] and `rows` holds
    `n_done` rows per learner; the learned parameters pass `check_learned` and every
    learner's update and rollout counts are those of `n_done` updates. Shapes and dtypes
    are checked against the learners' states when the run loads it (`checkpoint.load`).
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
    cfg = meta.get("config") if isinstance(meta.get("config"), dict) else {}
    cfg = cfg.get("base", cfg) if isinstance(cfg.get("base", cfg), dict) else {}  # a sweep's task config
    check_learned(arrays, n_basis=cfg.get("n_basis") if is_int(cfg.get("n_basis")) else None)
    k_, sigma = cfg.get("n_rollouts"), cfg.get("n_reuse")
    told = n_done * (k_ - sigma) if is_int(k_) and is_int(sigma) else None  # K - sigma new rollouts per update
    for k, a in arrays.items():
        if k.endswith(".n_updates") and a.size and not (np.all(a >= 0) and np.all(a <= n_done)):
            raise ValueError(f"{k} = {short_repr(a.tolist())} is out of range; allowed: ints in [0, {n_done}] "
                             f"after {n_done} update(s)")
        if k.endswith(".n_rollouts") and told is not None and not np.all(a == told):
            raise ValueError(f"{k} = {short_repr(a.tolist())}; allowed: {told} for every learner after {n_done} "
                             "update(s)")


def check_learned(arrays: dict, n_learners: int | None = None, n_basis: int | None = None) -> None:
    """Raises ValueError unless the learned parameters of a checkpoint (`.theta.*` of each group of
    learners) are CDMP parameters: theta_x (S, p, 3), theta_p (S, p, 3, 3) and kappa_v (S,) of a float
    dtype, finite, attractors within `MAX_ATTRACTOR`, stiffness symmetric positive-semidefinite with
    eigenvalues at most `MAX_STIFFNESS`, kappa_v >= 0."""
    from saphari_jax import _checks

    groups = sorted({k[:-len(".theta.theta_x")] for k in arrays if k.endswith(".theta.theta_x")})
    if not groups:
        raise ValueError("it holds no learned parameters (.theta.theta_x)")
    for g in groups:
        names = {n: f"{g}.theta.{n}" for n in ("theta_x", "theta_p", "kappa_v")}
        missing = [k for k in names.values() if k not in arrays]
        if missing:
            raise ValueError(f"it holds no {missing[0]}")
        tx, tp, kv = (arrays[names[n]] for n in ("theta_x", "theta_p", "kappa_v"))
        for k, a in zip(names.values(), (tx, tp, kv)):
            if not np.issubdtype(a.dtype, np.floating):
                raise ValueError(f"{k} has dtype {a.dtype}; allowed: a float dtype")
        s = tx.shape[0] if tx.ndim else 0
        p = n_basis if n_basis is not None else (tx.shape[1] if tx.ndim == 3 else None)
        want = {"theta_x": (s, p, 3), "theta_p": (s, p, 3, 3), "kappa_v": (s,)}
        for n, a in zip(want, (tx, tp, kv)):
            if a.shape != want[n] or (n_learners is not None and s != n_learners):
                shape = tuple(n_learners if n_learners is not None and i == 0 else d for i, d in enumerate(want[n]))
                raise ValueError(f"{names[n]} has shape {a.shape}; allowed: {shape} (learners, basis functions, "
                                 "dimensions)")
        for k, a in zip(names.values(), (tx, tp, kv)):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{k} holds {int(np.sum(~np.isfinite(a)))} non-finite value(s)")
        if np.max(np.abs(tx), initial=0.0) > MAX_ATTRACTOR:
            raise ValueError(f"{names['theta_x']} holds an attractor {float(np.max(np.abs(tx))):.3g} m from the "
                             f"origin; allowed: at most {MAX_ATTRACTOR:g} m")
        if np.min(kv, initial=0.0) < 0:
            raise ValueError(f"{names['kappa_v']} holds {float(np.min(kv)):.3g}; allowed: >= 0 N s/m")
        _checks.psd(names["theta_p"], tp)
        top = float(np.max(np.linalg.eigvalsh(0.5 * (tp + np.swapaxes(tp, -1, -2))), initial=0.0)) if tp.size else 0.0
        if top > MAX_STIFFNESS:
            raise ValueError(f"{names['theta_p']} holds a stiffness eigenvalue of {top:.3g} N/m; allowed: at most "
                             f"{MAX_STIFFNESS:g} N/m")


def checkpoint_record(out: str) -> dict:
    """What a results file (metrics.json, summary.json) records of the checkpoint in `out` it was written
    from: its digest and its config's hash (`check_record` compares them on every later load)."""
    from saphari_jax.engine import checkpoint

    meta = checkpoint.read(os.path.join(out, CKPT))[1]
    return {"digest": meta.get(checkpoint.DIGEST), "config_hash": meta.get("config_hash")}


def check_record(out: str, name: str, results: dict, meta: dict) -> None:
    """Refuses (`InputError`) the checkpoint of folder `out` (its `meta`) unless it is the one the results
    file `name` (its parsed object `results`) was written from: the same config, where the file records
    one, and the digest `checkpoint_record` put there. The message names what differs."""
    head = f"results folder {out!r}: {CKPT} does not belong to the run {name} records"
    old, new = results.get("config"), meta.get("config")
    if isinstance(old, dict) and isinstance(new, dict):
        diff = config_diff(old, new)
        if diff:
            shown = lambda i: ", ".join(f"{d[0]}={short_repr(d[i], 40)}" for d in diff[:3])  # noqa: E731
            more = f" (and {len(diff) - 3} more field(s))" if len(diff) > 3 else ""
            raise InputError(f"{head}: {name} has {shown(1)}, the checkpoint {shown(2)}{more}", field="--out")
    rec = results.get("checkpoint")
    digest = meta.get("digest")
    if not isinstance(rec, dict) or not isinstance(rec.get("digest"), str):
        raise InputError(f"{head}: {name} records no checkpoint digest (it was not written by this version); "
                         "pass --overwrite to run it again", field="--out")
    if rec["digest"] != digest:
        raise InputError(f"{head}: {name} records checkpoint digest {rec['digest'][:12]}..., the checkpoint has "
                         f"{str(digest)[:12]}... (another run's checkpoint, or one written after {name})",
                         field="--out")


def updates_done(path: str) -> int:
    """Updates a (verified) checkpoint holds."""
    from saphari_jax.engine import checkpoint

    return int(checkpoint.read(path)[1]["n_done"])
