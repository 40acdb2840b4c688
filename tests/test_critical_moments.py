"""Critical-moment accuracy: the confusion figures and their base rate."""

import numpy as np
import pytest

from cpjax.attacks.analysis import confusion, critical_moment_accuracy
from cpjax.studies.critical_moments import CriticalMomentsConfig


def test_never_critical_scores_the_base_rate_and_half_balanced_accuracy():
    truth = np.array([True] * 14 + [False] * 86)
    c = confusion(np.zeros(100, bool), truth)
    assert c["accuracy"] == pytest.approx(0.86) and c["base_rate"] == pytest.approx(0.86)
    assert c["balanced_accuracy"] == pytest.approx(0.5) and c["recall"] == 0.0
    perfect = confusion(truth, truth)
    assert perfect["balanced_accuracy"] == 1.0 and perfect["precision"] == 1.0


def test_cells_and_states():
    dam = np.array([[0.0, 0.5], [0.0, 0.0], [0.9, 0.0]])
    crash = np.array([[False, True], [False, False], [False, False]])
    r = critical_moment_accuracy(dam, crash, np.ones(3, bool), 0.3)
    assert r["cells"]["tp"] == 1 and r["cells"]["fp"] == 1 and r["cells"]["tn"] == 4
    assert r["states"]["tp"] == 1 and r["states"]["fp"] == 1 and r["states"]["tn"] == 1


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="unknown predictors \\['oracle'\\]"):
        CriticalMomentsConfig(predictors=("oracle",))
    with pytest.raises(ValueError, match="--stride must be >= 1"):
        CriticalMomentsConfig(stride=0)


def test_the_crash_panel_has_a_legend(tmp_path, monkeypatch):
    from types import SimpleNamespace

    import cpjax.studies.critical_moments as cm

    figs = []
    monkeypatch.setattr(cm, "save_png", lambda fig, path, **kw: figs.append(fig))
    dam = np.tile(np.linspace(0, 0.1, 5), (6, 1))
    cm._plot(dam, dam > 0.08, np.ones(6, bool), 0.05, SimpleNamespace(stride=2, m=3, horizon=30), "model", tmp_path / "h.png")
    (_, crash_ax, *_), = [f.axes for f in figs]
    labels = [t.get_text() for t in crash_ax.get_legend().get_texts()]
    assert labels[0] == "crashes within 30 steps (20.0 % of cells)" and "no crash" in labels and "Δ (0.05)" in labels[2]
