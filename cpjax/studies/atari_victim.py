"""``cpjax train-atari``: the Atari pixel victims (A2C or PPO on ale-py's vector env, the A3C network).

Trains, saving the training state every few minutes (``--resume`` continues from it after any stop,
a kill included; ``--max-minutes`` stops cleanly so a run can be split over calls), plays 20 greedy
test games every ``--eval-every`` agent steps (no-op starts seeded 0..19; the frames are
``AtariEnv``'s), and at the end saves the victim with its natural return and the measured agent
steps per second in the manifest.  Outputs go to ``runs/victims/<game>/victim_<algo>_atari`` unless
``--out`` says otherwise; an existing checkpoint (a shipped one included) is never replaced without
``--overwrite``.
"""

from __future__ import annotations

import json
import math
from collections import deque
import sys
import time
from dataclasses import dataclass, field
from typing import Literal

from cpjax.config import flag, parse, with_overrides
from cpjax.protocol.runs import check_output

GAME_NAMES = ("pong", "breakout")
ALGO_NAMES = ("a2c", "ppo")


@dataclass(frozen=True)
class TrainAtariConfig:
    """Train an Atari pixel victim (A2C or PPO, Mnih et al. 2016's A3C network) on the real game."""

    game: Literal["pong", "breakout"] = field(default="pong", metadata={"help": "pong or breakout"})
    algo: Literal["a2c", "ppo"] = field(default="a2c", metadata={"help": "a2c (Baselines' Atari settings) or ppo (CleanRL's ppo_atari)"})
    seed: int = field(default=0, metadata={"help": "training seed"})
    total_steps: int = field(default=0, metadata={"help": "agent steps (0: the preset's 10M)"})
    set: tuple[str, ...] = field(default=(), metadata={"help": "A2C / PPO config overrides key=value (e.g. num_envs=32)"})
    threads: int = field(default=2, metadata={"help": "ALE emulator threads (0: ale-py's choice)"})
    out: str = field(default="", metadata={"help": "victim checkpoint path without suffix (default: runs/victims/<game>/victim_<algo>_atari)"})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing checkpoint at --out"})
    run_dir: str = field(default="runs", metadata={"help": "where the resumable training state goes"})
    resume: bool = field(default=False, metadata={"help": "resume the training state from --run-dir"})
    checkpoint_minutes: float = field(default=3.0, metadata={"help": "save the training state this often (wall minutes; 0: every iteration)"})
    eval_every: int = field(default=500_000, metadata={"help": "greedy test games every this many agent steps (0: only at the end)"})
    target_return: float = field(default=math.nan, metadata={"help": "stop once a test evaluation's mean return reaches this (nan: never)"})
    max_minutes: float = field(default=0.0, metadata={"help": "stop training after this wall time, save, and export what was trained (0: none)"})
    eval_episodes: int = field(default=20, metadata={"help": "greedy test games per evaluation (0: none)"})
    log_every: int = field(default=0, metadata={"help": "print a progress line every k iterations (0: never)"})
    progress: bool = field(default=True, metadata={"help": "progress bars"})

    def __post_init__(self):
        if self.game not in GAME_NAMES:
            raise ValueError(f"unknown game {self.game!r}; allowed: {', '.join(GAME_NAMES)}")
        if self.algo not in ALGO_NAMES:
            raise ValueError(f"unknown algo {self.algo!r}; allowed: {', '.join(ALGO_NAMES)}")
        for name in ("total_steps", "threads", "eval_every", "eval_episodes", "log_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"{flag(self, name)} must be >= 0, got {getattr(self, name)}")
        for name in ("checkpoint_minutes", "max_minutes"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{flag(self, name)} must be >= 0, got {getattr(self, name)}")


def learner_config(cfg: TrainAtariConfig):
    """``ATARI_A2C`` / ``ATARI_PPO`` with the seed, run length and overrides (unknown keys refused, naming them)."""
    from cpjax.agents.a2c import A2CConfig
    from cpjax.agents.ppo.atari import ATARI_A2C, ATARI_PPO
    from cpjax.agents.ppo.train import PPOConfig

    cls, preset, what = (A2CConfig, ATARI_A2C, "A2C") if cfg.algo == "a2c" else (PPOConfig, ATARI_PPO, "PPO")
    preset = {**preset, "seed": cfg.seed}
    if cfg.total_steps:
        preset["total_steps"] = cfg.total_steps
    return with_overrides(cls, preset, cfg.set, what)


def train_atari_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax train-atari`` command: returns the saved victim's summary."""
    cfg = parse(TrainAtariConfig, argv)
    out = cfg.out or f"runs/victims/{cfg.game}/victim_{cfg.algo}_atari"
    check_output(out, cfg.overwrite)
    tcfg = learner_config(cfg)  # bad overrides fail here, before any training

    import jax
    import numpy as np

    from cpjax import zoo
    from cpjax.agents.ppo.atari import algo_name, evaluate_atari, export_atari_policy, train_atari
    from cpjax.checkpoint import load_manifest
    from cpjax.envs import make

    t0 = time.time()
    algo = algo_name(tcfg)

    recent: deque = deque(maxlen=20)  # the last 20 training episodes' returns

    def on_call(state, row) -> bool:
        it = int(state.iteration)
        recent.extend([row["last_return"]] * int(row["episodes"]))
        if cfg.log_every and it % cfg.log_every == 0 or "eval_return" in row:
            ev = f"  test return {row['eval_return']:.2f}" if "eval_return" in row else ""
            mean = f"{np.mean(recent):.2f}" if recent else "-"
            print(f"[{cfg.game} {cfg.algo}] env_steps {row['env_steps']:.0f}  wall {row['wall_s']:.0f} s  "
                  f"{row['steps_per_s']:.0f} steps/s  return (last {len(recent)} episodes) {mean}  "
                  f"entropy {row['entropy']:.3f}  v_loss {row['v_loss']:.4f}{ev}", flush=True)
        return bool(cfg.max_minutes) and time.time() - t0 > 60.0 * cfg.max_minutes

    run_path = f"{cfg.run_dir}/{cfg.game}_{algo}_s{cfg.seed}"
    target = None if math.isnan(cfg.target_return) else cfg.target_return
    state, history = train_atari(tcfg, cfg.game, num_threads=cfg.threads, progress=cfg.progress,
                                 checkpoint_path=run_path, checkpoint_minutes=cfg.checkpoint_minutes,
                                 resume=cfg.resume, eval_every=cfg.eval_every if cfg.eval_episodes else 0,
                                 eval_episodes=max(cfg.eval_episodes, 1),
                                 target_return=target, on_call=on_call)
    wall = time.time() - t0
    _, params = export_atari_policy(cfg.game, state)
    ev = (evaluate_atari(cfg.game, params, cfg.eval_episodes, seed=0, max_steps=tcfg.eval_steps,
                         num_threads=cfg.threads, progress=cfg.progress) if cfg.eval_episodes else None)
    env_steps = int(state.iteration) * tcfg.steps_per_iter
    run = load_manifest(run_path)
    command = "cpjax train-atari " + " ".join(argv if argv is not None else sys.argv[1:])
    zoo.save_victim(out, algo, tcfg, make(cfg.game), params, seed=cfg.seed, natural=ev, env_steps=env_steps,
                    network="a3c (Mnih et al. 2016)", train_wall_s_this_run=wall, train_state=run_path,
                    agent_steps_per_s=run.get("agent_steps_per_s"), throughput=run.get("throughput", []),
                    evals=run.get("evals", []), device=jax.devices()[0].device_kind, command=command.strip(),
                    history_tail=history[-3:])
    summary = {"victim": out, "env_steps": env_steps, "wall_s": wall, "agent_steps_per_s": run.get("agent_steps_per_s"),
               "natural": None if ev is None else {k: ev[k] for k in ("return_mean", "return_std")}}
    print(json.dumps(summary), flush=True)
    return summary
