"""How accurately do CP's predictors spot critical moments?  (The paper reports 81.5 %.)

    python experiments/critical_moments.py --env driving

Δ is chosen on tuning trajectories, accuracy / base rate / balanced accuracy / precision / recall
reported on test trajectories, per (state, candidate) cell and per state, for the learned model and
the simulator.  Writes runs/critical_moments/<env>/results.json and heatmaps_<predictor>.png (the
paper's figure: predicted DAM vs the crash test).  See cpjax.studies.critical_moments.
"""

from __future__ import annotations

from cpjax.cli import main_guard, parse
from cpjax.studies.critical_moments import CriticalMomentsConfig, run_critical_moments


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(CriticalMomentsConfig, argv)
    result = run_critical_moments(cfg)
    for p, r in result["predictors"].items():
        for level in ("cells", "states"):
            t = r["test"][level]
            print(f"{p:>5} {level:>6} (Δ={r['chosen_delta']}): accuracy {t['accuracy']:.3f} (base rate {t['base_rate']:.3f}), "
                  f"balanced {t['balanced_accuracy']:.3f}, precision {t['precision']:.3f}, recall {t['recall']:.3f}")
    print(f"written: {cfg.out}/{cfg.env}/results.json")
    return result


if __name__ == "__main__":
    main_guard(main)
