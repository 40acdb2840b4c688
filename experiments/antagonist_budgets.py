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

import sys

from cpjax.cli import main_guard, parse
from cpjax.studies.antagonist import BudgetsConfig, run_budgets


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(BudgetsConfig, argv)
    command = "python experiments/antagonist_budgets.py " + " ".join(sys.argv[1:] if argv is None else argv)
    result = run_budgets(cfg, command)
    if not cfg.evaluate:
        print(f"--no-evaluate: saved {result['trained']}; evaluate them with --eval-only")
        return result
    ref = result["reference"] or []
    print(f"unattacked return ({len(ref)} test seeds): {sum(r['return'] for r in ref) / max(len(ref), 1):.1f}")
    for r in result["table"]:
        print(f"N={r['budget']:>2} {r['evaluation']:>5}: antagonist {r['return_mean']:.1f} ± {r['return_ci95']:.1f} "
              f"({r['crashed']}/{r['seeds']} crashed, {r['attacked_mean']:.2f} attacks)  control "
              f"{r['control_return_mean']:.1f} ± {r['control_return_ci95']:.1f} ({r['control_crashed']} crashed)  "
              f"p(crash)={r['p_crash']:.3g} p(return)={r['p_return']:.3g}")
    print(f"written: {cfg.results_dir}/results.json, results.csv, attacked_return_vs_n.png")
    return result


if __name__ == "__main__":
    main_guard(main)
