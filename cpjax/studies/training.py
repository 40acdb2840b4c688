"""Training the victims and the prediction model (the ``cpjax train-victim`` / ``train-model`` commands).

Training loops are fully jitted (``cpjax.agents``, ``cpjax.models.train``); this module only holds the
configurations and the presets found to work.  Outputs go to ``runs/`` unless ``--out`` says otherwise,
and an existing checkpoint (a shipped one included) is never replaced without ``--overwrite``; the
output location is checked (created and test-written) before any training.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import jax

from cpjax import zoo
from cpjax.cli import parse, parse_overrides
from cpjax.envs import ENV_NAMES, make
from cpjax.evaluation import natural_return
from cpjax.models.dynamics import LearnedModel
from cpjax.studies.runs import ensure_writable
from cpjax.models.train import ModelTrainConfig, collect_transitions, evaluate_model, split_holdout, train_model


def check_output(out: str, overwrite: bool) -> None:
    """Refuse to replace an existing checkpoint unless asked; create and test-write its folder now.

    Raises:
      FileExistsError: ``out.msgpack`` or ``out.json`` exists and ``overwrite`` is False.
    """
    path = Path(out)
    existing = [str(path.with_suffix(s)) for s in (".msgpack", ".json") if path.with_suffix(s).exists()]
    if existing and not overwrite:
        raise FileExistsError(f"{existing[0]} exists; pass --overwrite to replace it, or another --out")
    ensure_writable(path.parent)


# Per-env hyper-parameters found to work (CPU, minutes); override any with --set key=value.
PRESETS: dict[tuple[str, str], dict] = {
    ("driving", "ddpg"): dict(num_envs=16, total_steps=1_000_000, batch_size=256, learning_starts=5_000,
                              noise_std=0.05, actor_lr=1e-4, actor_hidden=(64, 64), critic_hidden=(256, 256),
                              steps_per_call=500, updates_per_step=1, eval_steps=400, reward_scale=0.1),
    ("driving", "td3"): dict(num_envs=16, total_steps=300_000, batch_size=256, learning_starts=5_000,
                             noise_std=0.2, actor_hidden=(64, 64), critic_hidden=(256, 256), td3=True,
                             steps_per_call=500, eval_steps=400, reward_scale=0.1),
    ("driving-discrete", "ppo"): dict(num_envs=32, rollout_len=128, total_steps=2_000_000, epochs=4,
                                      minibatches=8, lr=3e-4, ent_coef=0.01, actor_hidden=(64, 64),
                                      critic_hidden=(64, 64), iters_per_call=10, eval_steps=400,
                                      reward_scale=0.1, normalize_obs=False),
    ("driving", "ppo"): dict(num_envs=32, rollout_len=128, total_steps=2_000_000, epochs=4,
                             minibatches=8, lr=3e-4, actor_hidden=(64, 64), critic_hidden=(64, 64),
                             iters_per_call=10, eval_steps=400, reward_scale=0.1),
}
# MuJoCo (Brax/MJX) PPO, sized for one GPU; on a CPU pass smaller --set num_envs=... values.
MUJOCO_PPO = dict(num_envs=2048, rollout_len=32, total_steps=30_000_000, epochs=4, minibatches=32, lr=3e-4,
                  actor_hidden=(64, 64), critic_hidden=(256, 256), normalize_obs=True, iters_per_call=5,
                  eval_steps=1000, eval_envs=64, reward_scale=0.1, anneal_lr=True, ent_coef=0.0)


@dataclass(frozen=True)
class TrainVictimConfig:
    """Train a victim policy on a cpjax environment."""

    env: str = field(default="driving", metadata={"help": f"one of {', '.join(ENV_NAMES)}"})
    algo: Literal["ddpg", "td3", "ppo"] = field(default="ddpg", metadata={"help": "learning algorithm"})
    seed: int = field(default=0, metadata={"help": "training seed"})
    total_steps: int = field(default=0, metadata={"help": "env steps (0: the preset's)"})
    set: tuple[str, ...] = field(default=(), metadata={"help": "config overrides key=value"})
    out: str = field(default="", metadata={"help": "output checkpoint path without suffix (default: runs/victims/<env>/victim_<algo>)"})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing checkpoint at --out (shipped ones included)"})
    run_dir: str = field(default="runs", metadata={"help": "where the resumable training state goes"})
    resume: bool = field(default=False, metadata={"help": "resume the training state from run_dir"})
    eval_seeds: int = field(default=20, metadata={"help": "evaluation episodes"})
    progress: bool = field(default=True, metadata={"help": "show a progress bar"})
    max_minutes: float = field(default=0.0, metadata={"help": "stop training after this wall time (0: none)"})
    log_every: int = field(default=0, metadata={"help": "print a progress line every N calls (0: never)"})

    def __post_init__(self):
        if self.env not in ENV_NAMES:
            raise ValueError(f"unknown env {self.env!r}; allowed: {', '.join(ENV_NAMES)}")
        if self.total_steps < 0:
            raise ValueError(f"--total-steps must be >= 0 (0: the preset's), got {self.total_steps}")
        if self.eval_seeds < 1:
            raise ValueError(f"--eval-seeds must be >= 1, got {self.eval_seeds}")
        if self.max_minutes < 0:
            raise ValueError(f"--max-minutes must be >= 0, got {self.max_minutes}")


def train_victim_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax train-victim`` command."""
    cfg = parse(TrainVictimConfig, argv)
    out = cfg.out or f"runs/victims/{cfg.env}/victim_{cfg.algo}"
    check_output(out, cfg.overwrite)
    env = make(cfg.env)
    preset = dict(PRESETS.get((cfg.env, cfg.algo), MUJOCO_PPO if cfg.algo == "ppo" else {}))
    preset["seed"] = cfg.seed
    if cfg.total_steps:
        preset["total_steps"] = cfg.total_steps
    preset.update(parse_overrides(cfg.set))
    if cfg.algo == "ppo":
        from cpjax.agents.ppo.train import PPOConfig as C, export_policy, train
    else:
        from cpjax.agents.ddpg.train import DDPGConfig as C, export_policy, train

        preset["td3"] = cfg.algo == "td3" or preset.get("td3", False)
    valid = {f.name for f in dataclasses.fields(C)}
    bad = sorted(set(preset) - valid)
    if bad:
        raise ValueError(f"unknown {cfg.algo} config keys {bad}; allowed: {sorted(valid)}")
    tcfg = C(**preset)
    t0 = time.time()
    ckpt = f"{cfg.run_dir}/{cfg.env}_{cfg.algo}_s{cfg.seed}"
    calls = [0]

    def on_call(state, row) -> bool:
        calls[0] += 1
        if cfg.log_every and calls[0] % cfg.log_every == 0:
            print(json.dumps({k: round(v, 4) for k, v in row.items() if isinstance(v, float)}), flush=True)
        return bool(cfg.max_minutes) and time.time() - t0 > 60 * cfg.max_minutes

    trainer, state, history = train(tcfg, env, checkpoint_path=ckpt, checkpoint_every=10, resume=cfg.resume,
                                    progress=cfg.progress, on_call=on_call)
    wall = time.time() - t0
    policy, params = export_policy(trainer, state)
    ev = natural_return(env, env.default_params, policy, params, cfg.eval_seeds)
    command = "cpjax train-victim " + " ".join(argv if argv is not None else sys.argv[1:])
    zoo.save_victim(out, cfg.algo, tcfg, env, params, seed=cfg.seed, natural=ev, command=command.strip(),
                    train_wall_s=wall, env_steps=int(history[-1]["env_steps"]) if history else 0, history_tail=history[-3:])
    print(json.dumps({"out": out, "natural": ev, "train_wall_s": wall}, indent=1))
    return ev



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
    out: str = field(default="", metadata={"help": "output checkpoint path without suffix (default: runs/models/<env>/model)"})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing checkpoint at --out (shipped ones included)"})

    def __post_init__(self):
        if self.env not in ENV_NAMES:
            raise ValueError(f"unknown env {self.env!r}; allowed: {', '.join(ENV_NAMES)}")
        for name in ("num_envs", "steps", "epochs", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.random_prob <= 1.0:
            raise ValueError(f"random_prob must be in [0, 1], got {self.random_prob}")


def train_model_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax train-model`` command."""
    cfg = parse(TrainModelConfig, argv)
    out = cfg.out or f"runs/models/{cfg.env}/model"
    check_output(out, cfg.overwrite)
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
    command = "cpjax train-model " + " ".join(argv if argv is not None else sys.argv[1:])
    zoo.save_model(out, model, params, env, victim=vman.get("algo"), transitions=int(data.obs.shape[0] * data.obs.shape[1]),
                   heldout_errors=errors, train_loss_final=hist["train_loss"][-1], command=command.strip(), wall_s=wall,
                   random_prob=cfg.random_prob)
    print(json.dumps({"out": out, "errors": {k: v for k, v in errors.items() if "per_feature" not in k}, "wall_s": wall}, indent=1))
    return errors

