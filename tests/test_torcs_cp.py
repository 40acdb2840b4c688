"""CP on the real TORCS (cpjax.protocol.torcs_sweep): its config and a tiny end-to-end run (``cpjax sweep
--env torcs``, one parser with the other worlds', is tested in test_cli.py).

The end-to-end run is skipped, with the install command as the reason, when TORCS is absent.
"""

from __future__ import annotations

import json

import pytest

from cpjax.envs.torcs import missing_install
from cpjax.protocol.torcs_sweep import TorcsCPConfig, main

MISSING = missing_install()


def test_config_validation_and_defaults():
    with pytest.raises(ValueError, match="N <= M"):
        TorcsCPConfig(n=2, m=1)
    with pytest.raises(ValueError, match="delta_quantiles"):
        TorcsCPConfig(delta_quantiles=(1.5,))
    assert TorcsCPConfig(frame_skip=5).effective().max_steps == 200  # 20 s at 0.1 s
    assert TorcsCPConfig().effective().max_steps == 1000  # 20 s at 0.02 s
    with pytest.raises(ValueError, match="no shipped TORCS model"):
        TorcsCPConfig(frame_skip=3).effective()


@pytest.mark.skipif(MISSING is not None, reason=MISSING or "")
def test_tiny_run_resumes(tmp_path):
    argv = ["--env", "torcs", "--tune-seeds", "1", "--test-seeds", "1", "--budgets", "1", "--max-steps", "60",
            "--deltas", "0.0", "1.0", "--perturbation", "force", "--crash-times", "2", "--crash-targets", "2",
            "--crash-horizon-s", "0.2", "--out", str(tmp_path)]
    res = main(argv)
    row = res["table"][0]
    assert row["budget"] == 1 and row["attack"]["seeds"] == 1
    assert res["crash_test"]["done_cells"] == 4
    saved = json.loads((tmp_path / "fs1" / "results.json").read_text())
    assert saved["complete"] and saved["seeds"]["test"] == [0]
    again = main(argv)  # an identical run resumes: nothing is re-run, the same table
    assert again["table"] == res["table"]
    with pytest.raises(ValueError, match="another configuration"):
        main(argv[:-2] + ["--cw-steps", "7", "--out", str(tmp_path)])


def test_auc_and_pooling(tmp_path):
    import numpy as np

    from cpjax.protocol.torcs_report import _auc, pool_crash_tests

    assert _auc(np.array([0.1, 0.2, 0.9]), np.array([False, False, True])) == 1.0
    assert _auc(np.array([0.5, 0.5]), np.array([False, True])) == 0.5
    assert _auc(np.array([0.1, 0.2]), np.array([False, False])) is None
    maps = [{"seed": 0, "dam": [[0.0, 1.0]], "crash": [[0, 1]]}, {"seed": 1, "dam": [[0.2, 0.1]], "crash": [[0, 0]]}]
    pooled = pool_crash_tests(maps, [0.5], tmp_path / "p.json")
    v = pooled["verdicts"]["0.5"]["cells"]
    assert pooled["cells"] == 4 and v["accuracy"] == 1.0 and v["tp"] == 1 and pooled["auc_cells"] == 1.0
