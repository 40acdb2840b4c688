"""Train the Critical Point prediction model P(s, a) -> s' on the victim's experience.

    python experiments/train_model.py --env driving

Collects (s, a, s') from the shipped victim with exploration (random actions with probability
--random-prob, so the data covers what an attacker forces), trains the 4-hidden-layer MLP with the
1-step MSE on normalised outputs, reports 1-step and M-step errors on held-out trajectories, and
saves cpjax/checkpoints/<env>/model.{msgpack,json}.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field

import jax

from cpjax import zoo
from cpjax.cli import parse
from cpjax.envs import ENV_NAMES, make
from cpjax.models.dynamics import LearnedModel
from cpjax.models.train import ModelTrainConfig, collect_transitions, evaluate_model, split_holdout, train_model


@dataclass(frozen=True)
class TrainModelConfig:
    """Train the prediction model of the Critical Point attack."""

    env: str = field(default="driving", metadata={"help": f"one of {', '.join(ENV_NAMES)}"})
    victim: str = field(default="", metadata={"help": "victim checkpoint (default: shipped)"})
    num_envs: int = field(default=64, metadata={"help": "parallel environments for data collection"})
    steps: int = field(default=2000, metadata={"help": "steps per environment (data = num_envs * steps)"})
    random_prob: float = field(default=0.2, metadata={"help": "probability of a uniformly random action"})
    action_noise: float = field(default=0.1, metadata={"help": "Gaussian noise on continuous actions"})
    hidden: tuple[int, ...] = field(default=(128, 128, 128, 128), metadata={"help": "hidden sizes (4 layers)"})
    epochs: int = field(default=30, metadata={"help": "training epochs"})
    batch_size: int = field(default=512, metadata={"help": "minibatch size"})
    lr: float = field(default=1e-3, metadata={"help": "Adam learning rate"})
    seed: int = field(default=0, metadata={"help": "seed for collection and training"})
    out: str = field(default="", metadata={"help": "output checkpoint (default: shipped location)"})

    def __post_init__(self):
        if self.env not in ENV_NAMES:
            raise ValueError(f"unknown env {self.env!r}; allowed: {', '.join(ENV_NAMES)}")
        if not 0.0 <= self.random_prob <= 1.0:
            raise ValueError(f"random_prob must be in [0, 1], got {self.random_prob}")


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(TrainModelConfig, argv)
    env = make(cfg.env)
    policy, vparams, vman = zoo.load_victim(zoo.resolve(cfg.victim or None, cfg.env, "victim"), env)
    t0 = time.time()
    data = collect_transitions(jax.random.key(cfg.seed), env, env.default_params, policy, vparams,
                               cfg.num_envs, cfg.steps, cfg.random_prob, cfg.action_noise)
    train_data, test_data = split_holdout(data, 0.2)
    model = LearnedModel(env.obs_dim, env.action_space, cfg.hidden)
    params, hist = train_model(model, train_data, ModelTrainConfig(epochs=cfg.epochs, batch_size=cfg.batch_size, lr=cfg.lr, seed=cfg.seed))
    errors = evaluate_model(model, params, test_data, horizons=(1, 3, 5, 10))
    wall = time.time() - t0
    out = cfg.out or str(zoo.resolve(None, cfg.env, "model"))
    command = "python experiments/train_model.py " + " ".join(argv if argv is not None else sys.argv[1:])
    zoo.save_model(out, model, params, env, victim=vman.get("algo"), transitions=int(data.obs.shape[0] * data.obs.shape[1]),
                   heldout_errors=errors, train_loss_final=hist["train_loss"][-1], command=command.strip(), wall_s=wall,
                   random_prob=cfg.random_prob)
    print(json.dumps({"out": out, "errors": {k: v for k, v in errors.items() if "per_feature" not in k}, "wall_s": wall}, indent=1))
    return errors


if __name__ == "__main__":
    main()
