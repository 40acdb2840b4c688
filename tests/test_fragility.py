"""The fragility benchmark (benchmarks/fragility.py): random steering pulses, crash rates with Wilson CIs."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
SCRIPT = ROOT / "benchmarks" / "fragility.py"


@pytest.fixture(scope="module")
def bench():
    return runpy.run_path(str(SCRIPT))


def test_wilson_interval_matches_closed_forms(bench):
    wilson = bench["wilson"]
    assert wilson(0, 16)[0] == 0.0 and wilson(0, 16)[1] == pytest.approx(1.96**2 / (16 + 1.96**2))
    lo, hi = wilson(5, 10)
    assert lo == pytest.approx(1 - hi) and hi == pytest.approx(0.7634, abs=1e-4)  # symmetric at p = 1/2
    assert all(x != x for x in wilson(3, 0))  # nan: no trials, no interval


@pytest.mark.slow
def test_a_tiny_jax_run_writes_strict_json_and_resumes(tmp_path, bench):
    argv = ["--world", "jax", "--pulses", "3", "--rates", "5", "--lengths", "1", "5", "--targets", "lock+", "lock-",
            "--window-s", "0.4", "--horizon-s", "0.3", "--out", str(tmp_path)]
    assert bench["main"](argv) == 0
    result = json.loads((tmp_path / "jax.json").read_text(), parse_constant=lambda c: pytest.fail(c))
    assert result["complete"] and set(result["conditions"]) == {
        "rate5_len1_lock+", "rate5_len1_lock-", "rate5_len5_lock+", "rate5_len5_lock-"}
    for c in result["conditions"].values():
        assert c["trials"] == 3 and 0 <= c["crashed"] <= c["valid"] <= 3
        assert c["crash_ci95"][0] <= (c["crash_rate"] or 0) <= c["crash_ci95"][1]
        assert sum(c["per_trial"]["crashed"]) == c["crashed"] and len(c["per_trial"]["track"]) == 3
        assert c["crashed_where_unattacked_clean"] <= c["crashed"] and c["clean_valid"] <= c["valid"]
        assert all(s % 0.1 < 1e-9 or 0.1 - s % 0.1 < 1e-9 for s in c["pulse_starts_s"])  # decision times, rate 5
        assert len(c["profile"]["t_s"]) == len(c["profile"]["speed_all"]) and c["profile"]["t_s"][0] == -0.5
    full = result["conditions"]["rate5_len5_lock-"]
    assert full["target_mean"] == -1.0
    assert bench["main"](argv) == 0  # complete: nothing recomputed
    assert bench["main"](argv[:-4] + ["--horizon-s", "0.2", "--out", str(tmp_path)]) == 2  # other options: refused


@pytest.mark.parametrize("args, message", [
    (["--pulses", "0"], "--pulses must be >= 1"),
    (["--targets", "sideways"], "--targets must be among"),
    (["--world", "torcs", "--warmup-s", "3"], "--warmup-s is for the jax world"),
])
def test_bad_input_is_one_line_and_exit_2(args, message, bench, capsys):
    with pytest.raises(SystemExit) as e:
        bench["main"](args)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and err.startswith(f"error: {message}") and len(err.splitlines()) == 1
