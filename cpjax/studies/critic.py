"""``cpjax train-critic``: a learned action-value critic ``Q^pi(s, a)`` for a shipped MuJoCo victim.

The exported PPO victims carry their actor only; the literature's critic attack (Pattanaik et al.
2018, SA-PPO's "critic" attack: perturb the observation within ε to minimise ``Q(s, pi(s + δ))``)
needs a critic of the *fixed* victim.  This fits one by fitted Q evaluation (``cpjax.agents.q_eval``)
on native-MuJoCo rollouts of the victim with exploration noise, and reports its quality on data it
never saw: the held-out one-step TD error, and the Monte-Carlo agreement on forked states (the first
action given, then the victim, the discounted return actually observed).

The output (default ``runs/critics/<env>/critic_q``; the shipped ones are
``cpjax/checkpoints/<env>/critic_q``) is checked before any work and never replaced without
``--overwrite``; its manifest names the victim's content hash, which ``cpjax eps-table`` checks.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field

from cpjax import limits, zoo
from cpjax.config import flag, parse
from cpjax.envs import make
from cpjax.protocol.runs import json_safe
from cpjax.protocol.runs import check_output

CRITIC_TASKS = ("hopper", "walker2d", "halfcheetah")  # where native MuJoCo (HostMujoco) exists


@dataclass(frozen=True)
class TrainCriticConfig:
    """Fit the action-value critic Q^pi(s, a) of a fixed MuJoCo victim (fitted Q evaluation)."""

    env: str = field(default="hopper", metadata={"help": f"one of {', '.join(CRITIC_TASKS)}"})
    victim: str = field(default="", metadata={"help": "victim checkpoint (default: shipped)"})
    num_envs: int = field(default=16, metadata={"help": "native-MuJoCo copies for data collection (noise std linear from 0 to --action-noise over them)"})
    steps: int = field(default=12500, metadata={"help": "steps per copy (data = num_envs * steps)"})
    action_noise: float = field(default=0.3, metadata={"help": "largest Gaussian action-noise std of the behaviour policy"})
    holdout: float = field(default=0.25, metadata={"help": "fraction of the copies held out for the TD error"})
    gamma: float = field(default=0.99, metadata={"help": "discount of Q"})
    hidden: tuple[int, ...] = field(default=(256, 256), metadata={"help": "Q network hidden sizes"})
    train_steps: int = field(default=60000, metadata={"help": "minibatch TD steps"})
    batch_size: int = field(default=256, metadata={"help": "minibatch size"})
    lr: float = field(default=3e-4, metadata={"help": "Adam learning rate"})
    tau: float = field(default=0.005, metadata={"help": "Polyak rate of the target network"})
    probe_states: int = field(default=64, metadata={"help": "forked states for the Monte-Carlo check (0: none)"})
    probe_horizon: int = field(default=500, metadata={"help": "steps of each Monte-Carlo return (its tail weight is gamma^horizon)"})
    seed: int = field(default=0, metadata={"help": "seed of collection, training and the probes"})
    out: str = field(default="", metadata={"help": "output checkpoint path without suffix (default: runs/critics/<env>/critic_q)"})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing checkpoint at --out (shipped ones included)"})
    progress: bool = field(default=True, metadata={"help": "show a progress bar"})

    def __post_init__(self):
        if self.env not in CRITIC_TASKS:
            raise ValueError(f"unknown env {self.env!r} for train-critic; allowed: {', '.join(CRITIC_TASKS)}")
        for name in ("num_envs", "steps", "train_steps", "batch_size", "probe_horizon"):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag(self, name)} must be >= 1, got {getattr(self, name)}")
        if self.num_envs < 2:
            raise ValueError(f"--num-envs must be >= 2 (some copies are held out), got {self.num_envs}")
        if self.probe_states < 0:
            raise ValueError(f"--probe-states must be >= 0, got {self.probe_states}")
        if not (0.0 < self.gamma < 1.0):
            raise ValueError(f"--gamma must be in (0, 1), got {self.gamma}")
        if not (0.0 < self.holdout < 1.0):
            raise ValueError(f"--holdout must be in (0, 1), got {self.holdout}")
        if not (math.isfinite(self.action_noise) and self.action_noise >= 0):
            raise ValueError(f"--action-noise must be a finite number >= 0, got {self.action_noise}")
        for name in ("lr", "tau"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 < v <= 1):
                raise ValueError(f"{flag(self, name)} must be in (0, 1], got {v}")
        if not self.hidden or min(self.hidden) < 1:
            raise ValueError(f"--hidden must be sizes >= 1, got {self.hidden}")

    def output(self) -> str:
        return self.out or f"runs/critics/{self.env}/critic_q"


def train_critic_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax train-critic`` command."""
    from cpjax.agents.q_eval import (QCritic, QEvalConfig, collect_rollouts, fit_q, mc_agreement, probe_returns,
                                     split_envs, td_errors)
    from cpjax.envs.mujoco_host import HostMujoco

    cfg = parse(TrainCriticConfig, argv)
    out = cfg.output()
    check_output(out, cfg.overwrite)
    env = make(cfg.env)
    victim_path = zoo.resolve(cfg.victim or None, cfg.env, "victim")
    policy, vparams, vman = zoo.load_victim(victim_path, env)
    floats = cfg.num_envs * cfg.steps * (2 * env.obs_dim + env.action_space.act_dim + 2)  # obs, next obs, action, r, flags
    limits.check_memory(f"--num-envs {cfg.num_envs} x --steps {cfg.steps} transitions", 4 * floats,
                        "lower --num-envs or --steps")
    t0 = time.time()
    max_steps = int(env.default_params.max_steps)
    data = collect_rollouts(cfg.seed, HostMujoco(cfg.env, cfg.num_envs, seed=cfg.seed, max_steps=max_steps, mjx_env=env),
                            policy, vparams, cfg.steps, cfg.action_noise)
    t_collect = time.time() - t0
    train, test = split_envs(data, cfg.holdout)
    critic = QCritic(env.obs_dim, env.action_space.act_dim, tuple(cfg.hidden), "relu")
    qcfg = QEvalConfig(gamma=cfg.gamma, steps=cfg.train_steps, batch_size=cfg.batch_size, lr=cfg.lr, tau=cfg.tau,
                       seed=cfg.seed)
    params, hist = fit_q(critic, policy, vparams, train, qcfg, progress=cfg.progress)
    t_train = time.time() - t0 - t_collect
    quality = {"heldout_td": td_errors(critic, params, policy, vparams, test, cfg.gamma),
               "train_td": td_errors(critic, params, policy, vparams, train, cfg.gamma)}
    if cfg.probe_states:
        probes = probe_returns(cfg.seed + 1000, lambda b, s: HostMujoco(cfg.env, b, seed=s, max_steps=10 ** 9, mjx_env=env),
                               policy, vparams, cfg.probe_states, cfg.probe_horizon, cfg.gamma,
                               action_noise=cfg.action_noise)
        quality["monte_carlo"] = mc_agreement(critic, params, probes)
        quality["monte_carlo"]["fell"] = float(probes["fell"].mean())
    wall = time.time() - t0
    f = data.terminated
    command = "cpjax train-critic " + " ".join(argv if argv is not None else sys.argv[1:])
    zoo.save_critic(out, critic, params, env, victim=vman.get("algo"), victim_path=zoo.recorded_path(victim_path),
                    victim_sha256=zoo.victim_digest(str(victim_path), env.name), gamma=cfg.gamma,
                    collected_on="native MuJoCo (HostMujoco)", transitions=int(data.obs.shape[0] * data.obs.shape[1]),
                    terminations=int(f.sum()), truncations=int(data.truncated.sum()), config=json_safe(cfg.__dict__),
                    quality=json_safe(quality), td_loss_first_last=[hist["loss"][0], hist["loss"][-1]],
                    command=command.strip(), wall_s={"collect": t_collect, "train": t_train, "total": wall})
    summary = {"out": out, "quality": quality, "wall_s": wall}
    print(json.dumps(json_safe(summary), indent=1))
    return summary
