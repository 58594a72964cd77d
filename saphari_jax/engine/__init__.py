"""The engine: rollouts (`rollout`), the learning loop (`learn`), learners side by side over
devices (`parallel`), checkpoints (`checkpoint`) and the native MuJoCo C backend (`native`).

`rollout` and `learn` are pure JAX; `parallel`, `checkpoint` and `native` load when first
used (`native` imports MuJoCo).
"""

import importlib

from saphari_jax.engine import learn, rollout

_LAZY = ("checkpoint", "native", "parallel")


def __getattr__(name):
    if name in _LAZY:
        return importlib.import_module(f"saphari_jax.engine.{name}")
    raise AttributeError(f"module 'saphari_jax.engine' has no attribute {name!r}")


__all__ = ["checkpoint", "learn", "native", "parallel", "rollout"]
