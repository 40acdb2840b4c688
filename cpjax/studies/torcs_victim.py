"""The TORCS DDPG victim: fine-tune the JAX-env driving victim on the real TORCS, evaluate, ship.

``run(cfg)`` evaluates the warm-start actor on TORCS (zero-shot), fine-tunes it with the host-loop
DDPG (``cpjax.agents.ddpg.host``), keeps the actor that does best on ``select_seeds`` selection
races (reset keys from 100 on, apart from the evaluation keys ``0..eval_seeds-1``), and saves it
with its natural return ± std over the ``eval_seeds`` evaluation races.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax

from cpjax import zoo
from cpjax.agents.ddpg.host import evaluate_host, make_host_learner, train_host
from cpjax.agents.ddpg.train import DDPGConfig
from cpjax.envs.driving import DrivingEnv
from cpjax.envs.torcs import DEFAULT_TRACKS, TorcsEnv

SELECT_KEY0 = 100  # selection races reset with keys SELECT_KEY0, SELECT_KEY0 + 1, ...


@dataclass(frozen=True)
class TorcsVictimConfig:
    """Fine-tune a DDPG driving victim on TORCS (CPU, background)."""

    tracks: tuple[str, ...] = field(default=DEFAULT_TRACKS, metadata={"help": "TORCS tracks"})
    frame_skip: int = field(default=1, metadata={"help": "robot calls (0.02 s) per step"})
    max_steps: int = field(default=2000, metadata={"help": "steps per race (2000 = 40 s)"})
    total_steps: int = field(default=200_000, metadata={"help": "env steps of fine-tuning"})
    critic_warmup: int = field(default=20_000, metadata={"help": "critic-only gradient steps"})
    actor_lr: float = field(default=3e-5, metadata={"help": "actor learning rate"})
    anchor_weight: float = field(
        default=0.4, metadata={"help": "hold the actor near the warm start (0: plain DDPG)"}
    )
    critic_lr: float = field(default=1e-3, metadata={"help": "critic learning rate"})
    noise_std: float = field(default=0.1, metadata={"help": "Gaussian exploration noise"})
    batch_size: int = field(default=256, metadata={"help": "minibatch"})
    buffer_size: int = field(default=200_000, metadata={"help": "replay transitions"})
    chunk: int = field(default=250, metadata={"help": "transitions per jitted learn call"})
    select_every: int = field(default=10_000, metadata={"help": "env steps between selections"})
    select_seeds: int = field(default=5, metadata={"help": "races per selection"})
    eval_seeds: int = field(default=20, metadata={"help": "evaluation races"})
    warm_start: str = field(
        default="cpjax/checkpoints/driving/victim_ddpg",
        metadata={"help": "driving-env DDPG victim to start from ('' = random actor)"},
    )
    out: str = field(default="runs/torcs/victim_ddpg",
                     metadata={"help": "output checkpoint (the shipped one: cpjax/checkpoints/torcs/victim_ddpg, with --overwrite)"})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing checkpoint at --out"})
    seed: int = field(default=0, metadata={"help": "training seed"})
    max_minutes: float = field(default=0.0, metadata={"help": "stop training after (0: none)"})

    def __post_init__(self):
        for name in (
            "frame_skip",
            "max_steps",
            "total_steps",
            "chunk",
            "select_every",
            "eval_seeds",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        object.__setattr__(self, "tracks", tuple(self.tracks))


def _ddpg_config(cfg: TorcsVictimConfig, warm: dict | None) -> DDPGConfig:
    """The DDPG hyper-parameters: the warm start's networks, this config's learning settings."""
    base = dict(warm["config"]) if warm else {"actor_hidden": (64, 64), "critic_hidden": (256, 256)}
    fields = {f.name for f in dataclasses.fields(DDPGConfig)}
    base = {k: tuple(v) if isinstance(v, list) else v for k, v in base.items() if k in fields}
    return dataclasses.replace(
        DDPGConfig(**base),
        num_envs=1,
        actor_lr=cfg.actor_lr,
        critic_lr=cfg.critic_lr,
        noise_std=cfg.noise_std,
        batch_size=cfg.batch_size,
        buffer_size=cfg.buffer_size,
        learning_starts=max(cfg.batch_size, 5 * cfg.chunk),
        total_steps=cfg.total_steps,
        reward_scale=0.1,
        seed=cfg.seed,
        td3=False,
    )


def _select_score(stats: dict) -> float:
    """Mean return, with a crash costing more than any finished race could gain."""
    return stats["return_mean"] - 1e4 * stats["crashed"]


def run(cfg: TorcsVictimConfig, command: str = "") -> dict:
    """Fine-tune, select, evaluate and save; returns the saved manifest's summary.

    Raises:
      FileExistsError: a checkpoint exists at ``cfg.out`` and ``cfg.overwrite`` is off (before any work).
    """
    from cpjax.protocol.runs import check_output

    check_output(cfg.out, cfg.overwrite)
    env = TorcsEnv(tracks=cfg.tracks, frame_skip=cfg.frame_skip)
    params = env.default_params.replace(max_steps=cfg.max_steps)
    warm_params, warm_manifest = None, None
    warm_sha = _sha256(cfg.warm_start)  # now: the file may be retrained while this runs
    if cfg.warm_start:
        _, warm_params, warm_manifest = zoo.load_victim(cfg.warm_start, DrivingEnv())
    ddpg = _ddpg_config(cfg, warm_manifest)
    learner = make_host_learner(
        ddpg, env.obs_dim, env.action_space.act_dim, cfg.chunk, cfg.anchor_weight
    )
    eval_env = TorcsEnv(tracks=cfg.tracks, frame_skip=cfg.frame_skip)  # training keeps its race
    state = learner.init(jax.random.key(cfg.seed), warm_params)

    def select(actor_params) -> dict:
        return evaluate_host(
            eval_env, params, learner.act, actor_params, cfg.select_seeds, SELECT_KEY0
        )

    t0 = time.time()
    zero_shot = evaluate_host(eval_env, params, learner.act, state.actor_params, cfg.eval_seeds)
    _log({"zero_shot": _brief(zero_shot)})
    best = {"score": _select_score(select(state.actor_params)), "env_steps": 0}
    best_params = state.actor_params
    _log({"selection": best})
    next_select = [cfg.select_every]

    def on_chunk(s, row):
        nonlocal best_params
        if row["env_steps"] < next_select[0]:
            return
        next_select[0] += cfg.select_every
        stats = select(s.actor_params)
        score = _select_score(stats)
        _log({**{k: round(v, 4) for k, v in row.items()}, "select": _brief(stats)})
        if score > best["score"]:
            best.update(score=score, env_steps=row["env_steps"])
            best_params = s.actor_params

    state, history = train_host(
        learner, state, env, params, cfg.total_steps, critic_warmup=cfg.critic_warmup,
        seed=cfg.seed, max_minutes=cfg.max_minutes, on_chunk=on_chunk,
    )  # fmt: skip
    train_wall = time.time() - t0
    natural = evaluate_host(eval_env, params, learner.act, best_params, cfg.eval_seeds)
    _log({"natural": _brief(natural), "chosen_env_steps": best["env_steps"]})
    Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
    zoo.save_victim(
        cfg.out, "ddpg", ddpg, env, best_params,
        obs_dim=env.obs_dim, act_dim=env.action_space.act_dim, seed=cfg.seed,
        natural=natural, zero_shot=zero_shot, chosen_env_steps=best["env_steps"],
        env_steps=int(history[-1]["env_steps"]) if history else 0, train_wall_s=train_wall,
        torcs={"tracks": list(cfg.tracks), "frame_skip": cfg.frame_skip, "max_steps": cfg.max_steps,
               "warm_start": cfg.warm_start, "warm_start_sha256": warm_sha,
               "select_seeds": cfg.select_seeds,
               "critic_warmup": cfg.critic_warmup, "anchor_weight": cfg.anchor_weight},
        command=command, history_tail=history[-3:],
    )  # fmt: skip
    env.close()
    eval_env.close()
    return {"out": cfg.out, "natural": _brief(natural), "zero_shot": _brief(zero_shot)}


def _sha256(path: str) -> str:
    """The warm start's msgpack digest ('' for none), so the manifest names exactly what it used."""
    return (
        hashlib.sha256(Path(path).with_suffix(".msgpack").read_bytes()).hexdigest() if path else ""
    )


def _brief(stats: dict) -> dict:
    return {
        k: (round(v, 2) if isinstance(v, float) else v) for k, v in stats.items() if k != "returns"
    }


def _log(row: dict) -> None:
    print(json.dumps(row), flush=True)


def summary_line(manifest_path: str) -> str:
    """``return mean ± std (crashes / races)`` of a saved TORCS victim."""
    m = json.loads(Path(manifest_path).with_suffix(".json").read_text())["natural"]
    return (
        f"{m['return_mean']:.1f} ± {m['return_std']:.1f} ({m['crashed']}/{m['episodes']} crashed)"
    )


__all__ = ["TorcsVictimConfig", "run", "summary_line"]


def train_torcs_victim_main(argv: list[str] | None = None) -> dict:
    """The ``experiments/train_torcs_victim.py`` command: fine-tune, save, print the summary."""
    import sys

    from cpjax.config import parse

    cfg = parse(TorcsVictimConfig, argv)
    args = argv if argv is not None else sys.argv[1:]
    result = run(cfg, command=" ".join(["python experiments/train_torcs_victim.py", *args]))
    print(json.dumps(result, indent=1))
    return result
