"""DDPG for envs that cannot be jitted (the real TORCS): a Python loop drives, a jitted call learns.

``cpjax.agents.ddpg.train`` scans env steps inside ``jit``; a process-backed env such as
``cpjax.envs.torcs.TorcsEnv`` cannot be traced.  Here the env is stepped from Python with the
jitted actor, transitions are collected in fixed-size chunks, and one jitted ``learn`` call per
chunk adds them to the ring replay buffer and runs ``chunk * updates_per_step`` gradient steps
(``lax.scan``).  The losses are DDPG's (one critic, Polyak targets), with the same
``DDPGConfig`` and networks as the jitted trainer, so the exported actor is the same
``NetworkPolicy`` and ships with the same manifest.  A warm-start actor (e.g. the JAX driving
victim) can be given; the critic then learns alone for ``critic_warmup`` updates, so a random
critic does not undo the actor before it has learnt the actor's values.

Usage::

    learner = make_host_learner(cfg, env.obs_dim, act_dim=1, chunk=250)
    state = learner.init(jax.random.key(0), warm_actor_params)
    state, history = train_host(learner, state, env, env_params, total_steps=200_000)
    stats = evaluate_host(env, env_params, learner.act, state.actor_params, seeds=20)

The saved victim (``cpjax.zoo.save_victim``) loads with ``cpjax.zoo.load_victim(path, env)``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from cpjax.agents.ddpg.networks import DDPGNetworks, make_ddpg_networks
from cpjax.agents.ddpg.train import DDPGConfig
from cpjax.agents.replay import ReplayBuffer, replay_add, replay_init, replay_sample
from cpjax.types import Env, Params, PRNGKey, PyTree

__all__ = [
    "HostDDPGState",
    "HostLearner",
    "make_host_learner",
    "train_host",
    "numpy_actor",
    "evaluate_host",
]


@flax.struct.dataclass
class HostDDPGState:
    """The learner's state (the env's lives in the env process)."""

    actor_params: Params
    critic_params: Params  # stacked [1, ...] as in the jitted trainer
    anchor_params: Params  # the initial actor (what ``anchor_weight`` holds the actor near)
    target_actor_params: Params
    target_critic_params: Params
    actor_opt_state: Any
    critic_opt_state: Any
    buffer: ReplayBuffer
    key: jax.Array
    updates: jax.Array  # int32 gradient steps done


class HostLearner(NamedTuple):
    """What :func:`make_host_learner` returns; ``act`` and ``learn`` are jitted."""

    config: DDPGConfig
    networks: DDPGNetworks
    chunk: int  # transitions per ``learn`` call
    init: Callable[[PRNGKey, Params | None], HostDDPGState]
    act: Callable[[Params, jax.Array], jax.Array]  # obs [obs_dim] -> normalised action [act_dim]
    learn: Callable[[HostDDPGState, dict, jax.Array], tuple[HostDDPGState, dict]]


def make_host_learner(
    cfg: DDPGConfig, obs_dim: int, act_dim: int, chunk: int = 250, anchor_weight: float = 0.0
) -> HostLearner:
    """DDPG's jitted pieces for a host-driven env.

    Args:
      cfg: ``DDPGConfig`` (``num_envs``, ``steps_per_call``, the eval fields and ``td3`` are not
        used; ``td3=True`` is refused).
      obs_dim, act_dim: the env's observation and action sizes.
      chunk: transitions collected per ``learn`` call (static).
      anchor_weight: 0 for plain DDPG.  Above 0, fine-tuning is held near the initial actor (the
        warm start) as in TD3+BC: the actor minimises ``-Q / mean|Q| + anchor_weight *
        mean((a - a_init)^2)``, ``a_init`` the initial actor's action on the same states.
    Raises:
      ValueError: for ``td3=True``, ``chunk < 1`` or ``anchor_weight < 0``.
    """
    if cfg.td3:
        raise ValueError("make_host_learner implements plain DDPG; got td3=True")
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1 transitions, got {chunk}")
    if anchor_weight < 0:
        raise ValueError(f"anchor_weight must be >= 0, got {anchor_weight}")
    nets = make_ddpg_networks(act_dim, cfg.actor_hidden, cfg.critic_hidden, cfg.activation, 1)
    actor_tx, critic_tx = optax.adam(cfg.actor_lr), optax.adam(cfg.critic_lr)
    example = {
        "obs": jnp.zeros((obs_dim,)),
        "action": jnp.zeros((act_dim,)),
        "reward": jnp.zeros(()),
        "next_obs": jnp.zeros((obs_dim,)),
        "terminated": jnp.zeros((), bool),
    }

    def init(key: PRNGKey, actor_params: Params | None = None) -> HostDDPGState:
        k_actor, k_critic, k_state = jax.random.split(key, 3)
        if actor_params is None:
            actor_params = nets.init_actor(k_actor, obs_dim)
        critic_params = nets.init_critics(k_critic, obs_dim, act_dim)
        return HostDDPGState(
            actor_params=actor_params,
            critic_params=critic_params,
            anchor_params=actor_params,
            target_actor_params=actor_params,
            target_critic_params=critic_params,
            actor_opt_state=actor_tx.init(actor_params),
            critic_opt_state=critic_tx.init(critic_params),
            buffer=replay_init(example, cfg.buffer_size),
            key=k_state,
            updates=jnp.zeros((), jnp.int32),
        )

    def critic_loss(critic_params, state: HostDDPGState, batch: dict):
        a_next = nets.action(state.target_actor_params, batch["next_obs"])
        q_next = nets.q_values(state.target_critic_params, batch["next_obs"], a_next)[0]
        not_term = 1.0 - batch["terminated"].astype(jnp.float32)
        y = jax.lax.stop_gradient(
            cfg.reward_scale * batch["reward"] + cfg.gamma * not_term * q_next
        )
        q = nets.q_values(critic_params, batch["obs"], batch["action"])[0]
        return jnp.mean((q - y) ** 2), q.mean()

    def actor_loss(actor_params, critic_params, anchor_params, obs):
        critic0 = jax.tree_util.tree_map(lambda x: x[0], critic_params)
        action = nets.action(actor_params, obs)
        q = nets.critic.apply(critic0, obs, action)
        if anchor_weight == 0.0:
            return -jnp.mean(q)
        drift = jnp.mean(jnp.sum((action - nets.action(anchor_params, obs)) ** 2, axis=-1))
        scale = jax.lax.stop_gradient(jnp.mean(jnp.abs(q)) + 1e-6)
        return -jnp.mean(q) / scale + anchor_weight * drift

    def grad_step(state: HostDDPGState, key: PRNGKey, train_actor: jax.Array):
        batch = replay_sample(state.buffer, key, cfg.batch_size)
        (c_loss, q_mean), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(
            state.critic_params, state, batch
        )
        c_upd, c_opt = critic_tx.update(c_grads, state.critic_opt_state, state.critic_params)
        critic_params = optax.apply_updates(state.critic_params, c_upd)
        a_loss, a_grads = jax.value_and_grad(actor_loss)(
            state.actor_params, critic_params, state.anchor_params, batch["obs"]
        )
        a_upd, a_opt = actor_tx.update(a_grads, state.actor_opt_state, state.actor_params)
        keep = lambda new, old: jax.tree_util.tree_map(
            lambda n, o: jnp.where(train_actor, n, o), new, old
        )
        actor_params = keep(optax.apply_updates(state.actor_params, a_upd), state.actor_params)
        a_opt = keep(a_opt, state.actor_opt_state)
        state = state.replace(
            actor_params=actor_params,
            critic_params=critic_params,
            target_actor_params=optax.incremental_update(
                actor_params, state.target_actor_params, cfg.tau
            ),
            target_critic_params=optax.incremental_update(
                critic_params, state.target_critic_params, cfg.tau
            ),
            actor_opt_state=a_opt,
            critic_opt_state=c_opt,
            updates=state.updates + 1,
        )
        return state, {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": q_mean}

    @jax.jit
    def learn(state: HostDDPGState, transitions: dict, train_actor: jax.Array):
        """Add ``chunk`` transitions (leaves ``[chunk, ...]``), then ``chunk * updates_per_step``
        gradient steps; the actor moves only where ``train_actor`` (bool scalar) is true."""
        state = state.replace(buffer=replay_add(state.buffer, transitions))
        key, k_steps = jax.random.split(state.key)
        keys = jax.random.split(k_steps, chunk * cfg.updates_per_step)
        state, metrics = jax.lax.scan(lambda s, k: grad_step(s, k, train_actor), state, keys)
        return state.replace(key=key), jax.tree_util.tree_map(jnp.mean, metrics)

    @jax.jit
    def act(actor_params: Params, obs: jax.Array) -> jax.Array:
        return nets.action(actor_params, obs)

    return HostLearner(cfg, nets, chunk, init, act, learn)


# ------------------------------------------------------------------------------------- the loop
def train_host(
    learner: HostLearner,
    state: HostDDPGState,
    env: Env,
    env_params: PyTree,
    total_steps: int,
    *,
    critic_warmup: int = 0,
    seed: int = 0,
    max_minutes: float = 0.0,
    on_chunk: Callable[[HostDDPGState, dict], None] | None = None,
) -> tuple[HostDDPGState, list[dict]]:
    """Collect ``total_steps`` transitions with exploration noise and learn after every chunk.

    Episodes reset with keys ``fold_in(key(seed + 10_000), episode)``, away from the evaluation
    seeds ``0..19``.  Actions are uniform-random until ``learning_starts`` transitions unless a
    warm-start actor was given (``init(key, params)``): then its noisy actions fill the buffer.

    Args:
      critic_warmup: gradient steps during which only the critic learns.
      max_minutes: stop (at a chunk boundary) after this wall time; 0 = no limit.
      on_chunk: called with ``(state, row)`` after each ``learn`` call (logging, checkpoints).
    Returns:
      ``(state, history)``: one row of floats per ``learn`` call.
    """
    cfg, space = learner.config, env.action_space
    mid, half = 0.5 * (space.high + space.low), 0.5 * (space.high - space.low)
    rng = np.random.default_rng(seed)
    warm = critic_warmup > 0
    base = jax.random.key(seed + 10_000)
    pending: list[tuple] = []
    history: list[dict] = []
    returns: list[float] = []
    t0, collected, episode = time.time(), 0, 0
    act_dim = learner.networks.actor.out
    actor = numpy_actor(learner.networks, state.actor_params)
    while collected < total_steps:
        obs, env_state = env.reset(jax.random.fold_in(base, episode), env_params)
        episode, ret, done = episode + 1, 0.0, False
        while not done and collected < total_steps:
            random = not warm and collected < cfg.learning_starts
            a = _explore(actor, obs, rng, cfg, act_dim, random)
            next_obs, env_state, reward, done, info = env.step(
                None, env_state, mid + half * a, env_params
            )
            pending.append((obs, a, reward, next_obs, info["crashed"]))
            obs, ret, collected = next_obs, ret + float(reward), collected + 1
            if len(pending) == learner.chunk:
                state, row = _learn_chunk(learner, state, pending, critic_warmup)
                actor, pending = numpy_actor(learner.networks, state.actor_params), []
                row.update(env_steps=collected, episodes=episode, wall_s=time.time() - t0)
                row["episode_return"] = float(np.mean(returns[-10:])) if returns else float("nan")
                history.append(row)
                if on_chunk is not None:
                    on_chunk(state, row)
                if max_minutes and time.time() - t0 > 60 * max_minutes:
                    return state, history
        returns.append(ret)
    return state, history


def numpy_actor(networks: DDPGNetworks, actor_params: Params) -> Callable[[np.ndarray], np.ndarray]:
    """The actor ``tanh(MLP(obs))`` in numpy, for collection: a few µs a call where a jitted call
    costs 100-200 µs on a busy CPU.  Equal to ``networks.action`` up to float rounding.

    Returns:
      ``obs [obs_dim] -> normalised action [act_dim]`` (float32).
    """
    act = {
        "relu": lambda x: np.maximum(x, 0.0),
        "tanh": np.tanh,
        "silu": lambda x: x / (1 + np.exp(-x)),
    }
    hidden = act[networks.actor.activation]
    dense = jax.device_get(actor_params)["params"]
    layers = [(np.asarray(dense[f"Dense_{i}"]["kernel"]), np.asarray(dense[f"Dense_{i}"]["bias"]))
              for i in range(len(dense))]  # fmt: skip

    def forward(obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, np.float32)
        for w, b in layers[:-1]:
            x = hidden(x @ w + b)
        w, b = layers[-1]
        return np.tanh(x @ w + b)

    return forward


def _explore(actor, obs, rng, cfg: DDPGConfig, act_dim: int, random: bool) -> np.ndarray:
    """A normalised exploration action in ``[-1, 1]^act_dim``."""
    if random:
        return rng.uniform(-1.0, 1.0, act_dim).astype(np.float32)
    a = actor(obs) + cfg.noise_std * rng.standard_normal(act_dim)
    return np.clip(a, -1.0, 1.0).astype(np.float32)


def _learn_chunk(learner, state, pending, critic_warmup: int) -> tuple[HostDDPGState, dict]:
    """Stack the chunk, and learn from it once the buffer holds ``learning_starts`` transitions."""
    cfg = learner.config
    obs, action, reward, next_obs, term = zip(*pending)
    chunk = {
        "obs": np.stack(obs),
        "action": np.stack(action),
        "reward": np.asarray(reward, np.float32),
        "next_obs": np.stack(next_obs),
        "terminated": np.asarray(term, bool),
    }
    if int(state.buffer.size) + len(pending) < max(cfg.learning_starts, cfg.batch_size):
        state = state.replace(buffer=replay_add(state.buffer, chunk))
        return state, {"learned": 0.0}
    train_actor = jnp.asarray(int(state.updates) >= critic_warmup)
    state, metrics = learner.learn(state, chunk, train_actor)
    return state, {"learned": 1.0, "train_actor": float(train_actor), **_floats(metrics)}


def _floats(metrics: dict) -> dict[str, float]:
    return {k: float(v) for k, v in jax.device_get(metrics).items()}


# ----------------------------------------------------------------------------------- evaluation
def evaluate_host(
    env: Env,
    env_params: PyTree,
    act: Callable,
    actor_params: Params,
    seeds: int = 20,
    first_seed: int = 0,
) -> dict:
    """Return mean ± std, steps and crashes of the deterministic actor, one race per reset key.

    Args:
      act: ``(actor_params, obs) -> normalised action`` (e.g. ``HostLearner.act``).
      seeds, first_seed: races reset with ``key(first_seed) .. key(first_seed + seeds - 1)``.
    """
    space = env.action_space
    mid, half = 0.5 * (space.high + space.low), 0.5 * (space.high - space.low)
    rets, steps, crashed, progress = [], [], [], []
    for seed in range(first_seed, first_seed + seeds):
        obs, state = env.reset(jax.random.key(seed), env_params)
        ret, t, done, info = 0.0, 0, False, {}
        while not done:
            action = mid + half * np.asarray(act(actor_params, obs))
            obs, state, reward, done, info = env.step(None, state, action, env_params)
            ret, t = ret + float(reward), t + 1
        rets.append(ret)
        steps.append(t)
        crashed.append(bool(info["crashed"]))
        progress.append(float(info.get("progress", np.nan)))
    return {
        "return_mean": float(np.mean(rets)),
        "return_std": float(np.std(rets)),
        "steps_mean": float(np.mean(steps)),
        "crashed": int(np.sum(crashed)),
        "episodes": seeds,
        "max_steps": int(getattr(env_params, "max_steps", 0)),
        "progress_mean": float(np.mean(progress)),
        "returns": [float(r) for r in rets],
    }
