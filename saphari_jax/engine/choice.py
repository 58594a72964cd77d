"""`--backend auto`: which engine steps a run's rollouts, chosen from measured throughput.

Each engine's throughput of the pushing scene (env-steps/s: physics steps summed over the
batch) is modelled from measurements taken by `benchmarks/bench_engines.py`, which fits
and writes `throughput.json` beside this module:

* native (MuJoCo C over CPU threads): r_thread x min(batch, threads), one rollout a
  thread at a time, so a small batch leaves threads idle;
* mjx and warp (a GPU): batch / (t0 + batch / r_max). t0 is the time of one physics step
  of any batch (kernel launches: latency), r_max the rate once the device is full.

`choose` predicts all three at the run's batch (rollouts per update) and takes the fastest;
on a machine without a GPU that is always native. The reason is one printable line.
"""

import json
import os
from pathlib import Path
from typing import NamedTuple

THROUGHPUT = Path(__file__).with_name("throughput.json")


class Choice(NamedTuple):
    backend: str  # "native", "mjx" or "warp"
    reason: str  # one line: the batch and the predicted rates


def load(path: Path = THROUGHPUT) -> dict:
    """The fitted throughput model (see the module docstring)."""
    with open(path) as fh:
        return json.load(fh)


def cpu_threads() -> int:
    """CPU threads this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def predicted(batch: int, threads: int, model: dict | None = None) -> dict:
    """Predicted env-steps/s of each engine at `batch` rollouts, with `threads` CPU threads."""
    model = model or load()
    out = {"native": model["native"]["r_thread"] * max(1, min(batch, threads))}
    for name in ("mjx", "warp"):
        if name in model:
            t0, r_max = model[name]["t0_s"], model[name]["r_max"]
            out[name] = batch / (t0 + batch / r_max)
    return out


def choose(batch: int, gpu: bool, warp_ok: bool, threads: int | None = None, model: dict | None = None,
           mjx_ok: bool = True) -> Choice:
    """The fastest engine for `batch` rollouts per update.

    Args:
      batch: rollouts stepped together in one update (learners x (K - sigma + 1)).
      gpu: JAX's default device is a GPU (MJX and Warp run there).
      warp_ok: MuJoCo Warp is installed and sees a CUDA device.
      mjx_ok: MJX may run the task (not a varied scene's drawn models).
      threads: CPU threads (default: `cpu_threads()`).
    """
    threads = threads or cpu_threads()
    if not gpu:
        return Choice("native", f"no GPU: MuJoCo C on {threads} CPU thread{'s' if threads != 1 else ''}")
    model = model or load()
    rates = predicted(batch, threads, model)
    if not warp_ok:
        rates.pop("warp", None)
    if not mjx_ok:
        rates.pop("mjx", None)
    best = max(rates, key=rates.get)
    shown = ", ".join(f"{k} {_rate(v)}" for k, v in sorted(rates.items(), key=lambda kv: -kv[1]))
    return Choice(best, f"{batch} rollouts an update, {threads} CPU threads; predicted env-steps/s: {shown} "
                        f"(measured on {model['device']})")


def _rate(v: float) -> str:
    return f"{v / 1e6:.2f} M" if v >= 1e6 else f"{v / 1e3:.0f} k"
