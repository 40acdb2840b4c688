"""How accurately do CP's predictors spot critical moments?  (The paper reports 81.5 %.)

    python experiments/critical_moments.py --env driving

Δ is chosen on tuning trajectories, accuracy / base rate / balanced accuracy / precision / recall
reported on test trajectories, per (state, candidate) cell and per state, for the learned model and
the simulator.  Writes runs/critical_moments/<env>/results.json and heatmaps_<predictor>.png (the
paper's figure: predicted DAM vs the crash test).  See cpjax.studies.critical_moments.
"""

from __future__ import annotations

from cpjax.config import main_guard
from cpjax.studies.critical_moments import critical_moments_main as main

if __name__ == "__main__":
    main_guard(main)
