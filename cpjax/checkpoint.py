"""Safe checkpoints: flax msgpack for arrays, JSON for the manifest. Never pickle.

A checkpoint is a pair ``NAME.msgpack`` + ``NAME.json``.  The manifest records what made it (env,
algorithm, seed, return, command, the network configuration) and is checked on load, so a
mismatched checkpoint fails with a message naming what differs.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import numpy as np


class CheckpointError(ValueError):
    """A checkpoint is missing or does not match what the caller expected."""


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same folder, then rename).

    In a run over several processes (``cpjax.distributed``) only process 0 writes; the others return.
    """
    from cpjax.distributed import is_writer

    if not is_writer():
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def _paths(path: str | os.PathLike) -> tuple[Path, Path]:
    p = Path(path)
    if p.suffix in (".msgpack", ".json"):
        p = p.with_suffix("")
    return p.with_suffix(".msgpack"), p.with_suffix(".json")


def file_digest(path: str | os.PathLike) -> str:
    """sha256 of a checkpoint's files (``.msgpack`` and ``.json``), so a retrained one never resumes."""
    path, h = Path(path), hashlib.sha256()
    for suffix in (".msgpack", ".json"):
        f = path.with_suffix(suffix)
        h.update(f.read_bytes() if f.exists() else b"")
    return h.hexdigest()[:16]


def save(path: str | os.PathLike, tree: Any, manifest: dict) -> None:
    """Save a pytree of arrays and its manifest.

    Args:
      path: ``NAME`` or ``NAME.msgpack``; writes ``NAME.msgpack`` and ``NAME.json``.
      tree: a pytree of arrays (params, optimizer state, ...).
      manifest: JSON-serialisable metadata.
    """
    blob, meta = _paths(path)
    from cpjax.distributed import gather, is_writer

    tree = jax.device_get(gather(tree))  # over several processes: a collective, then only process 0 writes
    if not is_writer():
        return
    atomic_write_bytes(blob, flax.serialization.msgpack_serialize(_to_state(tree)))
    atomic_write_text(meta, json.dumps(_jsonable(manifest), indent=2, sort_keys=True, allow_nan=False) + "\n")


def load_manifest(path: str | os.PathLike) -> dict:
    _, meta = _paths(path)
    if not meta.exists():
        raise CheckpointError(f"checkpoint manifest {meta} does not exist")
    try:
        manifest = json.loads(meta.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"checkpoint manifest {meta} is corrupted ({e})") from None
    if not isinstance(manifest, dict):
        raise CheckpointError(f"checkpoint manifest {meta} is not a JSON object")
    return manifest


def load(path: str | os.PathLike, template: Any, expect: dict | None = None) -> tuple[Any, dict]:
    """Load a checkpoint into the structure of ``template``.

    Args:
      path: ``NAME`` or ``NAME.msgpack``.
      template: a pytree with the expected structure and shapes.
      expect: manifest entries that must match, e.g. ``{"env": "driving", "algo": "ddpg"}``.
    Returns:
      ``(tree, manifest)``.
    Raises:
      CheckpointError: missing files, a manifest entry that differs from ``expect``, or arrays whose
        structure, shapes or dtypes differ from ``template``.
    """
    blob, _ = _paths(path)
    manifest = load_manifest(path)
    for k, v in (expect or {}).items():
        if manifest.get(k) != v:
            raise CheckpointError(
                f"checkpoint {blob} has {k}={manifest.get(k)!r}, expected {k}={v!r}"
            )
    if not blob.exists():
        raise CheckpointError(f"checkpoint {blob} does not exist")
    try:
        raw = flax.serialization.msgpack_restore(blob.read_bytes())
    except Exception as e:  # msgpack raises several types on truncated or foreign bytes
        raise CheckpointError(f"checkpoint {blob} is corrupted ({type(e).__name__}: {e})") from None
    try:
        tree = _from_state(template, raw)
    except (ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"checkpoint {blob} does not match the expected structure: {e}") from e
    t_leaves = jax.tree_util.tree_flatten_with_path(template)[0]
    l_leaves = jax.tree_util.tree_leaves(tree)
    for (where, a), b in zip(t_leaves, l_leaves):
        if np.shape(a) != np.shape(b):
            raise CheckpointError(
                f"checkpoint {blob} holds an array of shape {np.shape(b)} where {np.shape(a)} is expected"
            )
        ta, tb = _dtype(a), _dtype(b)
        if ta is not None and tb is not None and ta != tb:
            raise CheckpointError(f"checkpoint {blob} holds {jax.tree_util.keystr(where) or 'its array'} as {tb} "
                                  f"where {ta} is expected")
    return tree, manifest


def _dtype(x: Any) -> np.dtype | None:
    """The numeric dtype of an array leaf (``None``: a Python scalar, or a typed PRNG key)."""
    dt = getattr(x, "dtype", None)
    if dt is None or jax.dtypes.issubdtype(dt, jax.dtypes.prng_key):
        return None
    return np.dtype(dt)


_FLAT = "__flat_keypaths__"


def _to_state(tree: Any) -> Any:
    """A msgpack-able form of any pytree.

    Trees flax knows (dicts, flax/struct dataclasses, lists) keep flax's nested state dict; others
    (e.g. brax's ``State`` inside a train state) are stored as ``{key path: array}``.
    """
    try:
        state = flax.serialization.to_state_dict(tree)
        flax.serialization.msgpack_serialize(state)
        return state
    except TypeError:
        flat = jax.tree_util.tree_flatten_with_path(tree)[0]
        return {_FLAT: {jax.tree_util.keystr(k): np.asarray(v) for k, v in flat}}


def _from_state(template: Any, raw: Any) -> Any:
    if isinstance(raw, dict) and _FLAT in raw:
        flat, treedef = jax.tree_util.tree_flatten_with_path(template)
        stored = raw[_FLAT]
        names = [jax.tree_util.keystr(k) for k, _ in flat]
        missing = [n for n in names if n not in stored]
        extra = sorted(set(stored) - set(names))
        if missing or extra:
            raise ValueError(f"missing entries {missing[:5]}, unexpected entries {extra[:5]}")
        return jax.tree_util.tree_unflatten(treedef, [stored[n] for n in names])
    return flax.serialization.from_state_dict(template, raw)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.generic,)):
        return _jsonable(x.item())
    if isinstance(x, (np.ndarray, jax.Array)):
        return _jsonable(np.asarray(x).tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None  # strict JSON: nan / inf (e.g. a mean over no finished episode) as null
    return x
