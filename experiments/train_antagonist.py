"""Train one antagonist (Sun et al. 2020, Algorithm 2) against a victim and measure it under the protocol.

    python experiments/train_antagonist.py --env driving --budgets 1
    python experiments/train_antagonist.py --env hopper --budgets 1 --total-steps 8000000
    python experiments/train_antagonist.py --env driving --budgets 2 --mode perturb --resume

PPO trains the antagonist (--mode force: a' imposed, fast; --mode perturb: C&W on every step), with
its training state checkpointed under --run-dir.  It is saved to
runs/antagonist/<env>/checkpoints/antagonist_n<N> (--out elsewhere, e.g. the shipped
cpjax/checkpoints/<env>/antagonist_n<N>) and run on the test seeds with a' imposed and with C&W,
beside its matched random-timing control; results in runs/antagonist/<env>/ (--results elsewhere).
See cpjax.studies.antagonist.
"""

from __future__ import annotations

from cpjax.config import main_guard
from cpjax.studies.antagonist import train_main as main

if __name__ == "__main__":
    main_guard(main)
