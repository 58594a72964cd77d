"""Runs S whole C-PI2 learners side by side, one batched jitted call per update.

Shared by `push` and `sweep`. The key of learner s at update n is
fold_in(key(seed_s), n), so a resumed run draws exactly the noise an uninterrupted run
would. After every update the learners' states and all finished result rows are written
to one atomic checkpoint; `resume=True` continues from it.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from saphari_jax import checkpoint

CKPT = "checkpoint.npz"


def config_hash(cfg: dict) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()[:16]


def prepare_folder(out: str, cfg: dict, resume: bool) -> str | None:
    """Checks the results folder before any compile; returns the checkpoint to resume or None.

    Refuses (ValueError) a folder holding another run's checkpoint, and a folder holding
    this run's checkpoint unless `resume` is set: nothing is ever overwritten silently.
    """
    path = os.path.join(out, CKPT)
    if not os.path.exists(path):
        return None
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(bytes(z["__meta__"]).decode())
    if meta.get("config_hash") != config_hash(cfg):
        raise ValueError(f"results folder {out!r} holds the checkpoint of another run "
                         f"(config hash {meta.get('config_hash')} != {config_hash(cfg)}); "
                         "choose another --out or delete it")
    if not resume:
        raise ValueError(f"results folder {out!r} already holds this run's checkpoint "
                         f"({meta.get('n_done')} updates done); pass --resume to continue it "
                         "or choose another --out")
    return path


def row_dicts(n: int, state, info, labels: list[dict]) -> list[dict]:
    """One tidy row per learner for tell n (host values).

    `cost` and the metric columns describe the noise-free policy that tell n explored
    around, i.e. the policy learned from the `rollouts` rollouts before it.
    """
    info = jax.device_get(info)
    n_new = np.asarray(info.cpi2.cost).shape[1]
    n_roll = np.asarray(jax.device_get(state.n_rollouts)) - n_new
    n_upd = np.asarray(jax.device_get(state.n_updates))
    rows = []
    for s, lab in enumerate(labels):
        ev = {k: np.asarray(v[s]) for k, v in info.eval_metrics.items()}
        cost_new = np.asarray(info.cpi2.cost[s])
        row = dict(lab)
        row.update(
            tell=n + 1,
            updates=int(n_upd[s]),  # updates done after this tell
            rollouts=int(n_roll[s]),
            cost=float(info.eval_cost[s]),
            rollout_cost_min=float(np.min(cost_new)),
            n_bad=int(info.cpi2.n_bad[s]),
            n_diverged=int(np.sum(info.diverged[s])),
        )
        for k, v in ev.items():
            if v.ndim == 0:
                row[k] = float(v)
            else:
                for i, vi in enumerate(v.ravel()):
                    row[f"{k}_{i}"] = float(vi)
        rows.append(row)
    return rows


def run_learners(
    update: Callable,
    states: Any,
    cost_params: Any,
    seeds: list[int],
    labels: list[dict],
    n_tells: int,
    out: str,
    cfg: dict,
    resume_from: str | None = None,
    progress: bool = True,
    place: Callable[[Any], Any] | None = None,
) -> tuple[Any, list[dict], dict]:
    """Runs `n_tells` batched updates of S learners, checkpointing after each.

    Args:
      update: single-learner `(state, cost_params, key) -> (state, UpdateInfo)`.
      states: learner states with a leading S axis.
      cost_params: cost parameters with a leading S axis.
      seeds: S ints, one per learner.
      labels: S dicts of config values written into each result row.
      n_tells: number of `tell` calls (rollouts = n_tells * (K - sigma)).
      out, cfg: results folder and the run's config (hashed into the checkpoint).
      resume_from: checkpoint path from `prepare_folder`, or None.
      place: optional function placing batched pytrees on devices (sharding).

    Returns:
      (final states, all rows, timing dict).
    """
    from tqdm.auto import tqdm

    rows: list[dict] = []
    start = 0
    if resume_from is not None:
        states, meta = checkpoint.load(resume_from, states)
        rows, start = meta["rows"], int(meta["n_done"])
    place = place or (lambda x: x)
    states, cost_params = place(states), place(cost_params)
    base = jnp.stack([jax.random.key_data(jax.random.key(s)) for s in seeds])
    donate = (0,) if jax.default_backend() != "cpu" else ()  # CPU cannot donate buffers
    step = jax.jit(jax.vmap(update, in_axes=(0, 0, 0)), donate_argnums=donate)
    timing = {"first_call_s": None, "run_s": 0.0, "updates_timed": 0}
    bar = tqdm(range(start, n_tells), total=n_tells, initial=start, disable=not progress,
               desc="C-PI2 updates", unit="upd")
    for n in bar:
        keys = jax.vmap(lambda k: jax.random.fold_in(jax.random.wrap_key_data(k), n))(base)
        t0 = time.perf_counter()
        states, info = step(states, cost_params, place(keys))
        jax.block_until_ready(info.eval_cost)
        dt = time.perf_counter() - t0
        if timing["first_call_s"] is None:
            timing["first_call_s"] = dt  # compile + one update
        else:
            timing["run_s"] += dt
            timing["updates_timed"] += 1
        rows += row_dicts(n, states, info, labels)
        checkpoint.save(os.path.join(out, CKPT), states,
                        meta={"config_hash": config_hash(cfg), "n_done": n + 1, "rows": rows})
        best = min(r["cost"] for r in rows[-len(labels):])
        bar.set_postfix(best_cost=f"{best:.4g}")
    bar.close()
    return states, rows, timing
