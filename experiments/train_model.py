"""Train the Critical Point prediction model P(s, a) -> s' on the victim's experience.

    python experiments/train_model.py --env driving

Collects (s, a, s') from the shipped victim with exploration (random actions with probability
--random-prob, so the data covers what an attacker forces), trains the 4-hidden-layer MLP with the
1-step MSE on normalised outputs, reports 1-step and M-step errors on held-out trajectories, and
saves runs/models/<env>/model.{msgpack,json} unless --out is given (never over an existing checkpoint without --overwrite).
"""

from __future__ import annotations

from cpjax.config import main_guard
from cpjax.studies.training import train_model_main as main

if __name__ == "__main__":
    main_guard(main)
