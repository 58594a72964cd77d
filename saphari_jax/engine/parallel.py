"""Runs S whole C-PI2 learners side by side, one batched jitted call per update.

Shared by `push` and `sweep`. The key of learner s at update n is
fold_in(key(seed_s), n), so a resumed run draws exactly the noise an uninterrupted run
would. After every update the learners' states and all finished result rows are written
to one atomic checkpoint; `resume=True` continues from it.

Learners come in groups (`Group`): one group per traced program (e.g. per noise model,
which is static), each group one jitted `vmap` of the single-learner update, so a group
of any size costs one compile. With a `mesh` the learner axis of every group is padded to
a multiple of the mesh size with copies of its last learner, sharded with
`NamedSharding(mesh, P("learners"))` and run under `shard_map` (no cross-device
communication inside an update); the copies are dropped from rows and checkpoints, so a
checkpoint can be resumed on any number of devices. Multi-process runs (one process per
host after `jax.distributed.initialize`) gather results to every process; only process 0
writes files.

A resumed checkpoint must hold the learners this run would build: its learner
hyper-parameters (`CPI2State.hyper`) and stiffness scale (`p_scale`), fixed over learning,
must equal the fresh states' (`check_resumed`). Ctrl-C during the updates raises
`Interrupted` (a KeyboardInterrupt) saying how many updates the checkpoint holds; a
checkpoint write is never cut by Ctrl-C (the signal waits until the file is in place).
"""

import contextlib
import signal
import threading
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from saphari_jax.config import InputError
from saphari_jax.engine import checkpoint

AXIS = "learners"  # mesh axis name of the learner axis
FIXED = (".hyper.", ".p_scale")  # parts of the tree paths of state leaves that learning never changes


HEARTBEAT_S = 20.0  # s between the lines a run prints with its progress bar off (at most 30 s apart)


class _Heartbeat:
    """A run's current phase, printed on stderr every HEARTBEAT_S seconds while `beating` is on."""

    def __init__(self):
        self.what, self.text, self.t0 = "", "starting", 0.0

    def line(self) -> str:
        return f"{self.what}: {self.text}, {time.perf_counter() - self.t0:.0f} s elapsed"


_HEART = _Heartbeat()


def phase(text: str) -> None:
    """Names what a run is doing now (shown by `beating`'s lines; a no-op without it)."""
    _HEART.text = text


@contextlib.contextmanager
def beating(what: str, enabled: bool = True, period: float = HEARTBEAT_S):
    """Inside the block, prints `what: <phase>, <t> s elapsed` on stderr every `period` s (a long run
    with its progress bar off is never silent)."""
    if not enabled:
        yield
        return
    import sys

    stop = threading.Event()
    _HEART.what, _HEART.text, _HEART.t0 = what, "starting", time.perf_counter()

    def loop():
        while not stop.wait(period):
            print(_HEART.line(), file=sys.stderr, flush=True)

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    try:
        yield
    finally:
        stop.set()
        t.join()


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during `run_groups`: `done` of `total` updates are in the checkpoint (0: none written)."""

    def __init__(self, done: int, total: int):
        self.done, self.total = int(done), int(total)
        super().__init__(f"interrupted after update {self.done} of {self.total}" if self.done else
                         f"interrupted during update 1 of {self.total}, before the first checkpoint")


@contextlib.contextmanager
def _sigint_deferred():
    """Holds back Ctrl-C (SIGINT) inside the block and raises it after (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    old = signal.signal(signal.SIGINT, lambda *_: caught.append(True))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
    if caught:
        if callable(old) and old is not signal.default_int_handler:
            old(signal.SIGINT, None)
        elif old != signal.SIG_IGN:
            raise KeyboardInterrupt


sigint_deferred = _sigint_deferred  # for callers that must finish writing their outputs first


def check_resumed(path: str, fresh, loaded, seeds, labels=None) -> None:
    """Refuses a resumed checkpoint whose fixed learner values (`FIXED`) differ from the fresh states'.

    `fresh` and `loaded` are host pytrees of the same structure (leading axis: learners,
    whose `seeds` and optional `labels` name them); the message names the learner, the
    field and both values.
    """
    a_leaves = jax.tree_util.tree_flatten_with_path(fresh)[0]
    b_leaves = jax.tree_util.tree_flatten_with_path(loaded)[0]
    for (p, want), (_, got) in zip(a_leaves, b_leaves):
        k = jax.tree_util.keystr(p)
        if not any(f in k for f in FIXED):
            continue
        want, got = np.asarray(want), np.asarray(got)
        if want.shape != got.shape or np.array_equal(want, got):
            continue  # (a shape differs only where `checkpoint.load` already refused it)
        i = int(np.flatnonzero(np.any((want != got).reshape(len(want), -1), axis=1))[0]) if want.ndim else 0
        field = k.split(".hyper.", 1)[1] if ".hyper." in k else "p_scale (the initial stiffness scale)"
        a, b = (want[i], got[i]) if want.ndim else (want, got)
        lab = labels[i] if labels is not None and i < len(labels) and labels[i] else {}
        name = lab.get("learner", i)
        about = ([] if isinstance(name, int) else [str(name)]) + ([f"seed {seeds[i]}"] if i < len(seeds) else [])
        who = f"learner {name if isinstance(name, int) else i}" + (f" ({', '.join(about)})" if about else "")
        raise InputError(f"checkpoint {path}: {who} learned with {field} = "
                         f"{_show(b)}, but this run's config gives {field} = {_show(a)}; the checkpoint belongs to another run",
                         field=field)


def _show(v) -> str:
    v = np.asarray(v)
    return str(v[()]) if v.ndim == 0 else np.array2string(v, threshold=6)


class Group(NamedTuple):
    """Learners sharing one traced program (one compile)."""

    update: Callable  # single-learner (state, cost_params, key) -> (state, UpdateInfo)
    states: Any  # learner states, leading axis S_g
    cost_params: Any  # cost parameters, leading axis S_g
    seeds: list  # S_g ints
    labels: list  # S_g dicts of config values written into each result row
    batched_update: Any = None  # optional host-side (states, cost_params, keys) -> (states, info)
    # for all S_g learners at once (the native CPU backend); replaces jit(vmap(update))


class NonFinite(ValueError):
    """Every rollout of an update is non-finite: the run stops (one line from the CLI)."""


def row_dicts(tell: int, n_roll, n_upd, info, labels: list, final: bool = False) -> list[dict]:
    """One tidy row per learner (host values); learners whose label is None are skipped.

    `cost` and the metric columns describe the noise-free policy that tell `tell`
    explored around, i.e. the policy learned from the `rollouts` rollouts before it.
    With `final` the row describes the final policy (its exploration rollouts were not
    told, so the exploration columns are NaN / 0).
    """
    rows = []
    for s, lab in enumerate(labels):
        if lab is None:
            continue
        cost_new = np.asarray(info.cpi2.cost[s])
        row = dict(lab)
        row.update(
            phase="final" if final else "learning",
            tell=tell,
            updates=int(n_upd[s]),  # updates done when this policy was evaluated
            rollouts=int(n_roll[s]),  # rollouts the evaluated policy was learned from
            cost=float(info.eval_cost[s]),
            rollout_cost_min=float("nan") if final else float(np.min(cost_new)),
            n_bad=0 if final else int(info.cpi2.n_bad[s]),
            n_diverged=0 if final else int(np.sum(info.diverged[s])),
        )
        for k, v in info.eval_metrics.items():
            v = np.asarray(v[s])
            if v.ndim == 0:
                row[k] = float(v)
            else:
                for i, vi in enumerate(v.ravel()):
                    row[f"{k}_{i}"] = float(vi)
        rows.append(row)
    return rows


def _pad(tree, n_pad: int):
    """Appends n_pad copies of the last learner along axis 0."""
    if n_pad == 0:
        return tree
    return jax.tree.map(lambda a: np.concatenate([np.asarray(a)] + [np.asarray(a)[-1:]] * n_pad), tree)


def _placer(mesh):
    """(place, fetch) for a mesh: host pytree -> sharded global arrays, and back to host."""
    if mesh is None:
        return (lambda t: t), jax.device_get
    from jax.experimental import multihost_utils
    from jax.sharding import NamedSharding, PartitionSpec as P

    sharding = NamedSharding(mesh, P(AXIS))

    def place(tree):
        def one(a):
            a = np.asarray(a)
            return jax.make_array_from_callback(a.shape, sharding, lambda idx: a[idx])
        return jax.tree.map(one, tree)

    def fetch(tree):
        if jax.process_count() == 1:
            return jax.device_get(tree)
        return multihost_utils.process_allgather(tree, tiled=True)  # global value everywhere

    return place, fetch


def run_groups(
    groups: list[Group],
    n_tells: int,
    ckpt: str,
    meta: dict,
    resume_from: str | None = None,
    progress: bool = True,
    mesh=None,
    final_eval: bool = False,
    place: Callable[[Any], Any] | None = None,
) -> tuple[list, list[dict], dict]:
    """Runs `n_tells` batched updates of every group, checkpointing after each.

    Args:
      groups: learner groups; group g's update is compiled once for its S_g learners.
      n_tells: number of `tell` calls (rollouts = n_tells * (K - sigma)).
      ckpt: the checkpoint file written after every update (atomic, `checkpoint.save`).
      meta: what else goes into the checkpoint's meta (e.g. the run's config hash), next to
        `n_done` and `rows`.
      resume_from: checkpoint path from `prepare_folder`, or None.
      progress: show a tqdm bar over updates with the noise-free cost of the learners'
        current policies (mean and best over learners), "compiling" until the first returns.
      mesh: optional `jax.sharding.Mesh` with axis "learners": shard every group over it.
      final_eval: after the last update run each group's update once more (same compiled
        call, key fold_in(seed, n_tells)) and keep only its noise-free evaluation: the
        cost of the final policy, as rows with phase "final". The states are discarded.
      place: optional extra function placing batched pytrees (ignored with a mesh).

    Returns:
      (final states per group (host, unpadded), all rows, timing dict).
    """
    from tqdm.auto import tqdm

    n_dev = 1 if mesh is None else int(mesh.devices.size)
    put, fetch = _placer(mesh)
    if mesh is None and place is not None:
        put = place
    writer = jax.process_index() == 0
    sizes = [len(g.seeds) for g in groups]
    pads = [(-s) % n_dev for s in sizes]

    def tree_of(states_list):
        return states_list[0] if len(states_list) == 1 else tuple(states_list)

    host_states = [jax.device_get(g.states) for g in groups]
    rows: list[dict] = []
    start = 0
    if resume_from is not None:
        loaded, meta = checkpoint.load(resume_from, tree_of(host_states))
        loaded = [loaded] if len(groups) == 1 else list(loaded)
        for g, fresh, got in zip(groups, host_states, loaded):
            check_resumed(resume_from, fresh, got, g.seeds, g.labels)
        host_states = loaded
        rows, start = meta["rows"], int(meta["n_done"])

    donate = (0,) if jax.default_backend() != "cpu" else ()  # CPU cannot donate buffers
    steps, states, cparams, bases, labels = [], [], [], [], []
    for g, hs, n_pad in zip(groups, host_states, pads):
        # keys travel as raw key data (uint32), so they shard like any other array
        if g.batched_update is not None:  # host-side (native backend): no jit, no sharding
            if n_dev > 1:
                raise ValueError("the native backend runs on CPU threads; it cannot be sharded "
                                 "over devices (use the MJX backend)")
            steps.append(lambda st, cp, kd, u=g.batched_update:
                         u(st, cp, jax.vmap(jax.random.wrap_key_data)(jnp.asarray(kd))))
        else:
            f = jax.vmap(lambda st, cp, kd, u=g.update: u(st, cp, jax.random.wrap_key_data(kd)))
            if mesh is not None:
                from jax.sharding import PartitionSpec as P

                # check_vma off: MJX's solver is not written for varying-axis typing, and an
                # update has no collectives (every learner is independent)
                f = jax.shard_map(f, mesh=mesh, in_specs=P(AXIS), out_specs=P(AXIS), check_vma=False)
            steps.append(jax.jit(f, donate_argnums=donate))
        states.append(put(_pad(hs, n_pad)))
        cparams.append(put(_pad(jax.device_get(g.cost_params), n_pad)))
        seeds = list(g.seeds) + [g.seeds[-1]] * n_pad
        bases.append(np.stack([np.asarray(jax.random.key_data(jax.random.key(s))) for s in seeds]))
        labels.append(list(g.labels) + [None] * n_pad)

    def keys_at(base, n):
        return put(np.asarray(jax.vmap(lambda k: jax.random.key_data(
            jax.random.fold_in(jax.random.wrap_key_data(k), n)))(jnp.asarray(base))))

    def unpad(tree, s):
        return jax.tree.map(lambda a: np.asarray(a)[:s], tree)

    timing = {"first_call_s": [None] * len(groups), "run_s": 0.0, "updates_timed": 0}
    bar = tqdm(total=n_tells, initial=start, disable=not (progress and writer), desc="C-PI2 updates",
               unit="update", bar_format=BAR_FORMAT, postfix="compiling the first update…")
    done = start  # updates the checkpoint holds
    # Ctrl-C is taken between updates: a KeyboardInterrupt raised inside XLA (a garbage-collection
    # callback) would be swallowed there, and the run would go on. A second Ctrl-C stops at once.
    stop: list = []

    def on_sigint(*_):
        if stop:
            raise KeyboardInterrupt
        stop.append(True)

    main_thread = threading.current_thread() is threading.main_thread()
    old_handler = signal.signal(signal.SIGINT, on_sigint) if main_thread else None
    try:
        for n in range(start, n_tells):
            if stop:
                raise KeyboardInterrupt
            new_rows, t_upd = [], 0.0
            for gi, step in enumerate(steps):
                if timing["first_call_s"][gi] is None:
                    phase(f"compiling and running update {n + 1} of {n_tells}"
                          + (f" (learner group {gi + 1} of {len(steps)})" if len(steps) > 1 else ""))
                else:
                    phase(f"update {n + 1} of {n_tells}")
                t0 = time.perf_counter()
                states[gi], info = step(states[gi], cparams[gi], keys_at(bases[gi], n))
                jax.block_until_ready(info.eval_cost)
                dt = time.perf_counter() - t0
                if timing["first_call_s"][gi] is None:
                    timing["first_call_s"][gi] = dt  # compile + one update
                else:
                    t_upd += dt
                host, info = fetch((states[gi], info))
                n_new = np.asarray(info.cpi2.cost).shape[1]
                new_rows += row_dicts(n + 1, np.asarray(host.n_rollouts) - n_new, host.n_updates, info,
                                      labels[gi])
                host_states[gi] = unpad(host, sizes[gi])
            if n > start:
                timing["run_s"] += t_upd
                timing["updates_timed"] += 1
            if new_rows and not any(np.isfinite(r["cost"]) or np.isfinite(r["rollout_cost_min"]) for r in new_rows):
                raise NonFinite(f"every rollout of update {n + 1} of every learner has a non-finite cost (all "
                                "diverged or overflowed): nothing can be learned; check the physics settings and "
                                "the cost weights")
            rows += new_rows
            with _sigint_deferred():  # the file and `done` agree
                if writer:
                    checkpoint.save(ckpt, tree_of(host_states), meta={**meta, "n_done": n + 1, "rows": rows})
                done = n + 1
            costs = [r["cost"] for r in new_rows if np.isfinite(r["cost"])]  # noise-free, before this update
            bar.set_postfix_str(cost_text(costs, len(new_rows)), refresh=False)
            if n == start:  # rate and time left from the updates after the compile
                first = max(timing["first_call_s"][gi] or 0.0 for gi in range(len(steps)))
                _restart_clock(bar, n + 1, f"C-PI2 updates (compiled in {first:.0f} s)")
                bar.refresh()
            else:
                bar.update(1)
        bar.close()

        if final_eval:
            phase("evaluating the final policies")
            for gi, step in enumerate(steps):
                st = put(_pad(host_states[gi], pads[gi]))
                _, info = step(st, cparams[gi], keys_at(bases[gi], n_tells))
                info = fetch(info)
                hs = _pad(host_states[gi], pads[gi])
                rows += row_dicts(n_tells + 1, hs.n_rollouts, hs.n_updates, info, labels[gi], final=True)
        if stop:
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        bar.close()
        raise Interrupted(done, n_tells) from None
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, old_handler)
    timing["first_call_s"] = [t for t in timing["first_call_s"] if t is not None]
    return host_states, rows, timing


BAR_FORMAT = "{desc}: {n_fmt}/{total_fmt} |{bar}| {elapsed}, {remaining} left{postfix}"


def cost_text(costs: list, n: int) -> str:
    """The bar's figures: the noise-free cost of the current policies, mean and best over every learner
    of the run, the attractor-only twins among them (a summary's figures cover the configured ones)."""
    if not costs:
        return f"noise-free cost: none finite (all {n} learners, any attractor-only twins included)"
    return (f"noise-free cost: mean {np.mean(costs):.3g}, best {min(costs):.3g} (all {len(costs)} "
            f"learner{'s' if len(costs) != 1 else ''}, any attractor-only twins included)")


def _restart_clock(bar, n_done: int, desc: str) -> None:
    """Shows `n_done` updates and restarts the bar's clock, so its rate leaves the compile out."""
    bar.start_t = bar.last_print_t = time.time()  # tqdm's clock; no update yet, so no rate either
    bar.n = bar.last_print_n = bar.initial = n_done
    bar.set_description_str(desc, refresh=False)


def run_learners(
    update: Callable,
    states: Any,
    cost_params: Any,
    seeds: list[int],
    labels: list[dict],
    n_tells: int,
    ckpt: str,
    meta: dict,
    resume_from: str | None = None,
    progress: bool = True,
    place: Callable[[Any], Any] | None = None,
    mesh=None,
    batched_update: Callable | None = None,
) -> tuple[Any, list[dict], dict]:
    """One group of learners (the `push` experiment); see `run_groups`.

    Returns:
      (final states (host), all rows, timing dict with a scalar first_call_s).
    """
    out_states, rows, timing = run_groups(
        [Group(update, states, cost_params, list(seeds), list(labels), batched_update)], n_tells, ckpt, meta,
        resume_from, progress, mesh=mesh, place=place)
    timing["first_call_s"] = timing["first_call_s"][0] if timing["first_call_s"] else None
    return out_states[0], rows, timing
