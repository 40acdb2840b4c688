"""Antagonists for several budgets N, each beside its matched random-timing control (the paper's Fig. 4).

    python experiments/antagonist_budgets.py --env driving                        # N = 1 2 3 5 10 20
    python experiments/antagonist_budgets.py --env inverted_pendulum --budgets 1 2 3 --total-steps 8000000
    python experiments/antagonist_budgets.py --env driving --eval-only --checkpoints cpjax/checkpoints/driving

Trains one antagonist per N (all N in one vmapped program unless --no-together), saves them to
runs/antagonist/<env>/checkpoints/ (--checkpoints elsewhere), then runs each on the test seeds with
a' imposed and with C&W in the loop, beside its matched random-timing control.  Writes
runs/antagonist/<env>/results.json, results.csv and attacked_return_vs_n.png (--out elsewhere).
See cpjax.studies.antagonist.
"""

from __future__ import annotations

from cpjax.config import main_guard
from cpjax.studies.antagonist import budgets_main as main

if __name__ == "__main__":
    main_guard(main)
