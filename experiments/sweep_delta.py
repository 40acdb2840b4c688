"""Sweep the Critical Point attack's threshold Δ on a shipped victim.

    python experiments/sweep_delta.py                # driving DDPG victim, learned model, 20 seeds
    python experiments/sweep_delta.py --quick        # a few seeds and Δ values
    python experiments/sweep_delta.py --env hopper --predictor sim

Writes results/sweep_delta/<env>/results.json, results.csv and sweep.png.  Re-running resumes:
finished Δ values are skipped.  See cpjax.sweep for the details.
"""

from __future__ import annotations

import json

from cpjax.cli import parse
from cpjax.sweep import SweepConfig, run_sweep


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(SweepConfig, argv)
    result = run_sweep(cfg)
    best = result.get("best")
    print(json.dumps({
        "out": f"{cfg.out}/{cfg.env}",
        "unattacked_return": result["reference_return_mean"],
        "best": best,
    }, indent=1))
    return result


if __name__ == "__main__":
    main()
