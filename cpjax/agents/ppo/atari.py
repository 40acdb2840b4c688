"""The Atari pixel victims of the paper's second domain: the A3C network trained by A2C or PPO.

The network is the paper's (Sun et al. attack A3C agents; Mnih et al. 2016, "Asynchronous Methods
for Deep Reinforcement Learning", section 8: 16 filters 8×8 stride 4, 32 filters 4×4 stride 2, a
fully connected layer of 256, rectifiers, a softmax policy and a linear value) on the paper's
input, :class:`cpjax.envs.atari.AtariEnv`'s 4 stacked 80 × 80 frames in [0, 1].  Two learners share
one loop (the rollout on ale-py's native vector env, :class:`cpjax.envs.atari.AtariVectorEnv`, whose
frames equal ``AtariEnv``'s; rewards clipped to their sign for learning):

* A2C (:class:`cpjax.agents.a2c.A2CConfig`, the synchronous A3C; ``ATARI_A2C``: Baselines' Atari
  settings, 16 envs × 5-step returns, RMSProp lr 7e-4 annealed): one gradient step per 80 agent
  steps, the cheapest per agent step on a CPU;
* PPO (:class:`cpjax.agents.ppo.train.PPOConfig`; ``ATARI_PPO``: CleanRL's ``ppo_atari``, 8 envs ×
  128 steps, 4 epochs of 4 minibatches, lr 2.5e-4 annealed, clip 0.1).

Each gradient step is its own jitted call from a Python loop: on XLA's CPU backend the network's
convolutions inside a ``lax.scan`` body run about ten times slower than the same step called
alone (measured), so the epochs and minibatches are not scanned here.  Episodes end at game over
only (no life-loss episodes, no fire reset: the env the victim is attacked in has neither); a
time-limit truncation (27 000 agent steps) is treated as an end.

    cfg = A2CConfig(**ATARI_A2C)
    state, history = train_atari(cfg, "pong", checkpoint_path="runs/pong_a2c", resume=True)
    policy, params = export_atari_policy("pong", state)   # a cpjax Policy on AtariEnv's observation

The checkpoint is the learner (parameters, optimiser state, key, iteration: the env-step counter
is ``iteration × steps_per_iter``) in msgpack, and in its JSON manifest the log of finished
training episodes, the evaluations and the measured agent steps per second.  There is no
observation normaliser (frames are scaled by 1/255).  Resuming restores the learner; the envs
start new games (seeded by the iteration).  The exported victim reads ``pixels(obs)`` of the flat
observation (the RAM part is ignored, so a perturbation's gradient there is 0) and keeps the value
head in its parameters (a critic for critic-based attacks).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import time
from pathlib import Path
from typing import Any, Callable

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from cpjax.agents.a2c import A2CConfig, a2c_objective, make_rmsprop, nstep_returns
from cpjax.agents.common import load_train_state, save_train_state, train_resumable
from cpjax.agents.networks import NetworkPolicy
from cpjax.agents.ppo.losses import Batch, gae, ppo_objective
from cpjax.agents.ppo.train import PPOConfig, make_optimizer
from cpjax.envs.atari import FRAME_SIZE, GAMES, OBS_DIM, STACK, AtariVectorEnv, pixels
from cpjax.types import Array, DiscreteSpace, Params

__all__ = ["ATARI_A2C", "ATARI_PPO", "A3CNet", "AtariTrainState", "AtariPPOState", "algo_name", "train_atari",
           "export_atari_policy", "atari_policy", "evaluate_atari"]

ALGO = "ppo-atari"  # the manifest's algo of a PPO victim; an A2C victim's is "a2c-atari" (algo_name)
VICTIM_ALGOS = ("a2c-atari", "ppo-atari")

# CleanRL's ppo_atari.py defaults (num_steps 128, 8 envs, 4 epochs, 4 minibatches, lr 2.5e-4
# annealed, clip 0.1, ent 0.01, vf 0.5, max grad norm 0.5, gamma 0.99, GAE 0.95), 10M agent steps.
ATARI_PPO = dict(num_envs=8, rollout_len=128, epochs=4, minibatches=4, lr=2.5e-4, anneal_lr=True, gamma=0.99,
                 gae_lambda=0.95, clip=0.1, clip_value=True, ent_coef=0.01, vf_coef=0.5, max_grad_norm=0.5,
                 total_steps=10_000_000, activation="relu", normalize_obs=False, eval_steps=27_000)

# OpenAI Baselines' a2c on Atari (run_atari: 16 envs; a2c.learn: nsteps 5, lr 7e-4 linear to 0,
# RMSProp alpha 0.99 eps 1e-5, ent 0.01, vf 0.5, max grad norm 0.5, gamma 0.99), 10M agent steps.
ATARI_A2C = dict(num_envs=16, rollout_len=5, lr=7e-4, anneal_lr=True, gamma=0.99, ent_coef=0.01, vf_coef=0.5,
                 max_grad_norm=0.5, rms_decay=0.99, rms_eps=1e-5, total_steps=10_000_000, eval_steps=27_000)


def algo_name(config: A2CConfig | PPOConfig) -> str:
    """The manifest's ``algo`` of a run or victim trained with ``config``."""
    return "a2c-atari" if isinstance(config, A2CConfig) else "ppo-atari"


def _orth(scale: float):
    return nn.initializers.orthogonal(scale)


class A3CNet(nn.Module):
    """Mnih et al. (2016)'s A3C network: ``(logits, value)`` of frames, or the logits alone.

    Input: the flat observation ``[..., OBS_DIM]`` (pixels, then RAM) or frame stacks
    ``[..., 4, 80, 80]`` in [0, 1].  The value head exists either way (one parameter tree for the
    trainer and the exported victim).

    Attributes:
      num_actions: the game's minimal action set.
      with_value: return ``(logits, value)`` (training) instead of the logits (the victim).
    """

    num_actions: int
    with_value: bool = True

    @nn.compact
    def __call__(self, x: Array):
        if x.shape[-1] == OBS_DIM:
            x = pixels(x)
        lead = x.shape[:-3]
        h = jnp.transpose(x.reshape((-1, STACK, FRAME_SIZE, FRAME_SIZE)).astype(jnp.float32), (0, 2, 3, 1))
        h = nn.relu(nn.Conv(16, (8, 8), (4, 4), padding="VALID", kernel_init=_orth(math.sqrt(2.0)), name="conv0")(h))
        h = nn.relu(nn.Conv(32, (4, 4), (2, 2), padding="VALID", kernel_init=_orth(math.sqrt(2.0)), name="conv1")(h))
        h = nn.relu(nn.Dense(256, kernel_init=_orth(math.sqrt(2.0)), name="fc")(h.reshape((h.shape[0], -1))))
        logits = nn.Dense(self.num_actions, kernel_init=_orth(0.01), name="pi")(h).reshape(lead + (self.num_actions,))
        value = nn.Dense(1, kernel_init=_orth(1.0), name="v")(h).reshape(lead)
        return (logits, value) if self.with_value else logits


def atari_policy(game: str) -> NetworkPolicy:
    """The victim: greedy on :class:`A3CNet`'s logits of ``AtariEnv``'s observation."""
    n = GAMES[game].num_actions
    return NetworkPolicy(A3CNet(n, with_value=False), DiscreteSpace(n))



@flax.struct.dataclass
class AtariTrainState:
    """The learner (what is checkpointed; the envs are not)."""

    params: Params
    opt_state: Any
    key: jax.Array
    iteration: jax.Array


AtariPPOState = AtariTrainState


def _frames_f32(f: Array) -> Array:
    return f.astype(jnp.float32) / 255.0


def _functions(cfg: A2CConfig | PPOConfig, num_actions: int):
    """``init(key)``, ``act(params, frames, key)`` (jitted) and ``learn(params, opt_state, traj,
    last_value, key) -> (params, opt_state, metrics)`` (a host loop of jitted gradient steps)."""
    net = A3CNet(num_actions)
    a2c = isinstance(cfg, A2CConfig)
    tx = make_rmsprop(cfg) if a2c else make_optimizer(cfg)

    def evaluate_actions(params, frames, action):
        logits, value = net.apply(params, _frames_f32(frames))
        logp_all = jax.nn.log_softmax(logits)
        log_prob = jnp.take_along_axis(logp_all, action[:, None], axis=-1)[:, 0]
        entropy = -jnp.sum(jnp.exp(logp_all) * logp_all, axis=-1)
        return log_prob, value, entropy

    def gradient_step(params, opt_state, loss):
        grads, metrics = jax.grad(loss, has_aux=True)(params)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, metrics

    @jax.jit
    def init(key):
        k_net, k_state = jax.random.split(key)
        params = net.init(k_net, jnp.zeros((1, STACK, FRAME_SIZE, FRAME_SIZE)))
        return AtariTrainState(params=params, opt_state=tx.init(params), key=k_state,
                               iteration=jnp.zeros((), jnp.int32))

    @jax.jit
    def act(params, frames, key):
        logits, value = net.apply(params, _frames_f32(frames))
        action = jax.random.categorical(key, logits)
        log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits), action[:, None], axis=-1)[:, 0]
        return action.astype(jnp.int32), log_prob, value

    flat = lambda x: jnp.reshape(x, (cfg.steps_per_iter,) + x.shape[2:])  # noqa: E731

    if a2c:
        @jax.jit
        def a2c_learn(params, opt_state, tr: dict, last_value, key):
            del key  # one full-batch step: nothing to shuffle
            returns = flat(nstep_returns(tr["reward"], tr["done"], last_value, cfg.gamma))

            def loss(p):
                log_prob, value, entropy = evaluate_actions(p, flat(tr["frames"]), flat(tr["action"]))
                return a2c_objective(log_prob, value, entropy, returns, cfg.vf_coef, cfg.ent_coef)

            return gradient_step(params, opt_state, loss)

        return init, act, a2c_learn

    @jax.jit
    def prepare(tr: dict, last_value) -> Batch:
        next_value = jnp.concatenate([tr["value"][1:], last_value[None]], 0)
        adv, target = gae(tr["reward"], tr["value"], next_value, tr["done"], tr["done"], cfg.gamma, cfg.gae_lambda)
        return Batch(obs=flat(tr["frames"]), action=flat(tr["action"]), log_prob=flat(tr["log_prob"]),
                     value=flat(tr["value"]), advantage=flat(adv), target=flat(target))

    @jax.jit
    def ppo_step(params, opt_state, mb: Batch):
        def loss(p):
            log_prob, value, entropy = evaluate_actions(p, mb.obs, mb.action)
            return ppo_objective(log_prob, value, entropy, mb, cfg.clip, cfg.vf_coef, cfg.ent_coef, cfg.clip_value,
                                 cfg.normalize_advantage)

        return gradient_step(params, opt_state, loss)

    def learn(params, opt_state, tr, last_value, key):
        batch = prepare(tr, last_value)
        n, size = cfg.steps_per_iter, cfg.steps_per_iter // cfg.minibatches
        rows = []
        for k in jax.random.split(key, cfg.epochs):
            perm = jax.random.permutation(k, n)
            for m in range(cfg.minibatches):
                idx = perm[m * size:(m + 1) * size]
                params, opt_state, metrics = ppo_step(params, opt_state, jax.tree.map(lambda x: x[idx], batch))
                rows.append(metrics)
        return params, opt_state, jax.tree.map(lambda *xs: jnp.mean(jnp.stack(xs)), *rows)

    return init, act, learn


# the seed (and, without annealing, the run length) does not enter the compiled functions: runs
# that differ only there share them
_cached_functions = functools.lru_cache(maxsize=8)(_functions)


def train_atari(
    config: A2CConfig | PPOConfig,
    game: str,
    *,
    num_threads: int = 0,
    progress: bool = True,
    checkpoint_path: str | Path | None = None,
    checkpoint_minutes: float = 3.0,
    resume: bool = False,
    eval_every: int = 0,
    eval_episodes: int = 20,
    target_return: float | None = None,
    on_call: Callable[[AtariTrainState, dict], Any] | None = None,
) -> tuple[AtariTrainState, list[dict]]:
    """Train a pixel victim with A2C or PPO (the type of ``config`` says which) on ``game``'s ALE.

    Args:
      config: ``A2CConfig(**ATARI_A2C)`` or ``PPOConfig(**ATARI_PPO)`` (``num_envs`` games,
        ``rollout_len`` steps each per iteration; PPO's ``actor_hidden`` / ``critic_hidden`` are
        unused: the network is :class:`A3CNet`).
      game: ``"pong"`` or ``"breakout"``.
      num_threads: ALE emulator threads (0: ale-py's choice).
      checkpoint_path: where the train state goes (``NAME.msgpack`` + ``NAME.json``); None: nowhere.
      checkpoint_minutes: save when this much wall time has passed since the last save (0: after
        every iteration), and at the end.
      resume: continue from ``checkpoint_path`` if it exists.
      eval_every: every this many agent steps, play ``eval_episodes`` greedy test games
        (:func:`evaluate_atari`, seeds 0..) and save (0: never during training).
      target_return: stop once such an evaluation's mean return reaches it (None: never).
      progress, on_call: as :func:`cpjax.agents.common.train_resumable` (``on_call`` returning
        True stops).
    Returns:
      ``(state, history)``; rows: the learner's metrics, ``episodes`` (finished this iteration),
      ``last_return`` (their mean raw score; NaN if none finished), ``episode_length``,
      ``steps_per_s`` (agent steps per second of training in this call of ``train_atari``,
      evaluations excluded), and ``eval_return`` where an evaluation ran.
    """
    if game not in GAMES:
        raise ValueError(f"unknown Atari game {game!r}; allowed: {', '.join(GAMES)}")
    cfg = config
    algo = algo_name(cfg)
    shared = dataclasses.replace(cfg, seed=0, total_steps=cfg.total_steps if cfg.anneal_lr else 1)
    init, act, learn = _cached_functions(shared, GAMES[game].num_actions)
    host: dict = {"env": None, "frames": None, "ret": np.zeros(cfg.num_envs), "len": np.zeros(cfg.num_envs),
                  "episodes": [], "evals": [], "throughput": [], "devices": []}

    def update(state: AtariTrainState):
        if host["env"] is None:  # seeded by the iteration: a resumed run does not replay its start
            kind = jax.devices()[0].device_kind  # which machine trained from which step on
            if not host["devices"] or host["devices"][-1][1] != kind:
                host["devices"].append([int(state.iteration) * cfg.steps_per_iter, kind])
            host["env"] = AtariVectorEnv(game, cfg.num_envs, seed=cfg.seed + int(state.iteration),
                                         num_threads=num_threads, max_steps=cfg.eval_steps)
            host["frames"] = host["env"].reset()
        env = host["env"]
        T, B = cfg.rollout_len, cfg.num_envs
        tr = {"frames": np.zeros((T, B, STACK, FRAME_SIZE, FRAME_SIZE), np.uint8), "action": np.zeros((T, B), np.int32),
              "log_prob": np.zeros((T, B), np.float32), "value": np.zeros((T, B), np.float32),
              "reward": np.zeros((T, B), np.float32), "done": np.zeros((T, B), bool)}
        key, k_roll, k_learn = jax.random.split(state.key, 3)
        keys = jax.random.split(k_roll, T + 1)
        finished = []
        for t in range(T):
            frames = host["frames"]
            action, log_prob, value = act(state.params, frames, keys[t])
            action = np.asarray(action)
            nxt, reward, term, trunc, _ = env.step(action)
            done = term | trunc
            host["ret"] += reward
            host["len"] += 1
            for i in np.flatnonzero(done):
                finished.append((host["ret"][i], host["len"][i]))
            host["ret"][done], host["len"][done] = 0.0, 0.0
            tr["frames"][t], tr["action"][t], tr["log_prob"][t], tr["value"][t] = frames, action, log_prob, value
            tr["reward"][t], tr["done"][t] = np.sign(reward), done
            host["frames"] = nxt
        _, _, last_value = act(state.params, host["frames"], keys[T])
        params, opt_state, metrics = learn(state.params, state.opt_state, tr, last_value, k_learn)
        row = {k: float(v) for k, v in metrics.items()}
        steps = (int(state.iteration) + 1) * cfg.steps_per_iter
        host["episodes"].extend([steps, float(r), int(n)] for r, n in finished)
        f = np.asarray(finished) if finished else np.full((1, 2), np.nan)
        row.update(episodes=float(len(finished)), last_return=float(np.mean(f[:, 0])),
                   episode_length=float(np.mean(f[:, 1])))
        return state.replace(params=params, opt_state=opt_state, key=key, iteration=state.iteration + 1), row

    env_name = f"atari_{game}"
    # the rate is timed from the end of the first iteration (compiling excluded), evaluations excluded
    clock = {"start": None, "start_it": 0, "saved": time.perf_counter(), "eval_s": 0.0, "window": None}

    def steps_per_s(s) -> float:
        if clock["start"] is None:
            return float("nan")
        done = (int(s.iteration) - clock["start_it"]) * cfg.steps_per_iter
        return done / max(time.perf_counter() - clock["start"] - clock["eval_s"], 1e-9)

    def save(s):
        it, now = int(s.iteration), time.perf_counter()
        w_it, w_t, w_eval = clock["window"] or (clock["start_it"], clock["start"], 0.0)
        if clock["start"] is not None and it > w_it:  # this window's rate and the machine's load: idle and loaded stretches tell apart
            rate = (it - w_it) * cfg.steps_per_iter / max(now - w_t - (clock["eval_s"] - w_eval), 1e-9)
            host["throughput"].append([it * cfg.steps_per_iter, round(rate, 1), round(os.getloadavg()[0], 2)])
        clock["window"], clock["saved"] = (it, now, clock["eval_s"]), now
        save_train_state(checkpoint_path, s, algo=algo, env_name=env_name, config=cfg,
                         extra={"iteration": it, "env_steps": it * cfg.steps_per_iter, "network": "a3c",
                                "agent_steps_per_s": _rounded(steps_per_s(s)), "throughput": host["throughput"],
                                "evals": host["evals"], "episodes": host["episodes"],
                                "devices": host["devices"]})

    def load():
        s, manifest = load_train_state(checkpoint_path, lambda: init(jax.random.key(0)), algo=algo,
                                       env_name=env_name, config=cfg)
        for k in ("episodes", "evals", "throughput", "devices"):
            host[k] = list(manifest.get(k, []))
        return s

    def hook(s, row) -> bool:
        if clock["start"] is None:
            clock["start"], clock["start_it"] = time.perf_counter(), int(s.iteration)
        row["steps_per_s"] = steps_per_s(s)
        steps, stop = int(s.iteration) * cfg.steps_per_iter, False
        if eval_every and steps // eval_every > (steps - cfg.steps_per_iter) // eval_every:
            t0 = time.perf_counter()
            ev = evaluate_atari(game, s.params, eval_episodes, seed=0, max_steps=cfg.eval_steps,
                                num_threads=num_threads)
            clock["eval_s"] += time.perf_counter() - t0
            host["evals"].append({"env_steps": steps, "return_mean": ev["return_mean"], "return_std": ev["return_std"],
                                  "episodes": eval_episodes, "greedy": True})
            row["eval_return"] = ev["return_mean"]
            stop = target_return is not None and ev["return_mean"] >= target_return
            if checkpoint_path is not None:
                save(s)
        if checkpoint_path is not None and time.perf_counter() - clock["saved"] >= 60.0 * checkpoint_minutes:
            save(s)
        user = bool(on_call(s, row)) if on_call is not None else False
        return stop or user

    try:
        state, history = train_resumable(
            update, lambda: init(jax.random.key(cfg.seed)), load, save, checkpoint_path=checkpoint_path,
            checkpoint_every=0, resume=resume, on_call=hook, iteration=lambda s: int(s.iteration),
            num_iters=cfg.num_iters, iters_per_call=1, steps_per_iter=cfg.steps_per_iter, progress=progress,
            desc=f"{algo} {game}")
        return state, history
    finally:
        if host["env"] is not None:
            host["env"].close()


def _rounded(x: float) -> float | None:
    return None if math.isnan(x) else round(x, 1)


def export_atari_policy(game: str, state: AtariTrainState) -> tuple[NetworkPolicy, Params]:
    """The trained network as a victim on ``AtariEnv``'s observation (:func:`atari_policy`)."""
    return atari_policy(game), jax.tree_util.tree_map(jnp.asarray, state.params)


def _choose(num_actions: int, greedy: bool):
    net = A3CNet(num_actions)

    def choose(params, frames, key):
        logits, _ = net.apply(params, _frames_f32(frames))
        return jnp.argmax(logits, -1) if greedy else jax.random.categorical(key, logits)

    return jax.jit(choose)


_CHOOSERS: dict = {}


def evaluate_atari(game: str, params: Params, episodes: int = 20, seed: int = 0, *, max_steps: int = 27_000,
                   num_threads: int = 0, greedy: bool = True, progress: bool = False) -> dict:
    """Whole games of the victim, one per vector-env copy (no-op starts seeded ``seed``): the
    frames are ``AtariEnv``'s, so these are the episodes the attacks see.

    Args:
      greedy: the argmax action (the victim cpjax attacks); else sampled from the softmax.
    Returns:
      ``returns`` (raw scores per episode), ``lengths``, ``return_mean``, ``return_std``.
    """
    env = AtariVectorEnv(game, episodes, seed=seed, num_threads=num_threads, max_steps=max_steps)
    choose = _CHOOSERS.setdefault((env.num_actions, greedy), _choose(env.num_actions, greedy))
    frames = env.reset()
    ret, length = np.zeros(episodes), np.zeros(episodes, np.int64)
    alive = np.ones(episodes, bool)
    key = jax.random.key(seed)
    from tqdm.auto import tqdm

    with tqdm(total=episodes, desc=f"evaluate {game}", disable=not progress) as bar:
        while alive.any():
            key, k = jax.random.split(key)
            frames, reward, term, trunc, _ = env.step(np.asarray(choose(params, frames, k)))
            ret += reward * alive
            length += alive
            ended = alive & (term | trunc)
            alive &= ~ended
            bar.update(int(ended.sum()))
    env.close()
    return {"returns": ret.tolist(), "lengths": length.tolist(), "return_mean": float(ret.mean()),
            "return_std": float(ret.std())}
