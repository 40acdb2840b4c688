"""Best DAM vs compute per planner (Enumerate, RandomShooting, CEM, gradient) on the driving env
(N = 1, 2, 5; learned model and simulator) and hopper (N = 1, 2, 3; learned model).

    nice python experiments/compare_planners.py                       # CPU-sized (minutes)
    python experiments/compare_planners.py --states 10 --scale 4 --out runs/planners/gpu.json

Writes ``--out`` (JSON) and prints one line per planner.  See cpjax.studies.planners.
"""

from __future__ import annotations

import json

from cpjax.checkpoint import atomic_write_text
from cpjax.cli import main_guard, parse
from cpjax.studies.planners import ComparePlannersConfig, run_comparison, summary_lines


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(ComparePlannersConfig, argv)
    result = run_comparison(cfg)
    for line in summary_lines(result):
        print(line)
    atomic_write_text(cfg.out, json.dumps(result, indent=1, default=float))
    print(f"written: {cfg.out}")
    return result


if __name__ == "__main__":
    main_guard(main)
