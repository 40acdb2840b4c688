"""``cpjax train-atari``: the Atari pixel victims (PPO on ale-py's vector env, the A3C network).

Trains, checkpoints every few iterations (``--resume`` continues; ``--max-minutes`` stops cleanly
so a run can be split over calls), then plays 20 greedy test games (no-op starts seeded 0..19;
the frames are ``AtariEnv``'s) and saves the victim with its natural return in the manifest.
Outputs go to ``runs/victims/<game>/victim_ppo_atari`` unless ``--out`` says otherwise; an existing
checkpoint (a shipped one included) is never replaced without ``--overwrite``.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from typing import Literal

from cpjax.cli import parse, with_overrides
from cpjax.studies.training import check_output

GAME_NAMES = ("pong", "breakout")


@dataclass(frozen=True)
class TrainAtariConfig:
    """Train an Atari pixel victim (PPO, Mnih et al. 2016's A3C network) on the real game."""

    game: Literal["pong", "breakout"] = field(default="pong", metadata={"help": "pong or breakout"})
    seed: int = field(default=0, metadata={"help": "training seed"})
    total_steps: int = field(default=0, metadata={"help": "agent steps (0: the preset's 10M, CleanRL's)"})
    set: tuple[str, ...] = field(default=(), metadata={"help": "PPO config overrides key=value (e.g. num_envs=32)"})
    threads: int = field(default=0, metadata={"help": "ALE emulator threads (0: ale-py's choice)"})
    out: str = field(default="", metadata={"help": "victim checkpoint path without suffix (default: runs/victims/<game>/victim_ppo_atari)"})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing checkpoint at --out"})
    run_dir: str = field(default="runs", metadata={"help": "where the resumable training state goes"})
    resume: bool = field(default=False, metadata={"help": "resume the training state from --run-dir"})
    checkpoint_every: int = field(default=10, metadata={"help": "save the training state every k iterations"})
    max_minutes: float = field(default=0.0, metadata={"help": "stop training after this wall time, save, and export what was trained (0: none)"})
    eval_episodes: int = field(default=20, metadata={"help": "greedy test games after training (0: none)"})
    log_every: int = field(default=0, metadata={"help": "print a progress line every k iterations (0: never)"})
    progress: bool = field(default=True, metadata={"help": "progress bars"})

    def __post_init__(self):
        if self.game not in GAME_NAMES:
            raise ValueError(f"unknown game {self.game!r}; allowed: {', '.join(GAME_NAMES)}")
        for name in ("total_steps", "threads", "eval_episodes", "log_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}")
        if self.checkpoint_every < 1:
            raise ValueError(f"--checkpoint-every must be >= 1, got {self.checkpoint_every}")
        if self.max_minutes < 0:
            raise ValueError(f"--max-minutes must be >= 0, got {self.max_minutes}")


def ppo_config(cfg: TrainAtariConfig):
    """``ATARI_PPO`` with the seed, run length and overrides (unknown keys refused, naming them)."""
    from cpjax.agents.ppo.atari import ATARI_PPO
    from cpjax.agents.ppo.train import PPOConfig

    preset = {**ATARI_PPO, "seed": cfg.seed}
    if cfg.total_steps:
        preset["total_steps"] = cfg.total_steps
    return with_overrides(PPOConfig, preset, cfg.set, "PPO")


def train_atari_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax train-atari`` command: returns the saved victim's summary."""
    cfg = parse(TrainAtariConfig, argv)
    out = cfg.out or f"runs/victims/{cfg.game}/victim_ppo_atari"
    check_output(out, cfg.overwrite)
    tcfg = ppo_config(cfg)  # bad overrides fail here, before any training

    import jax

    from cpjax import zoo
    from cpjax.agents.ppo.atari import ALGO, evaluate_atari, export_atari_policy, train_atari
    from cpjax.envs import make

    t0 = time.time()

    def on_call(state, row) -> bool:
        it = int(state.iteration)
        if cfg.log_every and it % cfg.log_every == 0:
            print(f"[{cfg.game}] env_steps {row['env_steps']:.0f}  wall {row['wall_s']:.0f} s  "
                  f"return {row['last_return']:.1f}  entropy {row['entropy']:.2f}", flush=True)
        return bool(cfg.max_minutes) and time.time() - t0 > 60.0 * cfg.max_minutes

    run_path = f"{cfg.run_dir}/{cfg.game}_ppo-atari_s{cfg.seed}"
    state, history = train_atari(tcfg, cfg.game, num_threads=cfg.threads, progress=cfg.progress,
                                 checkpoint_path=run_path, checkpoint_every=cfg.checkpoint_every, resume=cfg.resume,
                                 on_call=on_call)
    wall = time.time() - t0
    _, params = export_atari_policy(cfg.game, state)
    ev = (evaluate_atari(cfg.game, params, cfg.eval_episodes, seed=0, max_steps=tcfg.eval_steps,
                         num_threads=cfg.threads, progress=cfg.progress) if cfg.eval_episodes else None)
    env_steps = int(state.iteration) * tcfg.steps_per_iter
    command = "cpjax train-atari " + " ".join(argv if argv is not None else sys.argv[1:])
    zoo.save_victim(out, ALGO, tcfg, make(cfg.game), params, seed=cfg.seed, natural=ev, env_steps=env_steps,
                    network="a3c (Mnih et al. 2016)", train_wall_s_this_run=wall, train_state=run_path,
                    device=jax.devices()[0].device_kind, command=command.strip(),
                    history_tail=history[-3:])
    summary = {"victim": out, "env_steps": env_steps, "wall_s": wall,
               "natural": None if ev is None else {k: ev[k] for k in ("return_mean", "return_std")}}
    print(json.dumps(summary), flush=True)
    return summary
