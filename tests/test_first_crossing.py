"""cpjax first-crossing: the per-step best DAM of both predictors and where each first crosses Δ."""
import json

import pytest

from cpjax.studies.first_crossing import FirstCrossingConfig, first_crossings, run_first_crossing
from fakes import cli_fails


def test_first_crossings_is_the_first_step_strictly_above_delta():
    assert first_crossings([0.1, 0.2, 0.3, 0.5], [0.0, 0.2, 0.4, 1.0]) == {"0.0": 0, "0.2": 2, "0.4": 3, "1.0": -1}


def test_a_short_hopper_run_writes_both_curves(tmp_path):
    pytest.importorskip("mujoco")
    res = run_first_crossing(FirstCrossingConfig(env="hopper", episodes=1, steps=6, m=2, deltas=(0.0, 0.2),
                                                 out=str(tmp_path)))
    ep = res["episodes"][0]
    assert len(ep["model"]) == len(ep["sim"]) == ep["steps"] == 6
    assert all(v >= 0 for v in ep["model"] + ep["sim"])
    # the exact simulator's DAM of forcing a vertex is not zero on a hopping robot
    assert max(ep["sim"]) > 0
    assert res["per_delta"]["0.0"]["sim_first"] == [0]
    back = json.loads((tmp_path / "hopper" / "results.json").read_text())
    assert back["per_delta"] == res["per_delta"]
    assert (tmp_path / "hopper" / "first_crossing.png").stat().st_size > 0


@pytest.mark.parametrize("args, needle", [
    (["--env", "inverted_pendulum"], "inverted_pendulum"),
    (["--horizon-m", "0"], "--horizon-m"),
    (["--deltas", "-1"], "-1"),
])
def test_bad_input_is_one_line(capsys, args, needle):
    cli_fails(capsys, ["first-crossing", *args], needle)
