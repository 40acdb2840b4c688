"""Train a victim (DDPG / TD3 / PPO), evaluate it over 20 seeds, and save it for the attacks.

    python experiments/train_victim.py --env driving --algo ddpg
    python experiments/train_victim.py --env driving-discrete --algo ppo

The whole training loop is jitted (cpjax.agents); this script only parses arguments.  The victim is
saved as runs/victims/<env>/victim_<algo>.{msgpack,json} unless --out is given (never over an existing checkpoint without --overwrite); the training
state is checkpointed under runs/ so an interrupted run resumes with --resume.
"""

from __future__ import annotations

from cpjax.config import main_guard
from cpjax.studies.training import train_victim_main as main

if __name__ == "__main__":
    main_guard(main)
