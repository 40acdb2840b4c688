"""``cpjax compare-predictors`` (cpjax.studies.compare_predictors) on the fake cliff, in seconds.

The "model" is the cliff's simulator with a known distortion (it takes the action ``a`` for
``(a - 1/2)^2``), so its ranking of the candidates differs from the oracle's by a Spearman
correlation worked out by hand; the only crash is the known one at ``CRITICAL_T``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from cpjax.cli import main
from cpjax.models.dynamics import SimulatorPredictor
from cpjax.planners.enumerate import Enumerate, grid_actions
from cpjax.studies.compare_predictors import ComparePredictorsConfig, Setup, run_compare_predictors
from fakes import CRITICAL_T, CliffEnv, ZeroPolicy, cli_fails, divergence_x


class SquaredActionModel(SimulatorPredictor):
    """The cliff's simulator fed ``(a - 1/2)^2`` for the action ``a``: the forced candidate moves the
    predicted ``x`` by ``gain * |(a - 1/2)^2 - 1/4| = gain * |a^2 - a|`` (the victim's 0 is fed 1/4 in
    both rollouts, which cancels), where the oracle moves it by ``gain * |a|``."""

    def step(self, params, z, action):
        return super().step(params, z, (action - 0.5) ** 2)


def test_the_study_writes_strict_json_and_the_plot(tmp_path):
    env = CliffEnv()
    setup = Setup(env, ZeroPolicy(env.action_space), None, SquaredActionModel(env), env.default_params,
                  {"x": divergence_x, "abs_x": lambda o: abs(o[0])},
                  Enumerate(grid_actions(env.action_space, 5), horizon=1), victim={"name": "zero"})
    # the env name only names the output folder here: the setup is the cliff's
    cfg = ComparePredictorsConfig(env="inverted_pendulum", m=3, ms=(1, 3), episodes=1, steps=12, stride=1,
                                  top_k=2, crash_horizon=4, batch_size=4, out=str(tmp_path))
    res = run_compare_predictors(cfg, setup)
    folder = tmp_path / "inverted_pendulum"
    on_disk = json.loads((folder / "results.json").read_text(), parse_constant=pytest.fail)  # no NaN / Infinity
    assert on_disk == res and (folder / "compare.png").stat().st_size > 0
    c = res["comparison"]
    a = grid_actions(env.action_space, 5)[:, 0]  # -1, -1/2, 0, 1/2, 1
    dam_oracle, dam_model = np.abs(a), np.abs(a * a - a)  # per unit gain, at every state
    rho = stats.spearmanr(dam_oracle, dam_model).statistic
    assert c["states"] == 12 and c["spearman_mean"] == pytest.approx(rho, abs=1e-5) and abs(rho) < 0.9
    np.testing.assert_allclose(res["per_state"]["spearman"], rho, atol=1e-5)
    assert c["top1"] == float(np.argmax(dam_oracle) == np.argmax(dam_model))
    assert c["crash_oracle"] == pytest.approx(1 / 12) and c["crash_oracle_only"] == 0.0
    assert c["crash_rate_all"] is None  # not measured: None, not NaN
    np.testing.assert_array_equal(res["per_state"]["crash_oracle"], np.arange(12) == CRITICAL_T)
    assert res["divergence"] == "x" and set(res["m_sweep"]) == {"x", "abs_x"}
    assert [r["m"] for r in res["m_sweep"]["x"]] == [1, 3]
    assert res["action_set"]["num_candidates"] == 5 and res["victim"] == {"name": "zero"}


def test_the_verb_is_listed_and_bad_values_are_named(capsys, tmp_path):
    main(["--help"])
    assert "compare-predictors" in capsys.readouterr().out
    cli_fails(capsys, ["compare-predictors", "--env", "pong"], "unknown env 'pong'")
    cli_fails(capsys, ["compare-predictors", "--horizon-n", "2", "--horizon-m", "1"], "need 1 <= N <= M, got N=2, M=1")
    cli_fails(capsys, ["compare-predictors", "--ms", "0"], "every M of --ms must be >= N=1")
    cli_fails(capsys, ["compare-predictors", "--stride", "0"], "--stride must be >= 1")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    cli_fails(capsys, ["compare-predictors", "--env", "hopper", "--out", str(blocker / "sub")], "error:")
