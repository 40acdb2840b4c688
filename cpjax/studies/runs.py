"""What every study's run folder shares: content hashes of checkpoints, strict JSON, the mismatch error."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path


class RunMismatch(ValueError):
    """An output folder holds results of another configuration or other checkpoints."""


def file_digest(path: Path) -> str:
    """sha256 of a checkpoint's files (``.msgpack`` and ``.json``), so a retrained one never resumes."""
    h = hashlib.sha256()
    for suffix in (".msgpack", ".json"):
        f = path.with_suffix(suffix)
        h.update(f.read_bytes() if f.exists() else b"")
    return h.hexdigest()[:16]


def json_safe(x):
    """Replaces inf / nan (which strict JSON parsers reject) by None, recursively."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    return x


def ensure_writable(folder: Path) -> Path:
    """Create ``folder`` and test-write it now, so a bad output location fails before any work.

    Raises:
      OSError: the folder cannot be created or written.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    probe = folder / ".write-test"
    probe.write_text("ok")
    probe.unlink()
    return folder


def check_horizons(n: int, m: int) -> None:
    """The studies' one check of the attack's horizons, at the boundary: ``1 <= N <= M``.

    Raises:
      ValueError: naming both values.
    """
    if n < 1 or m < n:
        raise ValueError(f"need 1 <= N <= M, got N={n}, M={m}")


def device_name() -> str:
    """The kind of the first JAX device (what results files record the numbers were measured on)."""
    import jax

    return jax.devices()[0].device_kind


def rows_csv(rows: list[dict], fields: list[str] | tuple[str, ...] | None = None) -> str:
    """CSV text of ``rows`` (columns ``fields``, default the first row's keys; extra keys ignored)."""
    import csv
    import io

    buf = io.StringIO()
    fields = list(fields) if fields is not None else (list(rows[0]) if rows else [])
    if fields:
        w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()
