"""Tasks: each a small stateless module whose `make_env(...)` builds a `saphari_jax.types.Env`.

The registry names every task and builds it by name; modules load on first use, so
importing `saphari_jax.envs` imports no MuJoCo:

    env = saphari_jax.envs.make("pushing", duration=0.5, precision="float32")

Envs with a config class (`pushing`, `arm`) take an instance of it, the default instance
when `config` is None, with `**overrides` applied as `dataclasses.replace`; envs configured
by keyword arguments (`toy`, `reaching`) take a mapping of them, merged with `**overrides`.
"""

import dataclasses
import importlib
from types import MappingProxyType, ModuleType
from typing import Any, Mapping

from saphari_jax.types import Env

# name -> (module, config class in it or None where make_env takes keyword arguments)
REGISTRY: Mapping[str, tuple[str, str | None]] = MappingProxyType({
    "toy": ("saphari_jax.envs.toy", None),
    "reaching": ("saphari_jax.envs.reaching", None),
    "pushing": ("saphari_jax.envs.pushing", "PushingConfig"),
    "arm": ("saphari_jax.envs.arm", "ArmConfig"),
})
# public; loaded on first access
_SUBMODULES = ("arm", "pushing", "pushing_config", "pushing_native", "pushing_warp", "reaching", "scene", "toy",
               "variability")


def names() -> tuple[str, ...]:
    """The registered env names, in registry order."""
    return tuple(REGISTRY)


def _entry(name: str) -> tuple[str, str | None]:
    if name not in REGISTRY:
        raise KeyError(f"envs: unknown env {name!r}; registered: {list(REGISTRY)}")
    return REGISTRY[name]


def module(name: str) -> ModuleType:
    """The module of env `name` (imported now; MuJoCo loads here for `pushing` and `arm`)."""
    return importlib.import_module(_entry(name)[0])


def config_class(name: str) -> type | None:
    """The config dataclass of env `name`, or None where `make_env` takes keyword arguments."""
    cls = _entry(name)[1]
    return None if cls is None else getattr(module(name), cls)


def make(name: str, config: Any = None, **overrides) -> Env:
    """Builds env `name`.

    Args:
      name: one of `names()`.
      config: an instance of `config_class(name)` (None: its defaults), or for envs
        without a config class a mapping of `make_env` keyword arguments (None: empty).
      **overrides: fields (or keyword arguments) replacing those of `config`.

    Raises:
      KeyError: unknown name. TypeError: config of the wrong type or an unknown field.
      ValueError: whatever the env's own checks refuse (ranges, precision vs jax_enable_x64).
    """
    mod, cls = module(name), config_class(name)
    if cls is None:
        if config is not None and not isinstance(config, Mapping):
            raise TypeError(f"envs.make({name!r}): config must be a mapping of make_env keyword "
                            f"arguments or None, got {type(config).__name__}")
        return mod.make_env(**{**(config or {}), **overrides})
    config = cls() if config is None else config
    if not isinstance(config, cls):
        raise TypeError(f"envs.make({name!r}): config must be a {cls.__name__} or None, "
                        f"got {type(config).__name__}")
    return mod.make_env(dataclasses.replace(config, **overrides) if overrides else config)


def __getattr__(name):
    if name in _SUBMODULES:  # `saphari_jax.envs.toy` without importing it first
        return importlib.import_module(f"saphari_jax.envs.{name}")
    raise AttributeError(f"module 'saphari_jax.envs' has no attribute {name!r}")


__all__ = [*_SUBMODULES, "REGISTRY", "config_class", "make", "module", "names"]
