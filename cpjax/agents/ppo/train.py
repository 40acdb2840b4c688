"""PPO, purejaxrl style: one jitted update = rollout + GAE + epochs x minibatches, all in scans.

Usage::

    cfg = PPOConfig(num_envs=16, total_steps=100_000)
    trainer = make_train(cfg, env)                       # env: any unbatched cpjax Env
    state = trainer.init(jax.random.key(cfg.seed))
    state, metrics = trainer.update(state)               # cfg.iters_per_call iterations, jitted
    print(trainer.evaluate(state, jax.random.key(1)))
    policy, params = export_policy(trainer, state)       # NetworkPolicy on raw observations

or simply ``trainer, state, history = train(cfg, env)`` (a thin loop with a tqdm bar, optional
checkpoints and resume).  Everything is a function of the seed: same seed, same parameters.

Data-parallel: ``make_train(cfg, env, devices=2)`` (or ``"all"``) splits the B envs, and every
minibatch, over devices (``cpjax.sharding``'s mesh, sharding constraints under the same ``jit``): the
same program as on one device, so the same training run up to the order of float sums; XLA
all-reduces the gradients.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import optax

from cpjax.agents.common import bind_last, evaluate_deterministic, last_episode_stats, masked_mean, train_resumable
from cpjax.agents.normalization import (
    RunningMeanStd,
    init_running_stats,
    normalize,
    update_running_stats,
)
from cpjax.agents.ppo.export import export_policy, load_checkpoint, save_checkpoint  # noqa: F401 (export_policy: train's API)
from cpjax.agents.ppo.losses import Batch, gae, ppo_loss
from cpjax.agents.ppo.networks import PPONetworks, make_ppo_networks
from cpjax.envs.wrappers import AutoReset, EpisodeStats, VecEnv
from cpjax.agents.common import RolloutSchedule
from cpjax.limits import check_ranges
from cpjax.sharding import batch_sharding, make_mesh, replicated, resolve_devices
from cpjax.types import Array, Env, Params, PRNGKey, PyTree

__all__ = [
    "PPOConfig",
    "PPOState",
    "PPOTrainer",
    "make_train",
    "train",
    "export_policy",
    "save_checkpoint",
    "load_checkpoint",
]


@dataclasses.dataclass(frozen=True)
class PPOConfig(RolloutSchedule):
    """PPO hyper-parameters; defaults run on a laptop CPU in a minute on small envs."""

    num_envs: int = 16  # B parallel envs
    rollout_len: int = 64  # T steps per env per iteration
    epochs: int = 4
    minibatches: int = 4  # per epoch; B*T must be divisible by it
    lr: float = 3e-4
    anneal_lr: bool = False  # linear decay to 0 over total_steps
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    clip_value: bool = True
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    total_steps: int = 100_000  # env steps (all envs together)
    actor_hidden: tuple[int, ...] = (64, 64)
    critic_hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    normalize_obs: bool = False
    normalize_advantage: bool = True
    reward_scale: float = 1.0
    init_log_std: float = 0.0  # the Gaussian head's starting log-std (SB3 zoo's MuJoCo PPO: -2)
    iters_per_call: int = 1  # iterations scanned inside one jitted update call
    eval_envs: int = 16
    eval_steps: int = 1000  # max steps of an evaluation episode
    seed: int = 0

    def __post_init__(self):
        for name in ("num_envs", "rollout_len", "epochs", "minibatches", "iters_per_call",
                     "eval_envs", "eval_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"PPOConfig.{name} must be >= 1, got {getattr(self, name)}")
        if (self.num_envs * self.rollout_len) % self.minibatches:
            raise ValueError(
                f"PPOConfig: num_envs*rollout_len = {self.num_envs * self.rollout_len} is not "
                f"divisible by minibatches = {self.minibatches}"
            )
        if self.activation not in ("tanh", "relu", "silu"):
            raise ValueError(f"PPOConfig.activation must be tanh/relu/silu, got {self.activation!r}")
        object.__setattr__(self, "actor_hidden", tuple(self.actor_hidden))
        object.__setattr__(self, "critic_hidden", tuple(self.critic_hidden))
        check_ranges(self, positive=("lr", "clip", "max_grad_norm", "reward_scale"),
                     nonnegative=("ent_coef", "vf_coef", "total_steps"), unit=("gamma", "gae_lambda"),
                     sizes=("actor_hidden", "critic_hidden"))


@flax.struct.dataclass
class PPOState:
    """Everything PPO carries between iterations (checkpointed as a whole)."""

    params: Params  # {"actor": ..., "critic": ...}
    opt_state: Any
    obs_stats: RunningMeanStd  # unused (identity) unless config.normalize_obs
    env_state: Any  # batched EpisodeStats(AutoReset(env)) state, leaves [B, ...]
    obs: jax.Array  # [B, obs_dim] raw observations the next rollout starts from
    key: jax.Array  # PRNG key (typed or raw, as given to init)
    iteration: jax.Array  # int32 iterations done


class PPOTrainer(NamedTuple):
    """What :func:`make_train` returns.

    ``init``/``update``/``evaluate`` are jitted and bound to ``env_params``; the unbound pure
    functions (``env_params`` an explicit, traced argument, so a sweep over env parameters does
    not retrace) are in ``fns``.  The jitted functions are shared by every trainer with equal
    ``(config, env, head)``, so building a second trainer does not recompile.
    """

    config: PPOConfig
    env: Env  # the unwrapped env the user passed
    env_params: PyTree
    networks: PPONetworks
    init: Callable[[PRNGKey], PPOState]
    update_step: Callable[[PPOState], tuple[PPOState, dict]]  # one iteration, not jitted
    update: Callable[[PPOState], tuple[PPOState, dict]]  # iters_per_call iterations, jitted
    evaluate: Callable[[PPOState, PRNGKey], dict]  # jitted deterministic evaluation
    fns: "PPOFunctions"


class PPOFunctions(NamedTuple):
    """The pure functions behind a trainer, with ``env_params`` explicit."""

    networks: PPONetworks
    init: Callable[[PRNGKey, PyTree], PPOState]  # jitted
    update_step: Callable[[PPOState, PyTree], tuple[PPOState, dict]]  # one iteration, not jitted
    update: Callable[[PPOState, PyTree], tuple[PPOState, dict]]  # jitted
    evaluate: Callable[[PPOState, PRNGKey, PyTree], dict]  # jitted


def make_train(
    config: PPOConfig,
    env: Env,
    env_params: PyTree | None = None,
    head: nn.Module | None = None,
    devices: int | str = 1,
) -> PPOTrainer:
    """Build PPO's pure functions for ``env``.

    Args:
      config: hyper-parameters.
      env: an unbatched ``cpjax.types.Env``; it is wrapped in ``EpisodeStats(AutoReset(.))``
        and vmapped over ``config.num_envs``.  Episodes must end on their own (a time limit in the
        env, or wrap it in ``cpjax.envs.wrappers.TimeLimit``).
      env_params: the env's params (default ``env.default_params``).
      head: the policy's distribution head (default from the action space).  Any module
        returning a ``cpjax.agents.distributions`` distribution works, including ``JointHead``.
      devices: data-parallel over this many devices (``"all"`` or an int); ``num_envs`` and the
        minibatch size must split evenly over them.
    Returns:
      a :class:`PPOTrainer`.
    """
    n_dev = resolve_devices(devices)
    mb = config.steps_per_iter // config.minibatches
    if config.num_envs % n_dev or mb % n_dev:
        raise ValueError(f"devices={devices!r}: num_envs ({config.num_envs}) and the minibatch size ({mb}) "
                         f"must be multiples of the device count ({n_dev})")
    env_params = env.default_params if env_params is None else env_params
    # the seed (init takes a key) and, without lr annealing, total_steps do not enter the compiled
    # functions: drop them from the cache key so seeds and run lengths share one compilation
    static = dataclasses.replace(
        config, seed=0, total_steps=config.total_steps if config.anneal_lr else 0
    )
    try:
        fns = _cached_functions(static, env, head, n_dev)
    except TypeError:  # an unhashable env or head: build uncached
        fns = _functions(static, env, head, n_dev)
    return PPOTrainer(
        config=config,
        env=env,
        env_params=env_params,
        networks=fns.networks,
        init=bind_last(fns.init, env_params),
        update_step=bind_last(fns.update_step, env_params),
        update=bind_last(fns.update, env_params),
        evaluate=bind_last(fns.evaluate, env_params),
        fns=fns,
    )


def _functions(cfg: PPOConfig, env: Env, head: nn.Module | None, devices: int = 1) -> PPOFunctions:
    venv = VecEnv(EpisodeStats(AutoReset(env)), cfg.num_envs)
    mesh = make_mesh(devices) if devices > 1 else None

    def on_envs(tree: PyTree, axis: int = 0) -> PyTree:
        """Data split over the devices along ``axis`` (the envs / samples); identity on one device."""
        return tree if mesh is None else jax.lax.with_sharding_constraint(tree, batch_sharding(mesh, axis))

    def placed(state: PPOState) -> PPOState:
        """The envs split over the devices, everything else a copy on each."""
        if mesh is None:
            return state
        copy = lambda tree: jax.lax.with_sharding_constraint(tree, replicated(mesh))  # noqa: E731
        return state.replace(params=copy(state.params), opt_state=copy(state.opt_state), obs_stats=copy(state.obs_stats),
                             env_state=on_envs(state.env_state), obs=on_envs(state.obs))
    eval_venv = VecEnv(AutoReset(env), cfg.eval_envs)
    nets = make_ppo_networks(
        env.action_space, cfg.actor_hidden, cfg.critic_hidden, cfg.activation, head, cfg.init_log_std
    )
    tx = make_optimizer(cfg)

    def norm(stats: RunningMeanStd, obs: jax.Array) -> jax.Array:
        return normalize(stats, obs) if cfg.normalize_obs else obs

    # features an env asks to leave unnormalised (its last ones: e.g. the antagonist's budget
    # features, already in [0, 1] and nearly constant while attacks are rare, which a running
    # std would blow up to tens of sigma)
    keep_raw = int(getattr(env, "unnormalized_features", 0))

    @jax.jit
    def init(key: PRNGKey, env_params: PyTree) -> PPOState:
        k_actor, k_critic, k_env, k_state = jax.random.split(key, 4)
        dummy = jnp.zeros((env.obs_dim,))
        params = {
            "actor": nets.actor.init(k_actor, dummy),
            "critic": nets.critic.init(k_critic, dummy),
        }
        obs, env_state = venv.reset(k_env, env_params)
        return placed(PPOState(
            params=params,
            opt_state=tx.init(params),
            obs_stats=init_running_stats(env.obs_dim),
            env_state=env_state,
            obs=obs,
            key=k_state,
            iteration=jnp.zeros((), jnp.int32),
        ))

    def rollout(state: PPOState, key: PRNGKey, env_params: PyTree):
        """``rollout_len`` steps of the B envs under the sampling policy; leaves ``[T, B, ...]``."""

        def one(carry, k):
            env_state, obs = on_envs(carry)  # each step partitioned over the envs, not gathered
            k_act, k_env = jax.random.split(k)
            obs_n = norm(state.obs_stats, obs)
            dist = nets.actor.apply(state.params["actor"], obs_n)
            raw = dist.sample(k_act)
            value = nets.critic.apply(state.params["critic"], obs_n)
            next_obs, env_state, reward, done, info = venv.step(
                k_env, env_state, dist.postprocess(raw), env_params
            )
            tr = {
                "obs": obs,
                "action": raw,
                "log_prob": dist.log_prob(raw),
                "value": value,
                "reward": reward,
                "done": done,
                "terminated": info["terminated"],
                "final_obs": info["final_obs"],
                "episode_return": info["episode_return"],
                "episode_length": info["episode_length"],
            }
            return on_envs(((env_state, next_obs), tr))

        keys = jax.random.split(key, cfg.rollout_len)
        (env_state, obs), traj = jax.lax.scan(one, (state.env_state, state.obs), keys)
        return env_state, obs, traj

    sgd = make_sgd(cfg, nets, tx, on_envs)

    def update_step(state: PPOState, env_params: PyTree) -> tuple[PPOState, dict]:
        key, k_roll, k_sgd = jax.random.split(state.key, 3)
        state = placed(state)
        env_state, obs, traj = rollout(state, k_roll, env_params)
        traj = on_envs(traj, axis=1)  # [T, B, ...]

        next_value = nets.critic.apply(
            state.params["critic"], norm(state.obs_stats, traj["final_obs"])
        )
        adv, target = gae(
            traj["reward"] * cfg.reward_scale, traj["value"], next_value,
            traj["terminated"], traj["done"], cfg.gamma, cfg.gae_lambda,
        )
        flat = lambda x: jnp.reshape(x, (cfg.steps_per_iter,) + x.shape[2:])  # noqa: E731
        batch = Batch(
            obs=flat(norm(state.obs_stats, traj["obs"])),
            action=jax.tree_util.tree_map(flat, traj["action"]),
            log_prob=flat(traj["log_prob"]),
            value=flat(traj["value"]),
            advantage=flat(adv),
            target=flat(target),
        )
        params, opt_state, metrics = sgd(state.params, state.opt_state, batch, k_sgd)

        obs_stats = state.obs_stats
        if cfg.normalize_obs:
            obs_stats = update_running_stats(obs_stats, traj["obs"])
            if keep_raw:  # the env's last features stay as they are (identity statistics)
                obs_stats = obs_stats.replace(mean=obs_stats.mean.at[-keep_raw:].set(0.0),
                                              var=obs_stats.var.at[-keep_raw:].set(1.0))
        done = traj["done"].astype(jnp.float32)
        n_done = done.sum()
        metrics = {
            **metrics,
            "episode_return": masked_mean(traj["episode_return"], done),
            "episode_length": masked_mean(traj["episode_length"], done),
            "episodes": n_done,
            **last_episode_stats(env_state),
            "value_mean": traj["value"].mean(),
        }
        new = PPOState(
            params=params,
            opt_state=opt_state,
            obs_stats=obs_stats,
            env_state=env_state,
            obs=obs,
            key=key,
            iteration=state.iteration + 1,
        )
        return placed(new), metrics

    @jax.jit
    def update(state: PPOState, env_params: PyTree) -> tuple[PPOState, dict]:
        return jax.lax.scan(
            lambda s, _: update_step(s, env_params), state, None, length=cfg.iters_per_call
        )

    @jax.jit
    def evaluate(state: PPOState, key: PRNGKey, env_params: PyTree) -> dict:
        """One episode (at most ``eval_steps``) in each of ``eval_envs`` envs, deterministic policy.

        Returns:
          ``return_mean``, ``return_std``, ``return_min``, ``length_mean``, ``completed`` (fraction of
          episodes that ended within ``eval_steps``).
        """

        def act(obs):
            dist = nets.actor.apply(state.params["actor"], norm(state.obs_stats, obs))
            return dist.postprocess(dist.mode())

        return evaluate_deterministic(eval_venv, act, env_params, key, cfg.eval_envs, cfg.eval_steps)

    return PPOFunctions(nets, init, update_step, update, evaluate)


def make_sgd(cfg: PPOConfig, nets: PPONetworks, tx: optax.GradientTransformation,
             on_envs: Callable[..., PyTree] = lambda tree, axis=0: tree,
             loss: Callable[[Params, PyTree], tuple[Array, dict]] | None = None) -> Callable:
    """PPO's optimisation phase: ``sgd(params, opt_state, batch, key) -> (params, opt_state,
    metrics)``, ``cfg.epochs`` passes of ``cfg.minibatches`` Adam steps over ``batch`` (leaves
    ``[steps_per_iter, ...]``), all in scans (not jitted here: the caller jits).  ``on_envs`` places
    the minibatches' samples (data-parallel training); the default keeps them where they are.
    ``loss(params, minibatch) -> (loss, metrics)`` replaces :func:`ppo_loss` (e.g. the host
    antagonist's, which masks the parts of an action that did not act)."""
    n = cfg.steps_per_iter
    mb = n // cfg.minibatches
    if loss is None:
        def loss(p, b):
            return ppo_loss(nets, p, b, cfg.clip, cfg.vf_coef, cfg.ent_coef, cfg.clip_value, cfg.normalize_advantage)

    def minibatch_step(carry, mb_batch):
        params, opt_state = carry
        mb_batch = on_envs(mb_batch)  # the minibatch's samples split: XLA all-reduces the gradient
        grads, metrics = jax.grad(lambda p: loss(p, mb_batch), has_aux=True)(params)
        updates, opt_state = tx.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), metrics

    def sgd(params, opt_state, batch: Batch, key: PRNGKey):
        def epoch(carry, k):
            perm = jax.random.permutation(k, n)
            shuffled = jax.tree_util.tree_map(
                lambda x: jnp.reshape(x[perm], (cfg.minibatches, mb) + x.shape[1:]), batch
            )
            return jax.lax.scan(minibatch_step, carry, on_envs(shuffled, axis=1))

        (params, opt_state), metrics = jax.lax.scan(
            epoch, (params, opt_state), jax.random.split(key, cfg.epochs)
        )
        return params, opt_state, jax.tree_util.tree_map(jnp.mean, metrics)

    return sgd


def make_optimizer(cfg: PPOConfig) -> optax.GradientTransformation:
    """Adam (eps 1e-5) after global-norm clipping, the learning rate linearly annealed to 0 over the
    run's updates when ``cfg.anneal_lr``."""
    n_updates = cfg.num_iters * cfg.epochs * cfg.minibatches
    lr = optax.linear_schedule(cfg.lr, 0.0, n_updates) if cfg.anneal_lr else cfg.lr
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(lr, eps=1e-5))


_cached_functions = functools.lru_cache(maxsize=32)(_functions)


# ----------------------------------------------------------------------------------- the loop
def train(
    config: PPOConfig,
    env: Env,
    env_params: PyTree | None = None,
    *,
    head: nn.Module | None = None,
    progress: bool = True,
    checkpoint_path: str | Path | None = None,
    checkpoint_every: int = 0,
    resume: bool = False,
    on_call: Callable[[PPOState, dict], None] | None = None,
    devices: int | str = 1,
) -> tuple[PPOTrainer, PPOState, list[dict]]:
    """Train PPO for ``config.total_steps`` env steps with a thin Python loop.

    Args:
      config, env, env_params, head: as in :func:`make_train`.
      progress: show a tqdm bar.
      checkpoint_path: where to save the train state (at the end, and every ``checkpoint_every``
        calls if > 0).
      resume: continue from ``checkpoint_path`` if it exists.
      on_call: ``on_call(state, row)`` after each jitted call (logging); returning True stops early.
      devices: data-parallel over this many devices (``"all"`` or an int; :func:`make_train`).
    Returns:
      ``(trainer, state, history)``; ``history`` holds one dict of floats per jitted call.
    """
    trainer = make_train(config, env, env_params, head, devices)
    state, history = train_resumable(
        trainer.update,
        lambda: trainer.init(jax.random.key(config.seed)),
        lambda: load_checkpoint(checkpoint_path, trainer),
        lambda s: save_checkpoint(checkpoint_path, trainer, s),
        checkpoint_path=checkpoint_path, checkpoint_every=checkpoint_every, resume=resume, on_call=on_call,
        iteration=lambda s: int(s.iteration), num_iters=config.num_iters, iters_per_call=config.iters_per_call,
        steps_per_iter=config.steps_per_iter, progress=progress, desc=f"ppo {env.name}",
    )
    return trainer, state, history
