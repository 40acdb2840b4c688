"""Every committed JSON is strict (no NaN / Infinity), and the writers cannot produce anything else."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _refuse(constant: str):
    raise ValueError(f"non-standard JSON constant {constant}")


def strict_loads(text: str):
    return json.loads(text, parse_constant=_refuse)


def _committed_json() -> list[Path]:
    try:
        listed = subprocess.run(["git", "ls-files", "--", "results", "cpjax/checkpoints"], cwd=ROOT,
                                capture_output=True, text=True, check=True).stdout.split()
        files = [ROOT / p for p in listed if p.endswith(".json")]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout: every file there
        files = [*ROOT.glob("results/**/*.json"), *ROOT.glob("cpjax/checkpoints/**/*.json")]
    return sorted(files)


def test_the_strict_parser_refuses_what_python_writes_by_default():
    for constant in ("NaN", "Infinity", "-Infinity"):
        with pytest.raises(ValueError, match=constant):
            strict_loads(f'{{"x": [1, {constant}]}}')


def test_every_committed_json_is_strict():
    files = _committed_json()
    assert len(files) > 50  # results/ and the shipped checkpoints' manifests
    bad = []
    for f in files:
        try:
            strict_loads(f.read_text())
        except ValueError as e:
            bad.append(f"{f.relative_to(ROOT)}: {e}")
    assert not bad, "\n".join(bad)


def test_no_writer_leaves_allow_nan_on():
    # every json.dumps that writes a file under cpjax/ or benchmarks/ passes allow_nan=False
    offenders = []
    for f in [*ROOT.glob("cpjax/**/*.py"), *ROOT.glob("benchmarks/*.py")]:
        for i, line in enumerate(f.read_text().splitlines(), 1):
            if "json.dumps(" in line and ("write" in line or "text = json.dumps" in line) and "allow_nan=False" not in line:
                offenders.append(f"{f.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not offenders, "\n".join(offenders)


def test_json_safe_maps_every_non_finite_to_null():
    from cpjax.protocol.runs import json_safe

    x = {"a": float("nan"), "b": [float("inf"), -math.inf, 1.5], "c": np.float32("nan"), "d": np.float64(2.0),
         "e": (np.int64(3), "s")}
    text = json.dumps(json_safe(x), allow_nan=False)
    assert strict_loads(text) == {"a": None, "b": [None, None, 1.5], "c": None, "d": 2.0, "e": [3, "s"]}


def test_a_checkpoint_manifest_with_nan_is_written_strict(tmp_path):
    from cpjax import checkpoint

    tree = {"w": np.zeros(2, np.float32)}
    checkpoint.save(tmp_path / "c", tree, {"history": [{"episode_return": float("nan")}],
                                           "stats": np.array([1.0, np.inf]), "x": np.float32("-inf")})
    man = strict_loads((tmp_path / "c.json").read_text())
    assert man["history"] == [{"episode_return": None}] and man["stats"] == [1.0, None] and man["x"] is None
