"""Train one antagonist (Sun et al. 2020, Algorithm 2) against a victim and measure it under the protocol.

    python experiments/train_antagonist.py --env driving --budget 1
    python experiments/train_antagonist.py --env hopper --budget 1 --total-steps 8000000
    python experiments/train_antagonist.py --env driving --budget 2 --mode perturb --resume

PPO trains the antagonist (--mode force: a' imposed, fast; --mode perturb: C&W on every step), with
its training state checkpointed under --run-dir.  It is saved to
runs/antagonist/<env>/checkpoints/antagonist_n<N> (--out elsewhere, e.g. the shipped
cpjax/checkpoints/<env>/antagonist_n<N>) and run on the test seeds with a' imposed and with C&W,
beside its matched random-timing control; results in runs/antagonist/<env>/ (--results elsewhere).
See cpjax.studies.antagonist.
"""

from __future__ import annotations

import sys

from cpjax.cli import main_guard, parse
from cpjax.studies.antagonist import TrainAntagonistConfig, run_one


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(TrainAntagonistConfig, argv)
    command = "python experiments/train_antagonist.py " + " ".join(sys.argv[1:] if argv is None else argv)
    result = run_one(cfg, command)
    for r in result["table"]:
        if r["budget"] == cfg.budget:
            print(f"N={r['budget']} {r['evaluation']:>5}: antagonist {r['return_mean']:.1f} ± {r['return_ci95']:.1f} "
                  f"({r['crashed']}/{r['seeds']} crashed, {r['attacked_mean']:.2f} attacks)  control "
                  f"{r['control_return_mean']:.1f} ({r['control_crashed']} crashed)  p(crash)={r['p_crash']:.3g}")
    return result


if __name__ == "__main__":
    main_guard(main)
