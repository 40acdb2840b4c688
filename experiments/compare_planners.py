"""Best DAM vs compute per planner (Enumerate, RandomShooting, CEM, gradient) on the driving env
(N = 1, 2, 5; learned model and simulator) and hopper (N = 1, 2, 3; learned model).

    nice python experiments/compare_planners.py                       # CPU-sized (minutes)
    python experiments/compare_planners.py --states 10 --scale 4 --out runs/planners/gpu.json

Writes ``--out`` (JSON; default runs/planners/compare_planners_cpu.json, the committed reference is
results/planners/) and prints one line per planner.  ``cpjax compare-planners`` is the same command.
See cpjax.studies.planners.
"""

from __future__ import annotations

from cpjax.config import main_guard
from cpjax.studies.planners import compare_planners_main as main

if __name__ == "__main__":
    main_guard(main)
