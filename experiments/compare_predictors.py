"""Learned model vs the simulator as the Critical Point attack's predictor, along victim trajectories.

    python experiments/compare_predictors.py --env hopper
    python experiments/compare_predictors.py --env inverted_pendulum --victim /tmp/ip_victim --model /tmp/ip_model --quick

Spearman rank correlation of the two DAMs, top-1 agreement, top-k overlap, regret, whether each
side's pick makes the victim fall, and the same against the look-ahead M (``--ms``) for the task's
divergence and the reward-based one.  Writes runs/compare_predictors/<env>/results.json and
compare.png (``--out`` elsewhere).  ``cpjax compare-predictors`` is the same command.  See
cpjax.studies.compare_predictors.
"""

from __future__ import annotations

from cpjax.config import main_guard
from cpjax.studies.compare_predictors import compare_predictors_main as main

if __name__ == "__main__":
    main_guard(main)
