"""Training the victims and the prediction model (the ``cpjax train-victim`` / ``train-model`` commands).

Training loops are fully jitted (``cpjax.agents``, ``cpjax.models.train``); this module only holds the
configurations and the presets found to work.  Outputs go to ``runs/`` unless ``--out`` says otherwise,
and an existing checkpoint (a shipped one included) is never replaced without ``--overwrite``; the
output location is checked (created and test-written) before any training.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import jax

from cpjax import zoo
from cpjax.config import flag, parse, parse_overrides, with_overrides
from cpjax.envs import ATARI, ATARI_JAX, ENV_NAMES, make
from cpjax.evaluation import natural_return
from cpjax.agents.common import save_train_state
from cpjax.models.dynamics import LearnedModel
from cpjax.protocol.runs import check_output
from cpjax.models.train import ModelTrainConfig, collect_host_transitions, collect_transitions, evaluate_model, split_holdout, train_model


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
# The CPU path for the MuJoCo victims (``--algo ppo-host``: the rollout on native MuJoCo, the same
# model as the MJX env, cpjax.agents.ppo.host): RL Baselines3 Zoo's tuned PPO for Hopper-v3,
# Walker2d-v3 and HalfCheetah-v3 (hyperparams/ppo.yml; VecNormalize on observations and rewards),
# whose 1M-step agents score 2410 / 3479 / 5819 on Gym's tasks.  The zoo steps one env 512 steps per
# update; we step 8 envs 64 steps (the same 512 samples, minibatch size and epochs), 8x fewer Python
# calls per sample.
_ZOO_COMMON = dict(num_envs=8, rollout_len=64, clip_value=False, normalize_obs=True, anneal_lr=False,
                   total_steps=1_000_000, eval_steps=1000)
HOST_PRESETS: dict[str, dict] = {
    "hopper": dict(_ZOO_COMMON, minibatches=16, epochs=5, lr=9.80828e-05, gamma=0.999, gae_lambda=0.99, clip=0.2,
                   ent_coef=0.00229519, vf_coef=0.835671, max_grad_norm=0.7, init_log_std=-2.0, activation="relu",
                   actor_hidden=(256, 256), critic_hidden=(256, 256)),
    "walker2d": dict(_ZOO_COMMON, minibatches=16, epochs=20, lr=5.05041e-05, gamma=0.99, gae_lambda=0.95, clip=0.1,
                     ent_coef=0.000585045, vf_coef=0.871923, max_grad_norm=1.0, activation="tanh",
                     actor_hidden=(64, 64), critic_hidden=(64, 64)),
    "halfcheetah": dict(_ZOO_COMMON, minibatches=8, epochs=20, lr=2.0633e-05, gamma=0.98, gae_lambda=0.92, clip=0.1,
                        ent_coef=0.000401762, vf_coef=0.58096, max_grad_norm=0.8, init_log_std=-2.0, activation="relu",
                        actor_hidden=(256, 256), critic_hidden=(256, 256)),
}
# MuJoCo (Brax/MJX) PPO, sized for one GPU; on a CPU pass smaller --set num_envs=... values.
MUJOCO_PPO = dict(num_envs=2048, rollout_len=32, total_steps=30_000_000, epochs=4, minibatches=32, lr=3e-4,
                  actor_hidden=(64, 64), critic_hidden=(256, 256), normalize_obs=True, iters_per_call=5,
                  eval_steps=1000, eval_envs=64, reward_scale=0.1, anneal_lr=True, ent_coef=0.0)


@dataclass(frozen=True)
class TrainVictimConfig:
    """Train a victim policy on a cpjax environment."""

    env: str = field(default="driving", metadata={"help": f"one of {', '.join(ENV_NAMES)}"})
    algo: Literal["ddpg", "td3", "ppo", "ppo-host"] = field(
        default="ddpg", metadata={"help": "learning algorithm (ppo-host: PPO with the rollout on native MuJoCo, "
                                          "the CPU path for hopper / walker2d / halfcheetah)"})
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
    select_every: int = field(default=0, metadata={"help": "ppo-host: every N iterations evaluate on tuning seeds "
                                                           "and keep the best policy (0: keep the last)"})
    devices: str = field(default="1", metadata={"help": "ppo: data-parallel over this many devices ('all' or an int; "
                                                    "over several processes, the global mesh)"})

    def __post_init__(self):
        if self.env not in ENV_NAMES:
            raise ValueError(f"unknown env {self.env!r}; allowed: {', '.join(ENV_NAMES)}")
        if self.total_steps < 0:
            raise ValueError(f"--total-steps must be >= 0 (0: the preset's), got {self.total_steps}")
        if self.eval_seeds < 1:
            raise ValueError(f"--eval-seeds must be >= 1, got {self.eval_seeds}")
        if self.max_minutes < 0:
            raise ValueError(f"--max-minutes must be >= 0, got {self.max_minutes}")
        if self.algo == "ppo-host" and self.env not in HOST_PRESETS:
            raise ValueError(f"--algo ppo-host needs --env one of {', '.join(HOST_PRESETS)}, got {self.env!r}")
        if self.select_every < 0:
            raise ValueError(f"--select-every must be >= 0, got {self.select_every}")
        if self.devices not in ("1", "all") and self.algo != "ppo":
            raise ValueError(f"--devices {self.devices}: data-parallel training is --algo ppo's; got --algo {self.algo}")


def train_victim_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax train-victim`` command."""
    cfg = parse(TrainVictimConfig, argv)
    out = cfg.out or f"runs/victims/{cfg.env}/victim_{cfg.algo}"
    check_output(out, cfg.overwrite)
    if cfg.algo == "ppo-host":
        return _train_host_victim(cfg, out, argv)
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
    tcfg = with_overrides(C, preset, (), cfg.algo)
    t0 = time.time()
    ckpt = f"{cfg.run_dir}/{cfg.env}_{cfg.algo}_s{cfg.seed}"
    calls = [0]

    def on_call(state, row) -> bool:
        calls[0] += 1
        if cfg.log_every and calls[0] % cfg.log_every == 0:
            print(json.dumps({k: round(v, 4) for k, v in row.items() if isinstance(v, float)}), flush=True)
        return bool(cfg.max_minutes) and time.time() - t0 > 60 * cfg.max_minutes

    trainer, state, history = train(tcfg, env, checkpoint_path=ckpt, checkpoint_every=10, resume=cfg.resume,
                                    progress=cfg.progress, on_call=on_call,
                                    **({"devices": cfg.devices} if cfg.algo == "ppo" else {}))
    wall = time.time() - t0
    policy, params = export_policy(trainer, state)
    ev = natural_return(env, env.default_params, policy, params, cfg.eval_seeds)
    command = "cpjax train-victim " + " ".join(argv if argv is not None else sys.argv[1:])
    zoo.save_victim(out, cfg.algo, tcfg, env, params, seed=cfg.seed, natural=ev, command=command.strip(),
                    train_wall_s=wall, env_steps=int(history[-1]["env_steps"]) if history else 0, history_tail=history[-3:])
    print(json.dumps({"out": out, "natural": ev, "train_wall_s": wall}, indent=1))
    return ev



def _train_host_victim(cfg: TrainVictimConfig, out: str, argv: list[str] | None) -> dict:
    """``--algo ppo-host``: train on native MuJoCo, select on tuning seeds, report in the MJX env."""
    from cpjax.agents.ppo.host import export_host_policy, host_evaluate, train_host
    from cpjax.agents.ppo.train import PPOConfig

    preset = dict(HOST_PRESETS[cfg.env], seed=cfg.seed)
    if cfg.total_steps:
        preset["total_steps"] = cfg.total_steps
    tcfg = with_overrides(PPOConfig, preset, cfg.set, "ppo")
    mjx_env = make(cfg.env)
    t0 = time.time()
    run_path = f"{cfg.run_dir}/{cfg.env}_ppo-host_s{cfg.seed}"
    best_path = Path(run_path + "_best")  # the best state so far survives a kill: a resumed run keeps it
    best = _load_best(best_path, tcfg, mjx_env) if cfg.resume else None
    selections: list[dict] = list(best["selections"]) if best else []

    def consider(state) -> None:
        nonlocal best
        it = int(state.iteration)
        ev = host_evaluate(tcfg, mjx_env, state, episodes=10, seed=10_000)  # tuning seeds, never the test ones
        selections.append({"iteration": it, "env_steps": it * tcfg.steps_per_iter, **ev})
        print(json.dumps({"select": selections[-1]}), flush=True)
        if best is None or ev["return_mean"] > best["eval"]["return_mean"]:
            best = {"state": state, "eval": ev, "selections": selections}
            save_train_state(best_path, state, algo="ppo-host", env_name=cfg.env, config=tcfg,
                             extra={"iteration": it, "selection": ev, "selections": selections})

    def on_call(state, row) -> bool:
        it = int(state.iteration)
        if cfg.log_every and it % cfg.log_every == 0:
            print(json.dumps({k: round(v, 4) for k, v in row.items() if isinstance(v, float)}), flush=True)
        if cfg.select_every and it % cfg.select_every == 0:
            consider(state)
        return bool(cfg.max_minutes) and time.time() - t0 > 60 * cfg.max_minutes

    trainer, state, history = train_host(tcfg, cfg.env, checkpoint_path=run_path, checkpoint_every=50,
                                         resume=cfg.resume, progress=cfg.progress, on_call=on_call, mjx_env=mjx_env)
    wall = time.time() - t0
    if cfg.select_every:
        if not selections or selections[-1]["iteration"] != int(state.iteration):
            consider(state)
        state = best["state"]
    policy, params = export_host_policy(trainer, state)
    env = mjx_env
    natural = natural_return(env, env.default_params, policy, params, cfg.eval_seeds)
    command = "cpjax train-victim " + " ".join(argv if argv is not None else sys.argv[1:])
    zoo.save_victim(out, "ppo", tcfg, env, params, seed=cfg.seed, natural=natural, command=command.strip(),
                    selected_on_tuning=best["eval"] if cfg.select_every else None,
                    trainer="ppo-host (rollout on native MuJoCo, cpjax.agents.ppo.host)", train_wall_s=wall,
                    env_steps=int(state.iteration) * tcfg.steps_per_iter, selected_iteration=int(state.iteration),
                    selection=selections, selection_seeds="10000-10009 (native MuJoCo)", history_tail=history[-3:])
    print(json.dumps({"out": out, "natural": natural, "train_wall_s": wall}, indent=1))
    return natural


def _load_best(path: Path, tcfg, mjx_env) -> dict | None:
    """The best state a killed ``--select-every`` run saved, with its selection history (None if absent)."""
    from cpjax.agents.common import checkpoint_exists, load_train_state
    from cpjax.agents.ppo.host import host_state_template

    if not checkpoint_exists(path):
        return None
    state, manifest = load_train_state(path, lambda: host_state_template(tcfg, mjx_env), algo="ppo-host",
                                       env_name=mjx_env.name, config=tcfg)
    return {"state": state, "eval": manifest["selection"], "selections": manifest["selections"]}


@dataclass(frozen=True)
class TrainModelConfig:
    """Train the prediction model of the Critical Point attack."""

    env: str = field(default="driving", metadata={"help": f"one of {', '.join(ENV_NAMES + ATARI + ATARI_JAX)} (Atari: the RAM model)"})
    victim: str = field(default="", metadata={"help": "victim checkpoint, or module:factory (default: shipped)"})
    num_envs: int = field(default=64, metadata={"help": "parallel environments for data collection (Atari: games)"})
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
    collect: Literal["auto", "env", "host"] = field(
        default="auto", metadata={"help": "where the transitions come from: the env itself, or (hopper / walker2d / "
                                          "halfcheetah) its native-MuJoCo copy, ~50x faster on a CPU; auto: host where it exists"})

    def __post_init__(self):
        from cpjax.envs import worlds

        if worlds.is_world(self.env):  # gymnax:ID, brax:NAME, module:factory: the victim is the user's
            worlds.check_world(self.env)
            if not self.victim:
                raise ValueError(f"--env {self.env}: no victim is shipped for it; pass --victim module:factory")
        elif self.env not in ENV_NAMES + ATARI + ATARI_JAX:
            raise ValueError(f"unknown env {self.env!r}; allowed: {', '.join(ENV_NAMES + ATARI + ATARI_JAX)}, "
                             "gymnax:ID, brax:NAME, module:factory")
        if self.env in ATARI and self.collect == "env":
            raise ValueError(f"--collect env: {self.env} is not jittable; its RAM transitions come from the real game (auto)")
        if self.collect == "host" and self.env not in HOST_PRESETS:
            raise ValueError(f"--collect host needs --env one of {', '.join(HOST_PRESETS)}, got {self.env!r}")
        for name in ("num_envs", "steps", "epochs", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag(self, name)} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.random_prob <= 1.0:
            raise ValueError(f"random_prob must be in [0, 1], got {self.random_prob}")


def train_model_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax train-model`` command."""
    cfg = parse(TrainModelConfig, argv)
    out = cfg.out or f"runs/models/{cfg.env}/model"
    check_output(out, cfg.overwrite)
    env = make(cfg.env)
    if cfg.env in ATARI + ATARI_JAX:
        return _train_ram_model(cfg, env, out, argv)
    victim_path = cfg.victim if zoo.is_factory(cfg.victim) else zoo.resolve(cfg.victim or None, cfg.env, "victim")
    policy, vparams, vman = zoo.load_any_victim(victim_path, cfg.env, env)
    t0 = time.time()
    host = cfg.collect == "host" or (cfg.collect == "auto" and cfg.env in HOST_PRESETS)
    if host:
        from cpjax.envs.mujoco_host import HostMujoco

        henv = HostMujoco(cfg.env, cfg.num_envs, seed=cfg.seed, max_steps=int(env.default_params.max_steps), mjx_env=env)
        data = collect_host_transitions(cfg.seed, henv, policy, vparams, cfg.steps, cfg.random_prob, cfg.action_noise)
    else:
        data = collect_transitions(jax.random.key(cfg.seed), env, env.default_params, policy, vparams,
                                   cfg.num_envs, cfg.steps, cfg.random_prob, cfg.action_noise)
    train_data, test_data = split_holdout(data, 0.2)
    model = LearnedModel(env.obs_dim, env.action_space, cfg.hidden)
    params, hist = train_model(model, train_data, ModelTrainConfig(epochs=cfg.epochs, batch_size=cfg.batch_size, lr=cfg.lr, seed=cfg.seed))
    errors = evaluate_model(model, params, test_data, horizons=(1, 3, 5, 10))
    wall = time.time() - t0
    command = "cpjax train-model " + " ".join(argv if argv is not None else sys.argv[1:])
    zoo.save_model(out, model, params, env, victim=vman.get("algo"), victim_path=zoo.recorded_path(victim_path),
                   victim_digest=zoo.victim_digest(str(victim_path), env.name),
                   collected_on="native MuJoCo (HostMujoco)" if host else "the env", transitions=int(data.obs.shape[0] * data.obs.shape[1]),
                   heldout_errors=errors, train_loss_final=hist["train_loss"][-1], command=command.strip(), wall_s=wall,
                   random_prob=cfg.random_prob)
    print(json.dumps({"out": out, "errors": {k: v for k, v in errors.items() if "per_feature" not in k}, "wall_s": wall}, indent=1))
    return errors



def _train_ram_model(cfg: TrainModelConfig, env, out: str, argv: list[str] | None) -> dict:
    """The Atari RAM model (``cpjax.models.ram``): the victim's experience on the real game."""
    from cpjax.models.ram import RAMModel, collect_fork_ram_transitions, collect_ram_transitions

    if not cfg.victim:
        raise ValueError(f"--victim is required for {cfg.env}: no Atari victim is shipped yet "
                         "(train one with cpjax train-atari)")
    policy, vparams, vman = zoo.load_any_victim(cfg.victim, cfg.env, env)
    t0 = time.time()
    if cfg.env in ATARI:
        data = collect_ram_transitions(cfg.seed, env, policy, vparams, cfg.num_envs, cfg.steps, cfg.random_prob)
    else:
        data = collect_fork_ram_transitions(jax.random.key(cfg.seed), env, policy, vparams, cfg.num_envs, cfg.steps,
                                            cfg.random_prob)
    train_data, test_data = split_holdout(data, 0.2)
    model = RAMModel.create(env.action_space, cfg.hidden)
    params, hist = train_model(model.model, train_data, ModelTrainConfig(epochs=cfg.epochs, batch_size=cfg.batch_size,
                                                                        lr=cfg.lr, seed=cfg.seed, min_std=1.0))
    errors = evaluate_model(model.model, params, test_data, horizons=(1, 2))
    wall = time.time() - t0
    command = "cpjax train-model " + " ".join(argv if argv is not None else sys.argv[1:])
    zoo.save_model(out, model, params, env, victim=vman.get("algo") or vman.get("factory"), victim_path=cfg.victim,
                   victim_digest=zoo.victim_digest(cfg.victim, env.name), collected_on="the real game (ale-py)" if cfg.env in ATARI else "jaxatari's fork",
                   transitions=int(data.obs.shape[0] * data.obs.shape[1]), heldout_errors=errors,
                   train_loss_final=hist["train_loss"][-1], command=command.strip(), wall_s=wall,
                   random_prob=cfg.random_prob)
    print(json.dumps({"out": out, "errors": {k: v for k, v in errors.items() if "per_feature" not in k}, "wall_s": wall},
                     indent=1))
    return errors
