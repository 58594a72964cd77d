"""Atomic, pickle-free checkpoints of pytrees (NumPy .npz keyed by tree path).

A checkpoint is written to a temporary file in the same folder and renamed into place,
so a run killed mid-write leaves either the previous checkpoint or the new one, never a
torn file. Loading needs a template pytree of the same structure (e.g. a fresh
`learner.init(...)`) and refuses files whose keys, shapes or dtypes differ.
"""

from __future__ import annotations

import json
import os
import tempfile
from typing import Any

import jax
import numpy as np


def _flat(tree) -> dict[str, np.ndarray]:
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in leaves}


def save(path: str, tree: Any, meta: dict | None = None) -> None:
    """Writes `tree` (arrays only) and a JSON-serialisable `meta` dict atomically to `path`."""
    arrays = _flat(tree)
    arrays["__meta__"] = np.frombuffer(json.dumps(meta or {}).encode(), dtype=np.uint8)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp.npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def load(path: str, template: Any) -> tuple[Any, dict]:
    """Reads a checkpoint into the structure of `template`; returns (tree, meta)."""
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(bytes(data.pop("__meta__")).decode())
    leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    out = []
    for p, leaf in leaves:
        k = jax.tree_util.keystr(p)
        if k not in data:
            raise ValueError(f"checkpoint {path}: missing entry {k}; it belongs to another run")
        a, ref = data.pop(k), np.asarray(leaf)
        if a.shape != ref.shape or a.dtype != ref.dtype:
            raise ValueError(f"checkpoint {path}: {k} has shape {a.shape} {a.dtype}, "
                             f"expected {ref.shape} {ref.dtype}")
        out.append(a)
    if data:
        raise ValueError(f"checkpoint {path}: unexpected entries {sorted(data)[:3]}; it belongs to another run")
    return jax.tree_util.tree_unflatten(treedef, out), meta
