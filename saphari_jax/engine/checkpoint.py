"""Atomic, pickle-free checkpoints of pytrees (NumPy .npz keyed by tree path).

A checkpoint is written to a temporary file in the same folder and renamed into place,
so a run killed mid-write leaves either the previous checkpoint or the new one, never a
torn file; a kill during the write can leave the temporary file behind. Its name is hidden
and no user would pick it (`TMP_PREFIX` + pid + random part + `TMP_SUFFIX`, e.g.
``.saphari-tmp-4711-k3j2x9.npz``); `remove_orphans` deletes only such names. `read` reads
every entry (so a damaged file fails its zip checksums there, as a ValueError); loading
needs a template pytree of the same structure (e.g. a fresh `learner.init(...)`) and
refuses files whose keys, shapes or dtypes differ.

Every checkpoint records a digest (`digest`: SHA-256 of its arrays, their names, shapes
and dtypes, and of its meta dict, the run's config among it) in its meta entry, and
`read` refuses a file whose content no longer matches it: an entry edited by hand, or a
file written without one (by hand, or by a version of this program that wrote none),
never passes for the run's own. The digest tells apart edits, not intent: a file edited
and given a fresh digest is caught only by the value checks of the run loading it.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from typing import Any

import jax
import numpy as np

TMP_PREFIX, TMP_SUFFIX = ".saphari-tmp-", ".npz"  # the temporary file `save` renames into place
_TMP_NAME = re.compile(re.escape(TMP_PREFIX) + r"[0-9]+-[A-Za-z0-9_]+" + re.escape(TMP_SUFFIX) + "$")


def is_temporary(name: str) -> bool:
    """Whether a file name is one of `save`'s temporary files."""
    return _TMP_NAME.match(name) is not None


def _flat(tree) -> dict[str, np.ndarray]:
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in leaves}


DIGEST = "digest"  # the meta key of a checkpoint's digest


def digest(arrays: dict, meta: dict, meta_text: str | None = None) -> str:
    """SHA-256 (hex) of a checkpoint's arrays (by name: dtype, shape, bytes) and its meta dict (but `DIGEST`).

    `meta_text`: that dict's `json.dumps(..., sort_keys=True)` where the caller has it."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(json.dumps([k, a.dtype.str, list(a.shape)]).encode())
        h.update(a.tobytes())
    if meta_text is None:
        meta_text = json.dumps({k: v for k, v in meta.items() if k != DIGEST}, sort_keys=True)
    h.update(meta_text.encode())
    return h.hexdigest()


def save(path: str, tree: Any, meta: dict | None = None) -> None:
    """Writes `tree` (arrays only) and a JSON-serialisable `meta` dict atomically to `path`, with its `digest`."""
    arrays = _flat(tree)
    # the meta (a run's rows grow with every update) is serialised twice, not normalised first: sorted for
    # the digest (what `read` recomputes; tuples become lists either way), and in its own key order (a
    # resumed run's rows keep their column order) for the file, with the digest added last
    meta = {k: v for k, v in (meta or {}).items() if k != DIGEST}
    d = digest(arrays, meta, json.dumps(meta, sort_keys=True))
    text = json.dumps(meta)
    stored = (text[:-1] + (", " if len(text) > 2 else "") + json.dumps(DIGEST) + ": " + json.dumps(d) + "}")
    arrays["__meta__"] = np.frombuffer(stored.encode(), dtype=np.uint8)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f"{TMP_PREFIX}{os.getpid()}-", suffix=TMP_SUFFIX)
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


def remove_orphans(folder: str) -> list[str]:
    """Deletes the temporary files a killed `save` left in `folder`; returns their names.

    Only files named as `save` names them (`is_temporary`) are touched, and of those only
    the ones whose writer (the pid in the name) is this process or no longer runs here.
    """
    try:
        names = sorted(n for n in os.listdir(folder) if is_temporary(n))
    except (FileNotFoundError, NotADirectoryError):
        return []
    gone = []
    for n in names:
        path = os.path.join(folder, n)
        if not os.path.isfile(path) or os.path.islink(path) or alive(int(n[len(TMP_PREFIX):].split("-")[0])):
            continue
        try:
            os.remove(path)
            gone.append(n)
        except FileNotFoundError:  # another process removed it first
            pass
    return gone


def alive(pid: int) -> bool:
    """Whether another process with this pid runs on this host."""
    if pid == os.getpid() or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):
        return False
    except PermissionError:  # it runs, as another user
        return True
    return True


def read(path: str) -> tuple[dict[str, np.ndarray], dict]:
    """Every array of a checkpoint (by tree path) and its meta dict.

    Raises ValueError for anything that is not an intact checkpoint: a truncated or
    foreign file, a flipped byte (the zip checksum of the entry it lands in), a missing or
    malformed meta entry, no digest or one its content does not match (`digest`).
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(bytes(data.pop("__meta__")).decode())
    except Exception as e:  # zipfile, numpy and json each raise their own kinds for a damaged file
        raise ValueError(f"checkpoint {path} is damaged or not a checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"checkpoint {path} is damaged or not a checkpoint (its meta entry is not an object)")
    recorded = meta.get(DIGEST)
    if not isinstance(recorded, str):
        raise ValueError(f"checkpoint {path} records no digest of its content; allowed: a checkpoint this "
                         "program wrote (a file written by hand or by an older version is not resumed)")
    if digest(data, meta) != recorded:
        raise ValueError(f"checkpoint {path} does not match its digest: an entry was changed after it was "
                         "written (edited by hand, or damaged)")
    return data, meta


def load(path: str, template: Any) -> tuple[Any, dict]:
    """Reads a checkpoint into the structure of `template`; returns (tree, meta)."""
    data, meta = read(path)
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
