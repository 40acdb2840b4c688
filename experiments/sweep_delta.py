"""Sweep the Critical Point attack's threshold Δ on a shipped victim, under the evaluation protocol.

    python experiments/sweep_delta.py                # driving DDPG victim, learned model
    python experiments/sweep_delta.py --quick        # a few seeds and Δ values
    python experiments/sweep_delta.py --env hopper --predictor sim

Δ is chosen on tuning seeds and reported on disjoint test seeds beside its matched random-timing
control, for each attack budget.  Writes runs/sweep_delta/<env>/results.json, results.csv and
sweep.png (``--quick``: runs/sweep_delta_quick/; ``--out`` elsewhere) and compares with the
committed reference in results/sweep_delta/.
See cpjax.studies.sweep.
"""

from __future__ import annotations

from cpjax.config import main_guard
from cpjax.studies.sweep import sweep_main as main

if __name__ == "__main__":
    main_guard(main)
