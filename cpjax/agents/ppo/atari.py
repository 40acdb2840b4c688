"""PPO on the real Atari games: the pixel victims of the paper's second domain.

The network is the paper's (Sun et al. attack A3C agents; Mnih et al. 2016, "Asynchronous Methods
for Deep Reinforcement Learning", section 8: 16 filters 8×8 stride 4, 32 filters 4×4 stride 2, a
fully connected layer of 256, rectifiers, a softmax policy and a linear value) on the paper's
input, :class:`cpjax.envs.atari.AtariEnv`'s 4 stacked 80 × 80 frames in [0, 1].  Training is
synchronous PPO (the issue allows A2C / PPO for A3C) with CleanRL's ``ppo_atari`` settings as
the preset (``ATARI_PPO``: 8 envs × 128 steps, 4 epochs of 4 minibatches, lr 2.5e-4 annealed, clip
0.1, entropy 0.01, rewards clipped to their sign for learning); the rollout runs on ale-py's
native vector env (:class:`cpjax.envs.atari.AtariVectorEnv`, whose frames equal ``AtariEnv``'s),
the policy's forward pass and the update are jitted.  Episodes end at game over only (no
life-loss episodes, no fire reset: the env the victim is attacked in has neither); a time-limit
truncation (27 000 agent steps) is treated as an end (it does not occur in played games).

    cfg = PPOConfig(**ATARI_PPO)
    state, history = train_atari(cfg, "pong", checkpoint_path="runs/pong_ppo", resume=True)
    policy, params = export_atari_policy("pong", state)   # a cpjax Policy on AtariEnv's observation

Resuming restores the learner; the envs start new games.  The exported victim reads
``pixels(obs)`` of the flat observation (the RAM part is ignored, so a perturbation's gradient there
is 0) and keeps the value head in its parameters (a critic for critic-based attacks).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.agents.common import load_train_state, save_train_state, train_resumable
from cpjax.agents.networks import NetworkPolicy
from cpjax.agents.ppo.losses import Batch, gae, ppo_objective
from cpjax.agents.ppo.train import PPOConfig, make_optimizer, make_sgd
from cpjax.envs.atari import FRAME_SIZE, GAMES, OBS_DIM, STACK, AtariVectorEnv, pixels
from cpjax.types import Array, DiscreteSpace, Params

__all__ = ["ATARI_PPO", "A3CNet", "AtariPPOState", "train_atari", "export_atari_policy", "atari_policy",
           "evaluate_atari"]

ALGO = "ppo-atari"

# CleanRL's ppo_atari.py defaults (num_steps 128, 8 envs, 4 epochs, 4 minibatches, lr 2.5e-4
# annealed, clip 0.1, ent 0.01, vf 0.5, max grad norm 0.5, gamma 0.99, GAE 0.95), 10M agent steps.
ATARI_PPO = dict(num_envs=8, rollout_len=128, epochs=4, minibatches=4, lr=2.5e-4, anneal_lr=True, gamma=0.99,
                 gae_lambda=0.95, clip=0.1, clip_value=True, ent_coef=0.01, vf_coef=0.5, max_grad_norm=0.5,
                 total_steps=10_000_000, activation="relu", normalize_obs=False, eval_steps=27_000)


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
class AtariPPOState:
    """The learner (what is checkpointed; the envs are not)."""

    params: Params
    opt_state: Any
    key: jax.Array
    iteration: jax.Array


def _functions(cfg: PPOConfig, num_actions: int):
    net = A3CNet(num_actions)
    tx = make_optimizer(cfg)

    def frames_f32(f):
        return f.astype(jnp.float32) / 255.0

    def loss(params, b: Batch):
        logits, value = net.apply(params, frames_f32(b.obs))
        logp_all = jax.nn.log_softmax(logits)
        log_prob = jnp.take_along_axis(logp_all, b.action[:, None], axis=-1)[:, 0]
        entropy = -jnp.sum(jnp.exp(logp_all) * logp_all, axis=-1)
        return ppo_objective(log_prob, value, entropy, b, cfg.clip, cfg.vf_coef, cfg.ent_coef, cfg.clip_value,
                             cfg.normalize_advantage)

    sgd = make_sgd(cfg, None, tx, loss=loss)

    @jax.jit
    def init(key):
        k_net, k_state = jax.random.split(key)
        params = net.init(k_net, jnp.zeros((1, STACK, FRAME_SIZE, FRAME_SIZE)))
        return AtariPPOState(params=params, opt_state=tx.init(params), key=k_state, iteration=jnp.zeros((), jnp.int32))

    @jax.jit
    def act(params, frames, key):
        logits, value = net.apply(params, frames_f32(frames))
        action = jax.random.categorical(key, logits)
        log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits), action[:, None], axis=-1)[:, 0]
        return action.astype(jnp.int32), log_prob, value

    @jax.jit
    def learn(params, opt_state, tr: dict, last_value, key):
        next_value = jnp.concatenate([tr["value"][1:], last_value[None]], 0)
        adv, target = gae(tr["reward"], tr["value"], next_value, tr["done"], tr["done"], cfg.gamma, cfg.gae_lambda)
        flat = lambda x: jnp.reshape(x, (cfg.steps_per_iter,) + x.shape[2:])  # noqa: E731
        batch = Batch(obs=flat(tr["frames"]), action=flat(tr["action"]), log_prob=flat(tr["log_prob"]),
                      value=flat(tr["value"]), advantage=flat(adv), target=flat(target))
        return sgd(params, opt_state, batch, key)

    return init, act, learn


def train_atari(
    config: PPOConfig,
    game: str,
    *,
    num_threads: int = 0,
    progress: bool = True,
    checkpoint_path: str | Path | None = None,
    checkpoint_every: int = 10,
    resume: bool = False,
    on_call: Callable[[AtariPPOState, dict], Any] | None = None,
) -> tuple[AtariPPOState, list[dict]]:
    """Train a pixel victim with PPO on ``game``'s vectorised ALE.

    Args:
      config: PPO hyper-parameters (``ATARI_PPO`` is the preset; ``num_envs`` games, ``rollout_len``
        steps each per iteration; ``actor_hidden`` / ``critic_hidden`` are unused: the network is
        :class:`A3CNet`).
      game: ``"pong"`` or ``"breakout"``.
      num_threads: ALE emulator threads (0: ale-py's choice).
      progress, checkpoint_path, checkpoint_every, resume, on_call: as
        :func:`cpjax.agents.common.train_resumable` (``on_call`` returning True stops).
    Returns:
      ``(state, history)``; rows: PPO's metrics, ``episodes`` (finished this iteration),
      ``last_return`` (their mean raw score; NaN if none finished), ``episode_length``.
    """
    if game not in GAMES:
        raise ValueError(f"unknown Atari game {game!r}; allowed: {', '.join(GAMES)}")
    cfg = config
    env = AtariVectorEnv(game, cfg.num_envs, seed=cfg.seed, num_threads=num_threads, max_steps=cfg.eval_steps)
    init, act, learn = _functions(cfg, env.num_actions)
    host: dict = {"frames": None, "ret": np.zeros(cfg.num_envs), "len": np.zeros(cfg.num_envs)}

    def update(state: AtariPPOState):
        if host["frames"] is None:
            host["frames"] = env.reset()
        T, B = cfg.rollout_len, cfg.num_envs
        tr = {"frames": np.zeros((T, B, STACK, FRAME_SIZE, FRAME_SIZE), np.uint8), "action": np.zeros((T, B), np.int32),
              "log_prob": np.zeros((T, B), np.float32), "value": np.zeros((T, B), np.float32),
              "reward": np.zeros((T, B), np.float32), "done": np.zeros((T, B), bool)}
        key, k_roll, k_sgd = jax.random.split(state.key, 3)
        keys = jax.random.split(k_roll, T)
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
        _, _, last_value = act(state.params, host["frames"], keys[-1])
        params, opt_state, metrics = learn(state.params, state.opt_state, {k: jnp.asarray(v) for k, v in tr.items()},
                                           last_value, k_sgd)
        row = {k: float(v) for k, v in metrics.items()}
        f = np.asarray(finished) if finished else np.full((1, 2), np.nan)
        row.update(episodes=float(len(finished)), last_return=float(np.mean(f[:, 0])),
                   episode_length=float(np.mean(f[:, 1])))
        return state.replace(params=params, opt_state=opt_state, key=key, iteration=state.iteration + 1), row

    env_name = f"atari_{game}"

    def save(s):
        save_train_state(checkpoint_path, s, algo=ALGO, env_name=env_name, config=cfg,
                         extra={"iteration": int(s.iteration), "env_steps": int(s.iteration) * cfg.steps_per_iter,
                                "network": "a3c"})

    def load():
        s, _ = load_train_state(checkpoint_path, lambda: init(jax.random.key(0)), algo=ALGO, env_name=env_name,
                                config=cfg)
        return s

    try:
        return train_resumable(update, lambda: init(jax.random.key(cfg.seed)), load, save,
                               checkpoint_path=checkpoint_path, checkpoint_every=checkpoint_every, resume=resume,
                               on_call=on_call, iteration=lambda s: int(s.iteration), num_iters=cfg.num_iters,
                               iters_per_call=1, steps_per_iter=cfg.steps_per_iter, progress=progress,
                               desc=f"PPO (ALE) {game}")
    finally:
        env.close()


def export_atari_policy(game: str, state: AtariPPOState) -> tuple[NetworkPolicy, Params]:
    """The trained network as a victim on ``AtariEnv``'s observation (:func:`atari_policy`)."""
    return atari_policy(game), jax.tree_util.tree_map(jnp.asarray, state.params)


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
    net = A3CNet(env.num_actions)

    @jax.jit
    def choose(frames, key):
        logits, _ = net.apply(params, frames.astype(jnp.float32) / 255.0)
        return jnp.argmax(logits, -1) if greedy else jax.random.categorical(key, logits)

    frames = env.reset()
    ret, length = np.zeros(episodes), np.zeros(episodes, np.int64)
    alive = np.ones(episodes, bool)
    key = jax.random.key(seed)
    from tqdm.auto import tqdm

    with tqdm(total=episodes, desc=f"evaluate {game}", disable=not progress) as bar:
        while alive.any():
            key, k = jax.random.split(key)
            frames, reward, term, trunc, _ = env.step(np.asarray(choose(frames, k)))
            ret += reward * alive
            length += alive
            ended = alive & (term | trunc)
            alive &= ~ended
            bar.update(int(ended.sum()))
    env.close()
    return {"returns": ret.tolist(), "lengths": length.tolist(), "return_mean": float(ret.mean()),
            "return_std": float(ret.std())}
