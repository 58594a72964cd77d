"""Range checks shared by the env configs: each raises ValueError naming the field."""

import numpy as np


class FieldChecker:
    """Checks fields of a config object `obj`; messages read `Prefix.field = value ...`."""

    def __init__(self, obj, prefix: str):
        self.obj, self.prefix = obj, prefix

    def check(self, name: str, ok: bool, allowed) -> None:
        if not ok:
            raise ValueError(f"{self.prefix}.{name} = {getattr(self.obj, name)!r} is out of range; "
                             f"allowed: {allowed}")

    def num(self, name: str, lo: float, hi: float, lo_open: bool = True) -> None:
        """A finite real number in (lo, hi] (or [lo, hi] with lo_open=False)."""
        v = getattr(self.obj, name)
        good = isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)
        good = good and (v > lo if lo_open else v >= lo) and v <= hi
        self.check(name, good, f"{'(' if lo_open else '['}{lo}, {hi}]")

    def integer(self, name: str, lo: int, hi: int) -> None:
        v = getattr(self.obj, name)
        self.check(name, isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi,
                   f"integer in [{lo}, {hi}]")

    def point(self, name: str) -> None:
        """Three finite numbers (a position in m)."""
        v = getattr(self.obj, name)
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            a = np.zeros(0)
        self.check(name, a.shape == (3,) and bool(np.all(np.isfinite(a))), "3 finite numbers (m)")
