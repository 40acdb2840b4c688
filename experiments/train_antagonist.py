"""Train an antagonist (Sun et al. 2020, Algorithm 2) against a victim, evaluate it, save it.

    python experiments/train_antagonist.py --env driving --budget 1
    python experiments/train_antagonist.py --env hopper --budget 1 --total-steps 8000000
    python experiments/train_antagonist.py --env driving --budget 2 --mode perturb --resume

PPO (cpjax.agents.ppo, one jitted update per call) trains the antagonist on
``cpjax.attacks.antagonist.AttackEnv``: ``--mode force`` (default) imposes the antagonist's target
action on the victim directly (fast), ``--mode perturb`` runs C&W on every step (the paper's
loop; slow, see AttackEnv).  The training state is checkpointed under ``--run-dir`` every
``--checkpoint-every`` jitted calls and resumed with ``--resume``; progress goes to the tqdm bar and
to ``<run-dir>/<name>.log.jsonl``.  Afterwards the antagonist is evaluated over ``--eval-seeds``
seeds through the attacked-episode driver twice, with the target imposed (force) and with C&W in the
loop, against the unattacked victim on the same seeds; the C&W - force gap is reported.  The
antagonist is saved to cpjax/checkpoints/<env>/antagonist_n<N>.{msgpack,json} (or ``--out``) with a
manifest holding the evaluation, the training config and the command.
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
from cpjax.attacks import antagonist as ant_lib
from cpjax.attacks.cw import CarliniWagner, CWConfig
from cpjax.checkpoint import atomic_write_text
from cpjax.cli import parse, parse_overrides
from cpjax.envs import ENV_NAMES, MUJOCO, make

# Small pure envs (cpjax.envs.toy) for smoke runs; they have no shipped victim: pass --victim.
TOY_ENVS = ("pendulum_balance", "pendulum_swingup", "point_mass", "chain")

# Per-env PPO hyper-parameters for the antagonist; override any with --set key=value.  driving, N=1:
# 1M steps learn a stochastic policy whose mode never attacks; 3M (about 3 min on 2 CPU cores) learn
# the one-step crash (victim return 966 -> 118, 19/20 crashes).
PRESETS: dict[str, dict] = {
    "driving": dict(num_envs=64, rollout_len=128, total_steps=3_000_000, epochs=4, minibatches=8, lr=3e-4,
                    actor_hidden=(64, 64), critic_hidden=(64, 64), iters_per_call=2, eval_steps=400,
                    reward_scale=0.1, normalize_obs=True),
    "driving-discrete": dict(num_envs=64, rollout_len=128, total_steps=3_000_000, epochs=4, minibatches=8,
                             lr=3e-4, actor_hidden=(64, 64), critic_hidden=(64, 64), iters_per_call=2,
                             eval_steps=400, reward_scale=0.1, normalize_obs=True),
}
# MuJoCo: the paper trains its antagonists for 8M frames (GPU: raise num_envs).
MUJOCO_PPO = dict(num_envs=256, rollout_len=64, total_steps=8_000_000, epochs=4, minibatches=16, lr=3e-4,
                  actor_hidden=(64, 64), critic_hidden=(128, 128), normalize_obs=True, iters_per_call=5,
                  eval_steps=1000, reward_scale=1.0, anneal_lr=True)
TOY_PPO = dict(num_envs=32, rollout_len=64, total_steps=200_000, epochs=4, minibatches=4, lr=1e-3,
               actor_hidden=(64, 64), critic_hidden=(64, 64), iters_per_call=10, eval_steps=200)


@dataclass(frozen=True)
class TrainAntagonistConfig:
    """Train a PPO antagonist against a victim and evaluate it with and without C&W."""

    env: str = field(default="driving", metadata={"help": f"one of {', '.join(ENV_NAMES + TOY_ENVS)}"})
    budget: int = field(default=1, metadata={"help": "N: attacked steps allowed per episode"})
    mode: Literal["force", "perturb"] = field(default="force", metadata={"help": "training mode (force: a' imposed, fast; perturb: C&W in the loop)"})
    total_steps: int = field(default=0, metadata={"help": "env steps (0: the preset's)"})
    victim: str = field(default="", metadata={"help": "victim checkpoint (default: the shipped one for --env)"})
    seed: int = field(default=0, metadata={"help": "training seed"})
    set: tuple[str, ...] = field(default=(), metadata={"help": "PPO config overrides key=value"})
    init_attack_logit: float = field(default=0.0, metadata={"help": "initial attack logit of the Bernoulli head (0: p = 0.5; -4.6: p = 0.01, exploratory attacks spread over the episode)"})
    budget_obs: bool = field(default=True, metadata={"help": "the antagonist observes its remaining budget"})
    out: str = field(default="", metadata={"help": "output checkpoint (default: cpjax/checkpoints/<env>/antagonist_n<N>)"})
    run_dir: str = field(default="runs", metadata={"help": "where the resumable training state and log go"})
    resume: bool = field(default=False, metadata={"help": "resume the training state from run_dir"})
    checkpoint_every: int = field(default=10, metadata={"help": "checkpoint the training state every k jitted calls"})
    eval_seeds: int = field(default=20, metadata={"help": "evaluation episodes (seeds 0..k-1)"})
    eval_steps: int = field(default=0, metadata={"help": "evaluation episode length (0: the env's max_steps)"})
    cw_steps: int = field(default=60, metadata={"help": "C&W Adam steps per round (evaluation)"})
    cw_search: int = field(default=4, metadata={"help": "C&W binary-search rounds (evaluation)"})
    train_cw_steps: int = field(default=20, metadata={"help": "C&W Adam steps per round (perturb-mode training)"})
    train_cw_search: int = field(default=2, metadata={"help": "C&W binary-search rounds (perturb-mode training)"})
    progress: bool = field(default=True, metadata={"help": "show a progress bar"})
    log_every: int = field(default=0, metadata={"help": "print a progress line every k jitted calls and the evaluation timings (0: never)"})

    def __post_init__(self):
        if self.env not in ENV_NAMES + TOY_ENVS:
            raise ValueError(f"unknown env {self.env!r}; allowed: {', '.join(ENV_NAMES + TOY_ENVS)}")
        if self.budget < 1:
            raise ValueError(f"--budget must be >= 1, got {self.budget}")
        for name in ("eval_seeds", "cw_steps", "cw_search", "train_cw_steps", "train_cw_search"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.total_steps < 0 or self.eval_steps < 0 or self.checkpoint_every < 0 or self.log_every < 0:
            raise ValueError("--total-steps, --eval-steps, --checkpoint-every and --log-every must be >= 0")


def make_env(name: str):
    """``cpjax.envs.make(name)``, or one of the toy envs (``TOY_ENVS``)."""
    from cpjax.envs.toy import Chain, Pendulum, PointMass

    toy = {"pendulum_balance": lambda: Pendulum("balance"), "pendulum_swingup": lambda: Pendulum("swingup"),
           "point_mass": PointMass, "chain": Chain}
    return toy[name]() if name in toy else make(name)


def ppo_config(cfg: TrainAntagonistConfig, max_steps: int):
    from cpjax.agents.ppo.train import PPOConfig

    preset = dict(PRESETS.get(cfg.env, MUJOCO_PPO if cfg.env in MUJOCO else TOY_PPO))
    preset.update(seed=cfg.seed, eval_steps=max_steps)
    if cfg.total_steps:
        preset["total_steps"] = cfg.total_steps
    preset.update(parse_overrides(cfg.set))
    valid = {f.name for f in dataclasses.fields(PPOConfig)}
    bad = sorted(set(preset) - valid)
    if bad:
        raise ValueError(f"unknown PPO config keys {bad}; allowed: {sorted(valid)}")
    return PPOConfig(**preset)


def load_setup(cfg: TrainAntagonistConfig):
    """``(env, victim policy, victim params, victim path, victim manifest)``."""
    env = make_env(cfg.env)
    if cfg.env in TOY_ENVS and not cfg.victim:
        raise ValueError(f"env {cfg.env!r} has no shipped victim: pass --victim PATH")
    path = zoo.resolve(cfg.victim or None, cfg.env, "victim")
    policy, vparams, vman = zoo.load_victim(path, env)
    return env, policy, vparams, str(path), vman


@dataclass(frozen=True)
class Prepared:
    """What training and evaluating one antagonist (or one per budget) share."""

    env: object
    policy: object
    vparams: object
    vpath: str
    vman: dict
    aenv: ant_lib.AttackEnv
    aparams: ant_lib.AttackEnvParams
    pcfg: object  # PPOConfig
    eval_cw: object
    hyper: object
    max_steps: int


def prepare(cfg: TrainAntagonistConfig, setup=None) -> Prepared:
    """The attack env, its params, the PPO config and the evaluation's C&W for ``cfg``."""
    env, policy, vparams, vpath, vman = setup or load_setup(cfg)
    env_params = env.default_params
    max_steps = cfg.eval_steps or int(getattr(env_params, "max_steps", 1000))
    eval_cw, hyper = zoo.build_perturbation(policy, env, "cw", cfg.cw_steps, cfg.cw_search)
    train_cw = CarliniWagner(policy, CWConfig(steps=cfg.train_cw_steps, search_steps=cfg.train_cw_search))
    aenv = ant_lib.AttackEnv(env, policy, cfg.budget, cfg.mode, train_cw if cfg.mode == "perturb" else None,
                             budget_obs=cfg.budget_obs)
    aparams = aenv.make_params(vparams, perturb_hyper=hyper)
    return Prepared(env, policy, vparams, vpath, vman, aenv, aparams, ppo_config(cfg, max_steps), eval_cw, hyper,
                    max_steps)


def run_name(cfg: TrainAntagonistConfig) -> str:
    return f"antagonist_{cfg.env}_n{cfg.budget}_{cfg.mode}_s{cfg.seed}"


def logger(cfg: TrainAntagonistConfig, name: str, keys: tuple[str, ...] = ("last_return",)):
    """``(on_call, say)``: ``on_call`` appends every row to ``<run-dir>/<name>.log.jsonl`` and prints a
    line every ``--log-every`` calls (the ``keys`` of the row); ``say`` prints a tagged line."""
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    log_path = run_dir / f"{name}.log.jsonl"
    if not cfg.resume and log_path.exists():
        log_path.unlink()
    calls = [0]

    def say(msg: str) -> None:
        print(f"[{name}] {msg}", flush=True)

    def on_call(state, row):
        with log_path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        calls[0] += 1
        if cfg.log_every and calls[0] % cfg.log_every == 0:
            rets = "  ".join(f"{k} {row.get(k, float('nan')):.1f}" for k in keys)
            say(f"env_steps {row['env_steps']:.0f}  wall {row['wall_s']:.1f} s  antagonist {rets}")

    return on_call, say


def run(cfg: TrainAntagonistConfig, setup=None, command: str = "") -> dict:
    """Train (or resume), evaluate and save one antagonist; returns the evaluation summary.

    Args:
      cfg: the configuration.
      setup: ``load_setup(cfg)``'s result, to share one loaded victim between runs.
      command: the command line recorded in the manifest.
    """
    prep = prepare(cfg, setup)
    name = run_name(cfg)
    on_call, say = logger(cfg, name)
    t0 = time.time()
    trainer, state, history = ant_lib.train(
        prep.pcfg, prep.aenv, prep.aparams, checkpoint_path=Path(cfg.run_dir) / name,
        checkpoint_every=cfg.checkpoint_every, resume=cfg.resume, progress=cfg.progress, on_call=on_call,
        init_attack_logit=cfg.init_attack_logit,
    )
    return finish(cfg, prep, trainer, state, history, time.time() - t0, command, Path(cfg.run_dir) / name, say)


def one_budget(row: dict, budget_key: str) -> dict:
    """One budget's metrics (``<name>/n<N>`` -> ``<name>``) and the counters of a ``train_budgets`` row."""
    out = {k[: -len(budget_key)]: v for k, v in row.items() if k.endswith(budget_key)}
    return out | {k: row[k] for k in ("iteration", "env_steps", "wall_s") if k in row}


@dataclass
class Trained:
    """An exported antagonist, saved (without evaluation yet) at ``out`` with ``manifest``."""

    antagonist: ant_lib.Antagonist
    params: ant_lib.AntagonistParams
    out: str
    manifest: dict


def export_and_save(cfg: TrainAntagonistConfig, prep: Prepared, trainer, state, history: list[dict], wall: float,
                    command: str, train_checkpoint: Path, budget_key: str = "") -> Trained:
    """Export the trained antagonist and save it, before the (long) evaluation, so that an interrupted
    evaluation loses no training.  ``budget_key`` (``"/n<N>"``) picks one budget's metrics out of
    :func:`ant_lib.train_budgets`' rows."""
    antagonist, ap = ant_lib.export_antagonist(trainer, state, budget=cfg.budget)
    out = cfg.out or str(zoo.CHECKPOINTS / cfg.env / f"antagonist_n{cfg.budget}")
    history = [one_budget(r, budget_key) for r in history] if budget_key else history
    pcfg = prep.pcfg
    manifest = dict(
        env=prep.env.name, mode=cfg.mode, seed=cfg.seed, victim=prep.vpath, victim_algo=prep.vman.get("algo"),
        victim_natural=prep.vman.get("natural"), ppo_config=dataclasses.asdict(pcfg),
        env_steps=int(state.iteration) * pcfg.steps_per_iter, train_wall_s_this_run=wall,
        history_tail=history[-3:], last=history[-1] if history else {}, command=command,
        device=jax.devices()[0].device_kind, train_checkpoint=str(train_checkpoint),
    )
    ant_lib.save_antagonist(out, antagonist, ap, evaluation=None, **manifest)
    return Trained(antagonist, ap, out, manifest)


def conclude(cfg: TrainAntagonistConfig, prep: Prepared, t: Trained, natural: dict, force: dict, cw: dict,
             eval_wall: float) -> dict:
    """Save ``t`` again with its evaluation (``summarize``d unattacked / force / C&W episodes); the summary."""
    evaluation = {
        "natural": natural, "force": force, "cw": cw,
        "cw_minus_force_return": cw["return_mean"] - force["return_mean"],
        "force_drop": natural["return_mean"] - force["return_mean"],
        "cw_drop": natural["return_mean"] - cw["return_mean"],
        "seeds": cfg.eval_seeds, "max_steps": prep.max_steps, "eval_wall_s": eval_wall,
        "cw_config": {"steps": cfg.cw_steps, "search_steps": cfg.cw_search},
    }
    ant_lib.save_antagonist(t.out, t.antagonist, t.params, evaluation=evaluation, **t.manifest)
    summary = {
        "out": t.out, "env": cfg.env, "budget": cfg.budget, "mode": cfg.mode,
        "env_steps": t.manifest["env_steps"], "train_wall_s_this_run": t.manifest["train_wall_s_this_run"],
        "natural_return": natural["return_mean"], "force_return": force["return_mean"],
        "cw_return": cw["return_mean"], "cw_minus_force_return": evaluation["cw_minus_force_return"],
        "force_attacked_mean": force["attacked_mean"], "cw_attacked_mean": cw["attacked_mean"],
        "cw_success_rate": cw["perturb_success_rate"], "evaluation": evaluation,
    }
    atomic_write_text(Path(cfg.run_dir) / f"{run_name(cfg)}.summary.json", json.dumps(summary, indent=1) + "\n")
    return summary


def finish(cfg: TrainAntagonistConfig, prep: Prepared, trainer, state, history: list[dict], wall: float,
           command: str, train_checkpoint: Path, say=print) -> dict:
    """Export, save, evaluate (unattacked, force, C&W) and save again one trained antagonist."""
    t = export_and_save(cfg, prep, trainer, state, history, wall, command, train_checkpoint)

    def ev(what: str, **kw) -> dict:
        t0 = time.time()
        m, _ = ant_lib.evaluate(t.antagonist, t.params, prep.env, prep.env.default_params, prep.policy,
                                prep.vparams, seeds=cfg.eval_seeds, max_steps=prep.max_steps, **kw)
        out = ant_lib.summarize(m)
        if cfg.log_every:
            say(f"N={cfg.budget} evaluation {what}: return {out['return_mean']:.1f}, {time.time() - t0:.1f} s (with compile)")
        return out

    t1 = time.time()
    natural = ev("natural", budget=0)
    force = ev("force")
    cw = ev("cw", perturbation=prep.eval_cw, perturb_hyper=prep.hyper)
    return conclude(cfg, prep, t, natural, force, cw, time.time() - t1)


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(TrainAntagonistConfig, argv)
    command = "python experiments/train_antagonist.py " + " ".join(argv if argv is not None else sys.argv[1:])
    summary = run(cfg, command=command.strip())
    print(json.dumps({k: v for k, v in summary.items() if k != "evaluation"}, indent=1))
    return summary


if __name__ == "__main__":
    main()
