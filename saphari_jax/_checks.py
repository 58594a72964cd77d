"""Argument checks of the public API, run on the host when a function is called or traced.

Shapes and dtypes are static, so their checks cost nothing inside a jitted program. Values
are checked only where they are concrete (Python numbers, NumPy arrays, concrete JAX
arrays); a traced array gets its shape and dtype checked, never its values. Every refusal
is one line, ``where: name=<value or shape and dtype>; expected <what is allowed>``:
a TypeError for something that is not the kind of object asked for, a ValueError for a
wrong shape, dtype or value.
"""

from __future__ import annotations

import math
import numbers

import jax
import jax.numpy as jnp
import numpy as np


def is_traced(x) -> bool:
    """True for a JAX tracer (its value is unknown at trace time)."""
    return isinstance(x, jax.core.Tracer)


def any_traced(tree) -> bool:
    """True if any leaf of `tree` is a tracer."""
    return any(is_traced(x) for x in jax.tree.leaves(tree))


def _has_spec(x) -> bool:
    """An array (NumPy, JAX, traced) or NumPy scalar: it has a shape and a dtype."""
    return hasattr(x, "shape") and hasattr(x, "dtype") and not isinstance(x, type)


def describe(x, limit: int = 80) -> str:
    """A one-line view of `x`: small arrays by value, shape and dtype; big or traced ones by shape and dtype."""
    if is_traced(x):
        return f"<traced array, shape {tuple(x.shape)}, dtype {x.dtype}>"
    if _has_spec(x):
        shape, dtype = tuple(x.shape), x.dtype
        if jnp.issubdtype(dtype, jax.dtypes.prng_key):
            return f"<PRNG key array, shape {shape}>"
        if math.prod(shape) <= 6:
            a = np.asarray(x)
            text = np.array2string(a, separator=", ", max_line_width=10**6) if a.ndim else repr(a.item())
            text = " ".join(text.split())
            return f"{text} (shape {shape}, dtype {dtype})"
        return f"<array, shape {shape}, dtype {dtype}>"
    if isinstance(x, (list, tuple)) and len(x) > 6:
        return f"<{type(x).__name__} of length {len(x)}>"
    r = " ".join(repr(x).split())
    return r if len(r) <= limit else r[:limit - 3] + "..."


def refuse(where: str, name: str, value, expected: str, exc: type = ValueError):
    """Raises `exc` with the one-line message ``where: name=<value>; expected <expected>``."""
    raise exc(f"{where}: {name}={describe(value)}; expected {expected}")


def spec(where: str, name: str, x, what: str = "an array") -> tuple[tuple, np.dtype]:
    """(shape, dtype) of an array-like `x` without reading a JAX array's values; TypeError if none."""
    if _has_spec(x):
        return tuple(x.shape), x.dtype
    if x is None or isinstance(x, (str, bytes, dict, set)) or callable(x):
        refuse(where, name, x, what, TypeError)
    try:
        a = np.asarray(x)
    except (TypeError, ValueError):
        refuse(where, name, x, what, TypeError)
    if a.dtype.kind in "OSUV":
        refuse(where, name, x, what, TypeError)
    return a.shape, a.dtype


def real_array(where: str, name: str, x, shape=None, floating: bool = False, what: str = "") -> tuple:
    """Checks that `x` is an array of real numbers (`floating`: of a float dtype) of `shape`.

    `shape` is a tuple of ints and names (a name matches any length); returns x's shape.
    """
    what = what or ("an array of floats" if floating else "an array of real numbers")
    shp, dt = spec(where, name, x, what)
    kind = "V" if jnp.issubdtype(dt, jax.dtypes.prng_key) else np.dtype(dt).kind
    if kind not in "iuf":
        refuse(where, name, x, what + " (not bool, complex or keys)", ValueError if _has_spec(x) else TypeError)
    if floating and kind != "f":
        refuse(where, name, x, what + f" (dtype {dt} is not a float dtype)")
    if shape is not None and (len(shp) != len(shape)
                              or any(isinstance(s, int) and s != n for s, n in zip(shape, shp))):
        want = "(" + ", ".join(str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        refuse(where, name, x, f"{what} of shape {want}" + ("" if _has_spec(x) else f", not {shp}"))
    return shp


def real_values(where: str, name: str, v, lo=None, hi=None, lo_open: bool = False, hi_open: bool = False,
                unit: str = "", dtype=None, shape=None) -> tuple:
    """An array of real numbers in range, finite also once cast to `dtype`; returns its shape.

    Traced arrays are checked by shape and dtype only.
    """
    expected = range_text(lo, hi, lo_open, hi_open, unit)
    shp = real_array(where, name, v, shape=shape, what="a real number" if shape == () else "real numbers")
    a = values(v)
    if a is None:
        return shp
    if not np.all(np.isfinite(a)) or not in_range(a, lo, hi, lo_open, hi_open):
        refuse(where, name, v, expected + ("" if shp == () else " (every entry)"))
    if not finite_in(a, dtype):
        target = jax.dtypes.canonicalize_dtype(a.dtype if dtype is None else dtype)
        refuse(where, name, v, expected + f" that {np.dtype(target).name} can hold")
    return shp


def values(x):
    """x as a NumPy array, or None where it is traced (no value to check)."""
    if any_traced(x):
        return None
    return np.asarray(x)


def finite_in(v: np.ndarray, dtype) -> bool:
    """All of `v` finite, also once cast to `dtype` (None: JAX's default for v)."""
    if not np.all(np.isfinite(v)):
        return False
    target = jax.dtypes.canonicalize_dtype(v.dtype if dtype is None else dtype)
    if np.dtype(target).kind != "f":
        return True
    with np.errstate(over="ignore"):
        return bool(np.all(np.isfinite(v.astype(target))))


def real(where: str, name: str, v, lo=None, hi=None, lo_open: bool = False, hi_open: bool = False,
         unit: str = "", concrete: bool = False):
    """A real scalar: a Python or NumPy number or a 0-d array, finite and in range; returns v.

    A traced 0-d array passes on its shape and dtype alone, unless `concrete` (the value
    sets a shape) refuses it.
    """
    expected = range_text(lo, hi, lo_open, hi_open, unit)
    if isinstance(v, (bool, np.bool_)):
        refuse(where, name, v, expected, TypeError)
    if isinstance(v, numbers.Real):
        x = float(v)
    elif _has_spec(v):
        real_array(where, name, v, shape=(), what="a real number")
        if is_traced(v) and concrete:
            refuse(where, name, v, "a concrete number, not a traced one (it sets a shape)", TypeError)
        if is_traced(v):
            return v
        x = float(np.asarray(v))
    else:
        refuse(where, name, v, expected, TypeError)
    if not math.isfinite(x) or not in_range(np.asarray(x), lo, hi, lo_open, hi_open):
        refuse(where, name, v, expected)
    return v


def integer(where: str, name: str, v, lo=None, hi=None, what: str = "") -> int:
    """A Python or NumPy int (not bool) in [lo, hi]; returns it as an int."""
    expected = what or "an int" + _bounds_text(lo, hi)
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
        refuse(where, name, v, expected, TypeError)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        refuse(where, name, v, expected)
    return int(v)


def boolean(where: str, name: str, v) -> bool:
    """True or False (a NumPy bool too)."""
    if not isinstance(v, (bool, np.bool_)):
        refuse(where, name, v, "True or False", TypeError)
    return bool(v)


def choice(where: str, name: str, v, choices) -> str:
    """One of the strings `choices`."""
    if not isinstance(v, str):
        refuse(where, name, v, f"one of {list(choices)}", TypeError)
    if v not in choices:
        refuse(where, name, v, f"one of {list(choices)}")
    return v


def float_dtype(where: str, name: str, dtype):
    """None or a float dtype."""
    if dtype is None:
        return None
    try:
        dt = np.dtype(dtype)
    except TypeError:
        refuse(where, name, dtype, "None or a float dtype such as jnp.float32", TypeError)
    if dt.kind != "f":
        refuse(where, name, dtype, "None or a float dtype such as jnp.float32")
    return dtype


def prng_key(where: str, name: str, key) -> None:
    """One PRNG key: a typed key of shape () (jax.random.key) or a raw uint32 key (jax.random.PRNGKey)."""
    expected = "one PRNG key (jax.random.key(seed))"
    shp, dt = spec(where, name, key, expected)
    if jnp.issubdtype(dt, jax.dtypes.prng_key):
        if shp != ():
            refuse(where, name, key, expected + ", not a batch of keys")
        return
    if np.dtype(dt) != np.uint32 or len(shp) != 1:
        refuse(where, name, key, expected, TypeError if not _has_spec(key) else ValueError)


def square(where: str, name: str, x, stacked: bool = True, floating: bool = False, what: str = "") -> tuple:
    """Checks that `x` is an array of real numbers (..., m, m) (`stacked`) or (m, m); returns its shape."""
    what = what or ("square matrices (..., m, m)" if stacked else "a square matrix (m, m)")
    shp = real_array(where, name, x, floating=floating, what=what)
    if len(shp) < 2 or (not stacked and len(shp) != 2) or shp[-1] != shp[-2] or shp[-1] < 1:
        refuse(where, name, x, what)
    return shp


def prng_keys(where: str, name: str, keys, n: int | None = None) -> None:
    """A batch of PRNG keys with a leading axis of `n` (any where None): typed keys of shape (n,)
    (jax.random.split(key, n)) or raw uint32 keys of shape (n, 2)."""
    n_text = "n" if n is None else str(n)
    expected = f"{n_text} PRNG keys (jax.random.split(key, {n_text}))"
    shp, dt = spec(where, name, keys, expected)
    if jnp.issubdtype(dt, jax.dtypes.prng_key):
        ok = len(shp) == 1 and (n is None or shp[0] == n)
    else:
        ok = np.dtype(dt) == np.uint32 and len(shp) == 2 and (n is None or shp[0] == n)
    if not ok:
        refuse(where, name, keys, expected, TypeError if not _has_spec(keys) else ValueError)


def psd(label: str, k: np.ndarray, tol: float = 1e-6) -> None:
    """Refuses stacked matrices k (..., m, m) that are not symmetric PSD within `tol` of their scale."""
    k = np.asarray(k, np.float64)
    if not np.all(np.isfinite(k)):
        raise ValueError(f"{label}: contains NaN or inf; expected finite symmetric positive-semidefinite matrices")
    scale = max(1.0, float(np.max(np.abs(k)))) if k.size else 1.0
    asym = float(np.max(np.abs(k - np.swapaxes(k, -1, -2)))) if k.size else 0.0
    if asym > tol * scale:
        raise ValueError(f"{label}: not symmetric (max |K - K^T| = {asym:.3g}); expected symmetric "
                         "positive-semidefinite matrices")
    if not k.size:
        return
    lam = np.linalg.eigvalsh(0.5 * (k + np.swapaxes(k, -1, -2)))
    if lam.min() < -tol * scale:
        flat = lam.reshape(-1, lam.shape[-1]).min(axis=-1)
        j = np.unravel_index(int(np.argmin(flat)), lam.shape[:-1])
        idx = "[" + ", ".join(str(int(i)) for i in j) + "]" if j else ""
        raise ValueError(f"{label}{idx}: smallest eigenvalue {lam.min():.4g} < 0; expected positive-semidefinite "
                         "matrices (eigenvalues >= 0 N/m)")


def _num(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _bounds_text(lo, hi) -> str:
    if lo is not None and hi is not None:
        return f" in [{_num(lo)}, {_num(hi)}]"
    if lo is not None:
        return f" >= {_num(lo)}"
    if hi is not None:
        return f" <= {_num(hi)}"
    return ""


def range_text(lo=None, hi=None, lo_open=False, hi_open=False, unit="") -> str:
    """'a finite number in (0, 1]' and the like, as the refusals word a range."""
    unit = f" {unit}" if unit else ""
    if lo is not None and hi is not None:
        return (f"a finite number in {'(' if lo_open else '['}{_num(lo)}, {_num(hi)}"
                f"{')' if hi_open else ']'}{unit}")
    if lo is not None:
        return f"a finite number {'>' if lo_open else '>='} {_num(lo)}{unit}"
    if hi is not None:
        return f"a finite number {'<' if hi_open else '<='} {_num(hi)}{unit}"
    return f"a finite number{unit}"


def in_range(v: np.ndarray, lo=None, hi=None, lo_open=False, hi_open=False) -> bool:
    """Every entry of v in the range (NaN never is)."""
    ok = np.ones(v.shape, bool)
    if lo is not None:
        ok &= (v > lo) if lo_open else (v >= lo)
    if hi is not None:
        ok &= (v < hi) if hi_open else (v <= hi)
    return bool(np.all(ok))
