"""What every study's run folder shares: content hashes of checkpoints, strict JSON, the mismatch error."""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np

from cpjax.checkpoint import file_digest  # noqa: F401 (a run's identity names its checkpoints by it)


class RunMismatch(ValueError):
    """An output folder holds results of another configuration or other checkpoints."""


def read_json(path: Path, what: str = "results", fields: dict[str, type] | None = None) -> dict:
    """An output folder's JSON file (``results.json``, ``partial.json``, ``table.json``) as a dict.

    Args:
      fields: ``{key: type}`` the file's entries must have where present (``dict``, ``list``).
    Raises:
      RunMismatch: the file is not JSON, not a JSON object or has an entry of another type, naming the
        file, what is wrong and the fix.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise RunMismatch(f"{path} is damaged (not JSON: {e}); delete it to start afresh, or pass another --out") from None
    if not isinstance(data, dict):
        raise RunMismatch(f"{path} is not a {what} file (a JSON {type(data).__name__}, not an object); delete it "
                          "to start afresh, or pass another --out")
    names = {dict: "an object", list: "a list"}
    for key, tp in (fields or {}).items():
        if data.get(key) is not None and not isinstance(data[key], tp):
            raise RunMismatch(f"{path} is not a {what} file ({key!r} is a JSON {type(data[key]).__name__}, not "
                              f"{names.get(tp, tp.__name__)}); delete it to start afresh, or pass another --out")
    return data


def check_output(out: str | Path, overwrite: bool, flag: str = "--out") -> None:
    """Refuse to replace an existing checkpoint (a shipped one included) unless asked; create and
    test-write its folder now, before any training.

    Raises:
      FileExistsError: ``out.msgpack`` or ``out.json`` exists and ``overwrite`` is False.
    """
    path = Path(out)
    existing = [str(path.with_suffix(s)) for s in (".msgpack", ".json") if path.with_suffix(s).exists()]
    if existing and not overwrite:
        raise FileExistsError(f"{existing[0]} exists; pass --overwrite to replace it, or another {flag}")
    ensure_writable(path.parent)


def check_results(files, overwrite: bool, flag: str = "--out") -> None:
    """Refuse to replace an earlier run's results (a committed table or figure included) unless asked;
    create and test-write their folders now, before any work.

    Args:
      files: the paths the run will write.
    Raises:
      FileExistsError: one of ``files`` exists and ``overwrite`` is False, naming it.
    """
    files = [Path(f) for f in files]
    existing = [f for f in files if f.exists()]
    if existing and not overwrite:
        raise FileExistsError(f"{existing[0]} exists; pass --overwrite to replace it, or another {flag}")
    for folder in dict.fromkeys(f.parent for f in files):
        ensure_writable(folder)


def say_complete(path: Path) -> None:
    """The line a re-run of an identical, complete run prints: its record is kept as it was (no new wall
    time or device written over the first run's)."""
    print(f"{path}: already complete (an identical run); nothing recomputed, the record kept as it was", flush=True)


def json_safe(x):
    """Replaces inf / nan (which strict JSON parsers reject) by None, recursively (NumPy scalars as Python's)."""
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    return x


def nonfinite_paths(x, path: str = "") -> list[str]:
    """Where ``x`` (nested dicts and lists of results) holds a NaN or an infinity: ``["budgets.1.test[0].return", ...]``."""
    if isinstance(x, float) and not math.isfinite(x):
        return [path]
    if isinstance(x, dict):
        return [p for k, v in x.items() for p in nonfinite_paths(v, f"{path}.{k}" if path else str(k))]
    if isinstance(x, (list, tuple)):
        return [p for i, v in enumerate(x) for p in nonfinite_paths(v, f"{path}[{i}]")]
    return []


def warn_nonfinite(x, what: str) -> int:
    """Print one warning line on stderr when ``x`` holds NaN or inf (a victim, model or planner that
    produced them): how many, the first, and that the JSON has them as null and the figures leave
    them out.  Returns how many there are."""
    import sys

    bad = nonfinite_paths(x)
    if bad:
        print(f"warning: {what}: {len(bad)} result values are NaN or infinite (the first: {bad[0]}), "
              f"null in results.json and left out of the figures; the victim, model or planner produced "
              f"non-finite numbers", file=sys.stderr)
    return len(bad)


def num(v) -> float:
    """A number read back from results JSON for a figure: ``None`` (a NaN or inf written as null) is NaN."""
    return math.nan if v is None else float(v)


def finite_mean(values) -> float:
    """The mean of the finite ones among ``values`` (``None`` counting as NaN); NaN if there are none."""
    xs = [num(v) for v in values]
    xs = [x for x in xs if math.isfinite(x)]
    return sum(xs) / len(xs) if xs else math.nan


def ensure_writable(folder: Path) -> Path:
    """Create ``folder`` and test-write it now, so a bad output location fails before any work.

    Raises:
      OSError: the folder cannot be created or written.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    # a name of its own: runs writing to the same folder at once must not remove each other's probe
    with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-test-"):
        pass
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


def run_environment() -> dict:
    """What a results file records of where its numbers were measured (never part of a run's
    identity): the first device's kind and how many processes ran the study (``cpjax.distributed``)."""
    from cpjax.distributed import process_count

    return {"device": device_name(), "processes": process_count()}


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
