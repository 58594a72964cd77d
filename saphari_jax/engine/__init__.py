"""The engine: rollouts (`rollout`), the learning loop (`learn`), learners side by side over
devices (`parallel`), checkpoints (`checkpoint`), the host-side backends (`native`: MuJoCo C,
or MuJoCo Warp through `warp`) and `--backend auto`'s choice among them (`choice`).

`rollout` and `learn` are pure JAX; the others load when first used (`native` imports
MuJoCo, `warp` MuJoCo Warp when it steps).
"""

import importlib

from saphari_jax.engine import learn, rollout

_LAZY = ("checkpoint", "choice", "native", "parallel", "warp")


def __getattr__(name):
    if name in _LAZY:
        return importlib.import_module(f"saphari_jax.engine.{name}")
    raise AttributeError(f"module 'saphari_jax.engine' has no attribute {name!r}")


__all__ = ["checkpoint", "choice", "learn", "native", "parallel", "rollout", "warp"]
