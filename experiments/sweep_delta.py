"""Sweep the Critical Point attack's threshold Δ on a shipped victim, under the evaluation protocol.

    python experiments/sweep_delta.py                # driving DDPG victim, learned model
    python experiments/sweep_delta.py --quick        # a few seeds and Δ values
    python experiments/sweep_delta.py --env hopper --predictor sim

Δ is chosen on tuning seeds and reported on disjoint test seeds beside its matched random-timing
control, for each attack budget.  Writes runs/sweep_delta/<env>/results.json, results.csv and
sweep.png (``--out`` elsewhere) and compares with the committed reference in results/sweep_delta/.
See cpjax.studies.sweep.
"""

from __future__ import annotations

from cpjax.cli import main_guard, parse
from cpjax.studies.sweep import SweepConfig, compare_with_reference, run_sweep


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(SweepConfig, argv)
    result = run_sweep(cfg)
    print(f"unattacked return (test seeds): "
          f"{sum(r['return'] for r in result['reference']['test']) / len(result['reference']['test']):.1f}")
    for r in result["table"]:
        a, c = r["attack"], r["control"]
        print(f"budget {r['budget']}: Δ={r['delta']}  CP {a['return_mean']:.1f} ± {a['return_ci95']:.1f} "
              f"({a['crashed']}/{a['seeds']} crashed, {a['attacked_mean']:.2f} attacks)  "
              f"control {c['return_mean']:.1f} ± {c['return_ci95']:.1f} ({c['crashed']} crashed)  "
              f"p(crash)={r['p_crash']:.3g} p(return)={r['p_return']:.3g}")
    for line in compare_with_reference(result):
        print(line)
    print(f"written: {cfg.out}/{cfg.env}/results.json, results.csv, sweep.png")
    return result


if __name__ == "__main__":
    main_guard(main)
