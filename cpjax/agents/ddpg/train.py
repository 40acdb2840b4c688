"""DDPG (Lillicrap et al. 2016), optionally TD3 (Fujimoto et al. 2018), fully jitted.

One jitted ``update`` call runs ``steps_per_call`` vectorised env steps (B envs each), and after
each one ``updates_per_step`` gradient steps on minibatches from a ring replay buffer held in the
train state.  ``td3=False`` is plain DDPG: one critic, the actor and the Polyak-averaged targets
updated every gradient step, no target smoothing.  ``td3=True`` adds twin critics (min in the
target), target-policy smoothing noise and delayed actor/target updates.

Usage::

    cfg = DDPGConfig(num_envs=8, total_steps=50_000)
    trainer = make_train(cfg, env)
    state = trainer.init(jax.random.key(cfg.seed))
    state, metrics = trainer.update(state)
    policy, params = export_policy(trainer, state)      # NetworkPolicy: tanh(actor(obs)) in the box

or ``trainer, state, history = train(cfg, env)``.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from cpjax.agents.common import (
    bind_last,
    evaluate_deterministic,
    last_episode_stats,
    load_train_state,
    save_train_state,
    train_resumable,
)
from cpjax.agents.ddpg.networks import DDPGNetworks, make_ddpg_networks
from cpjax.agents.networks import NetworkPolicy
from cpjax.agents.replay import ReplayBuffer, replay_add, replay_init, replay_sample
from cpjax.envs.wrappers import AutoReset, EpisodeStats, VecEnv
from cpjax.limits import check_ranges
from cpjax.types import BoxSpace, Env, Params, PRNGKey, PyTree

__all__ = [
    "DDPGConfig",
    "DDPGState",
    "DDPGTrainer",
    "make_train",
    "train",
    "export_policy",
    "save_checkpoint",
    "load_checkpoint",
]


@dataclasses.dataclass(frozen=True)
class DDPGConfig:
    """DDPG/TD3 hyper-parameters.  Noise scales are in normalised action units (box -> [-1, 1])."""

    num_envs: int = 8  # B parallel envs
    buffer_size: int = 100_000  # transitions
    batch_size: int = 256
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005  # Polyak rate of the target networks
    noise: str = "gaussian"  # exploration: "gaussian" or "ou" (Ornstein-Uhlenbeck)
    noise_std: float = 0.1  # Gaussian std, or the OU sigma
    ou_theta: float = 0.15
    learning_starts: int = 1_000  # transitions with uniform-random actions before any update
    updates_per_step: int = 1  # gradient steps per vectorised env step
    steps_per_call: int = 100  # vectorised env steps per jitted call
    total_steps: int = 100_000  # env steps (all envs together)
    actor_hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)
    activation: str = "relu"
    td3: bool = False
    policy_delay: int = 2  # TD3 only
    target_noise: float = 0.2  # TD3 only
    target_noise_clip: float = 0.5  # TD3 only
    reward_scale: float = 1.0
    max_grad_norm: float = 0.0  # 0 = no clipping
    eval_envs: int = 16
    eval_steps: int = 1000
    seed: int = 0

    def __post_init__(self):
        for name in ("num_envs", "batch_size", "updates_per_step", "steps_per_call",
                     "policy_delay", "eval_envs", "eval_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"DDPGConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.buffer_size < self.num_envs:
            raise ValueError(
                f"DDPGConfig.buffer_size={self.buffer_size} must be >= num_envs={self.num_envs}"
            )
        if self.noise not in ("gaussian", "ou"):
            raise ValueError(f"DDPGConfig.noise must be 'gaussian' or 'ou', got {self.noise!r}")
        if self.activation not in ("tanh", "relu", "silu"):
            raise ValueError(f"DDPGConfig.activation must be tanh/relu/silu, got {self.activation!r}")
        object.__setattr__(self, "actor_hidden", tuple(self.actor_hidden))
        object.__setattr__(self, "critic_hidden", tuple(self.critic_hidden))
        check_ranges(self, positive=("actor_lr", "critic_lr", "reward_scale", "buffer_size"),
                     nonnegative=("noise_std", "ou_theta", "learning_starts", "total_steps", "target_noise",
                                  "target_noise_clip", "max_grad_norm"), unit=("gamma", "tau"),
                     sizes=("actor_hidden", "critic_hidden"))

    @property
    def algo(self) -> str:
        return "td3" if self.td3 else "ddpg"

    @property
    def num_env_steps(self) -> int:
        """Vectorised env steps in total (each is ``num_envs`` transitions)."""
        return max(1, self.total_steps // self.num_envs)


@flax.struct.dataclass
class DDPGState:
    """Everything DDPG carries between steps (checkpointed as a whole, replay buffer included)."""

    actor_params: Params
    critic_params: Params  # stacked [num_critics, ...]
    target_actor_params: Params
    target_critic_params: Params
    actor_opt_state: Any
    critic_opt_state: Any
    buffer: ReplayBuffer
    env_state: Any  # batched EpisodeStats(AutoReset(env)) state
    obs: jax.Array  # [B, obs_dim]
    noise: jax.Array  # [B, act_dim] OU exploration state (zeros for Gaussian)
    key: jax.Array
    step: jax.Array  # int32 vectorised env steps done
    updates: jax.Array  # int32 gradient steps done


class DDPGTrainer(NamedTuple):
    """What :func:`make_train` returns.

    ``init``/``update``/``evaluate`` are jitted and bound to ``env_params``; ``fns`` holds the
    unbound pure functions (``env_params`` explicit and traced), shared by every trainer with an
    equal ``(config, env)`` so a second trainer does not recompile.
    """

    config: DDPGConfig
    env: Env
    env_params: PyTree
    networks: DDPGNetworks
    init: Callable[[PRNGKey], DDPGState]
    env_step: Callable[[DDPGState], tuple[DDPGState, dict]]  # one vectorised step + updates
    update: Callable[[DDPGState], tuple[DDPGState, dict]]  # steps_per_call of them, jitted
    evaluate: Callable[[DDPGState, PRNGKey], dict]
    fns: "DDPGFunctions"


class DDPGFunctions(NamedTuple):
    """The pure functions behind a trainer, with ``env_params`` explicit."""

    networks: DDPGNetworks
    init: Callable[[PRNGKey, PyTree], DDPGState]  # jitted
    env_step: Callable[[DDPGState, PyTree], tuple[DDPGState, dict]]  # not jitted
    update: Callable[[DDPGState, PyTree], tuple[DDPGState, dict]]  # jitted
    evaluate: Callable[[DDPGState, PRNGKey, PyTree], dict]  # jitted


def make_train(config: DDPGConfig, env: Env, env_params: PyTree | None = None) -> DDPGTrainer:
    """Build DDPG's (or TD3's) pure functions for ``env``.

    Args:
      config: hyper-parameters.
      env: an unbatched ``cpjax.types.Env`` with a ``BoxSpace``; wrapped in
        ``EpisodeStats(AutoReset(.))`` and vmapped over ``config.num_envs``.
      env_params: the env's params (default ``env.default_params``).
    Returns:
      a :class:`DDPGTrainer`.
    Raises:
      TypeError: the action space is not a ``BoxSpace``.
    """
    if not isinstance(env.action_space, BoxSpace):
        raise TypeError(
            f"DDPG needs a BoxSpace action space, env {env.name!r} has {env.action_space!r}"
        )
    env_params = env.default_params if env_params is None else env_params
    static = dataclasses.replace(config, seed=0, total_steps=0)  # neither enters the compiled fns
    try:
        fns = _cached_functions(static, env)
    except TypeError:  # an unhashable env: build uncached
        fns = _functions(static, env)
    return DDPGTrainer(
        config=config,
        env=env,
        env_params=env_params,
        networks=fns.networks,
        init=bind_last(fns.init, env_params),
        env_step=bind_last(fns.env_step, env_params),
        update=bind_last(fns.update, env_params),
        evaluate=bind_last(fns.evaluate, env_params),
        fns=fns,
    )


def _functions(cfg: DDPGConfig, env: Env) -> DDPGFunctions:
    space = env.action_space
    act_dim, obs_dim = space.act_dim, env.obs_dim
    mid, half = 0.5 * (space.high + space.low), 0.5 * (space.high - space.low)
    venv = VecEnv(EpisodeStats(AutoReset(env)), cfg.num_envs)
    eval_venv = VecEnv(AutoReset(env), cfg.eval_envs)
    nets = make_ddpg_networks(
        act_dim, cfg.actor_hidden, cfg.critic_hidden, cfg.activation, 2 if cfg.td3 else 1
    )
    delay = cfg.policy_delay if cfg.td3 else 1
    start = max(cfg.learning_starts, cfg.batch_size)

    def opt(lr):
        if cfg.max_grad_norm > 0:
            return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(lr))
        return optax.adam(lr)

    actor_tx, critic_tx = opt(cfg.actor_lr), opt(cfg.critic_lr)
    example = {
        "obs": jnp.zeros((obs_dim,)),
        "action": jnp.zeros((act_dim,)),
        "reward": jnp.zeros(()),
        "next_obs": jnp.zeros((obs_dim,)),
        "terminated": jnp.zeros((), bool),
    }

    @jax.jit
    def init(key: PRNGKey, env_params: PyTree) -> DDPGState:
        k_actor, k_critic, k_env, k_state = jax.random.split(key, 4)
        actor_params = nets.init_actor(k_actor, obs_dim)
        critic_params = nets.init_critics(k_critic, obs_dim, act_dim)
        obs, env_state = venv.reset(k_env, env_params)
        return DDPGState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_actor_params=actor_params,
            target_critic_params=critic_params,
            actor_opt_state=actor_tx.init(actor_params),
            critic_opt_state=critic_tx.init(critic_params),
            buffer=replay_init(example, cfg.buffer_size),
            env_state=env_state,
            obs=obs,
            noise=jnp.zeros((cfg.num_envs, act_dim)),
            key=k_state,
            step=jnp.zeros((), jnp.int32),
            updates=jnp.zeros((), jnp.int32),
        )

    # ------------------------------------------------------------------------ gradient step
    def critic_loss(critic_params, target_actor, target_critic, batch, key):
        a_next = nets.action(target_actor, batch["next_obs"])
        if cfg.td3:
            eps = jnp.clip(
                cfg.target_noise * jax.random.normal(key, a_next.shape),
                -cfg.target_noise_clip, cfg.target_noise_clip,
            )
            a_next = jnp.clip(a_next + eps, -1.0, 1.0)
        q_next = nets.q_values(target_critic, batch["next_obs"], a_next).min(axis=0)
        not_term = 1.0 - batch["terminated"].astype(jnp.float32)
        y = jax.lax.stop_gradient(
            cfg.reward_scale * batch["reward"] + cfg.gamma * not_term * q_next
        )
        q = nets.q_values(critic_params, batch["obs"], batch["action"])  # [n, N]
        return jnp.mean(jnp.sum((q - y[None]) ** 2, axis=0)), q.mean()

    def actor_loss(actor_params, critic_params, obs):
        a = nets.action(actor_params, obs)
        q0 = nets.critic.apply(jax.tree_util.tree_map(lambda x: x[0], critic_params), obs, a)
        return -jnp.mean(q0)

    def grad_step(state: DDPGState, key: PRNGKey) -> tuple[DDPGState, dict]:
        k_sample, k_noise = jax.random.split(key)
        batch = replay_sample(state.buffer, k_sample, cfg.batch_size)
        (c_loss, q_mean), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(
            state.critic_params, state.target_actor_params, state.target_critic_params, batch,
            k_noise,
        )
        c_upd, c_opt = critic_tx.update(c_grads, state.critic_opt_state, state.critic_params)
        critic_params = optax.apply_updates(state.critic_params, c_upd)

        def actor_and_targets(_):
            a_loss, a_grads = jax.value_and_grad(actor_loss)(
                state.actor_params, critic_params, batch["obs"]
            )
            a_upd, a_opt = actor_tx.update(a_grads, state.actor_opt_state, state.actor_params)
            actor_params = optax.apply_updates(state.actor_params, a_upd)
            t_actor = optax.incremental_update(actor_params, state.target_actor_params, cfg.tau)
            t_critic = optax.incremental_update(critic_params, state.target_critic_params, cfg.tau)
            return actor_params, a_opt, t_actor, t_critic, a_loss

        def skip(_):
            return (state.actor_params, state.actor_opt_state, state.target_actor_params,
                    state.target_critic_params, jnp.zeros(()))

        if delay == 1:
            out = actor_and_targets(None)
        else:
            out = jax.lax.cond(state.updates % delay == 0, actor_and_targets, skip, None)
        actor_params, a_opt, t_actor, t_critic, a_loss = out
        new = state.replace(
            actor_params=actor_params,
            critic_params=critic_params,
            target_actor_params=t_actor,
            target_critic_params=t_critic,
            actor_opt_state=a_opt,
            critic_opt_state=c_opt,
            updates=state.updates + 1,
        )
        return new, {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": q_mean}

    # ------------------------------------------------------------------------------ env step
    def env_step(state: DDPGState, env_params: PyTree) -> tuple[DDPGState, dict]:
        key, k_noise, k_rand, k_env, k_upd = jax.random.split(state.key, 5)
        b = cfg.num_envs
        a_pol = nets.action(state.actor_params, state.obs)  # [B, act_dim]
        eps = jax.random.normal(k_noise, (b, act_dim))
        if cfg.noise == "ou":
            noise = state.noise - cfg.ou_theta * state.noise + cfg.noise_std * eps
        else:
            noise = cfg.noise_std * eps
        a_explore = jnp.clip(a_pol + noise, -1.0, 1.0)
        a_random = jax.random.uniform(k_rand, (b, act_dim), minval=-1.0, maxval=1.0)
        a = jnp.where(state.buffer.size >= cfg.learning_starts, a_explore, a_random)

        next_obs, env_state, reward, done, info = venv.step(
            k_env, state.env_state, mid + half * a, env_params
        )
        buffer = replay_add(
            state.buffer,
            {
                "obs": state.obs,
                "action": a,
                "reward": reward,
                "next_obs": info["final_obs"],
                "terminated": info["terminated"],
            },
        )
        if cfg.noise == "ou":
            noise = jnp.where(done[:, None], 0.0, noise)
        else:
            noise = state.noise
        state = state.replace(
            buffer=buffer, env_state=env_state, obs=next_obs, noise=noise, key=key,
            step=state.step + 1,
        )

        def do_updates(s):
            s, m = jax.lax.scan(grad_step, s, jax.random.split(k_upd, cfg.updates_per_step))
            return s, jax.tree_util.tree_map(jnp.mean, m)

        def no_updates(s):
            z = jnp.zeros(())
            return s, {"critic_loss": z, "actor_loss": z, "q_mean": z}

        learn = buffer.size >= start
        state, metrics = jax.lax.cond(learn, do_updates, no_updates, state)
        donef = done.astype(jnp.float32)
        metrics = {
            **metrics,
            "learned": learn.astype(jnp.float32),
            "episodes": donef.sum(),
            "return_sum": (info["episode_return"] * donef).sum(),
            "length_sum": (info["episode_length"] * donef).sum(),
        }
        return state, metrics

    @jax.jit
    def update(state: DDPGState, env_params: PyTree) -> tuple[DDPGState, dict]:
        state, m = jax.lax.scan(
            lambda s, _: env_step(s, env_params), state, None, length=cfg.steps_per_call
        )
        n_learn = jnp.maximum(m["learned"].sum(), 1.0)
        n_ep, nan = m["episodes"].sum(), jnp.nan
        mean_learned = lambda x: (x * m["learned"]).sum() / n_learn  # noqa: E731
        metrics = {
            "critic_loss": mean_learned(m["critic_loss"]),
            "actor_loss": mean_learned(m["actor_loss"]),
            "q_mean": mean_learned(m["q_mean"]),
            "episodes": n_ep,
            "episode_return": jnp.where(n_ep > 0, m["return_sum"].sum() / jnp.maximum(n_ep, 1), nan),
            "episode_length": jnp.where(n_ep > 0, m["length_sum"].sum() / jnp.maximum(n_ep, 1), nan),
            **last_episode_stats(state.env_state),
            "buffer_size": state.buffer.size.astype(jnp.float32),
        }
        return state, metrics

    @jax.jit
    def evaluate(state: DDPGState, key: PRNGKey, env_params: PyTree) -> dict:
        """One episode (at most ``eval_steps``) per eval env with the deterministic actor."""
        act = lambda obs: mid + half * nets.action(state.actor_params, obs)  # noqa: E731
        return evaluate_deterministic(eval_venv, act, env_params, key, cfg.eval_envs, cfg.eval_steps)

    return DDPGFunctions(nets, init, env_step, update, evaluate)


_cached_functions = functools.lru_cache(maxsize=32)(_functions)



# --------------------------------------------------------------------------------------- export
def export_policy(trainer: DDPGTrainer, state: DDPGState) -> tuple[NetworkPolicy, Params]:
    """The trained actor as a ``NetworkPolicy``: its module outputs pre-tanh, ``output`` squashes.

    ``policy.output(params, obs) == mid + half * tanh(actor(obs))``: the action DDPG takes without
    exploration noise.
    """
    return NetworkPolicy(trainer.networks.actor, trainer.env.action_space), state.actor_params


# ---------------------------------------------------------------------------------- checkpoints
def save_checkpoint(
    path: str | Path, trainer: DDPGTrainer, state: DDPGState, extra: dict | None = None
) -> None:
    """Save the full train state, replay buffer included (``NAME.msgpack`` + ``NAME.json``)."""
    step = int(state.step)
    save_train_state(
        path,
        state,
        algo=trainer.config.algo,
        env_name=trainer.env.name,
        config=trainer.config,
        extra={"step": step, "env_steps": step * trainer.config.num_envs, **(extra or {})},
    )


def load_checkpoint(path: str | Path, trainer: DDPGTrainer) -> DDPGState:
    """Load a state saved by :func:`save_checkpoint`; training resumes where it stopped.

    Raises:
      cpjax.checkpoint.CheckpointError: different algo/env/config, or mismatched arrays.
    """
    state, _ = load_train_state(
        path,
        lambda: trainer.init(jax.random.key(0)),
        algo=trainer.config.algo,
        env_name=trainer.env.name,
        config=trainer.config,
    )
    return state


# ----------------------------------------------------------------------------------- the loop
def train(
    config: DDPGConfig,
    env: Env,
    env_params: PyTree | None = None,
    *,
    progress: bool = True,
    checkpoint_path: str | Path | None = None,
    checkpoint_every: int = 0,
    resume: bool = False,
    on_call: Callable[[DDPGState, dict], None] | None = None,
) -> tuple[DDPGTrainer, DDPGState, list[dict]]:
    """Train for ``config.total_steps`` env steps; arguments as in the PPO ``train``.

    Returns:
      ``(trainer, state, history)``; one dict of floats per jitted call.
    """
    trainer = make_train(config, env, env_params)
    state, history = train_resumable(
        trainer.update,
        lambda: trainer.init(jax.random.key(config.seed)),
        lambda: load_checkpoint(checkpoint_path, trainer),
        lambda s: save_checkpoint(checkpoint_path, trainer, s),
        checkpoint_path=checkpoint_path, checkpoint_every=checkpoint_every, resume=resume, on_call=on_call,
        iteration=lambda s: int(s.step), num_iters=config.num_env_steps, iters_per_call=config.steps_per_call,
        steps_per_iter=config.num_envs, progress=progress, desc=f"{config.algo} {env.name}",
    )
    return trainer, state, history
