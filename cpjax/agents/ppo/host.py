"""PPO with the rollout on native MuJoCo (:class:`cpjax.envs.mujoco_host.HostMujoco`): the CPU path.

Stable-Baselines3 style: few envs, long rollouts, many epochs, observation normalisation and
reward normalisation by the running standard deviation of the discounted return (SB3's
``VecNormalize``, clipped to +-``clip_reward``).  The rollout is a host loop (one jitted policy
call per step for all envs, MuJoCo's C step per env); GAE and the epochs of minibatch Adam steps
are one jitted call per iteration, the same :func:`cpjax.agents.ppo.train.make_sgd` as the
on-device trainer.  The result exports to the same ``VictimActor`` and runs in the MJX env.

    cfg = PPOConfig(num_envs=1, rollout_len=512, epochs=5, minibatches=16, normalize_obs=True, ...)
    trainer, state, history = train_host(cfg, "hopper", normalize_reward=True)
    policy, params = export_host_policy(trainer, state)

Resuming restores the learner (parameters, optimiser, normalisers, key, iteration); the host envs
start fresh episodes.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.agents.common import load_train_state, save_train_state, train_resumable
from cpjax.agents.networks import NetworkPolicy
from cpjax.agents.normalization import STD_EPS, RunningMeanStd, init_running_stats
from cpjax.agents.ppo.losses import Batch, gae
from cpjax.agents.ppo.networks import PPONetworks, VictimActor, make_ppo_networks, victim_variables
from cpjax.agents.ppo.train import PPOConfig, make_optimizer, make_sgd
from cpjax.envs.mujoco import MujocoEnv
from cpjax.envs.mujoco_host import HostMujoco
from cpjax.types import Params

__all__ = ["HostPPOState", "HostTrainer", "NumpyActorCritic", "train_host", "export_host_policy", "host_evaluate"]


@flax.struct.dataclass
class HostPPOState:
    """The learner's state (what is checkpointed; the host envs are not)."""

    params: Params
    opt_state: Any
    obs_stats: RunningMeanStd
    ret_stats: RunningMeanStd  # of the discounted return, [1]
    key: jax.Array
    iteration: jax.Array


class HostTrainer(NamedTuple):
    config: PPOConfig
    env: HostMujoco
    networks: PPONetworks
    normalize_reward: bool
    clip_reward: float


def make_host_init(cfg: PPOConfig, nets: PPONetworks, tx, obs_dim: int) -> Callable[[jax.Array], HostPPOState]:
    """The jitted ``init(key) -> HostPPOState`` of a host PPO run (also the template to load one)."""

    @jax.jit
    def init(key):
        k_actor, k_critic, k_state = jax.random.split(key, 3)
        dummy = jnp.zeros((obs_dim,))
        params = {"actor": nets.actor.init(k_actor, dummy), "critic": nets.critic.init(k_critic, dummy)}
        return HostPPOState(params=params, opt_state=tx.init(params), obs_stats=init_running_stats(obs_dim),
                            ret_stats=init_running_stats(1), key=k_state, iteration=jnp.zeros((), jnp.int32))

    return init


def host_state_template(cfg: PPOConfig, mjx_env: MujocoEnv) -> HostPPOState:
    """A fresh state of the structure ``train_host(cfg, ...)`` checkpoints (for loading one)."""
    nets = make_ppo_networks(mjx_env.action_space, cfg.actor_hidden, cfg.critic_hidden, cfg.activation,
                             init_log_std=cfg.init_log_std)
    return make_host_init(cfg, nets, make_optimizer(cfg), mjx_env.obs_dim)(jax.random.key(0))


def train_host(
    config: PPOConfig,
    task: str,
    *,
    normalize_reward: bool = True,
    clip_reward: float = 10.0,
    progress: bool = True,
    checkpoint_path: str | Path | None = None,
    checkpoint_every: int = 0,
    resume: bool = False,
    on_call: Callable[[HostPPOState, dict], Any] | None = None,
    mjx_env: MujocoEnv | None = None,
) -> tuple[HostTrainer, HostPPOState, list[dict]]:
    """Train PPO on ``task``'s native-MuJoCo copy for ``config.total_steps`` env steps.

    Args:
      config: PPO hyper-parameters (``num_envs`` host envs, ``rollout_len`` steps each per
        iteration; ``iters_per_call`` and the eval fields are not used).
      task: ``hopper``, ``walker2d`` or ``halfcheetah``.
      normalize_reward: divide rewards by the running std of the discounted return (then clip).
      clip_reward: the clip after normalising.
      progress, checkpoint_path, checkpoint_every, resume, on_call: as in
        :func:`cpjax.agents.ppo.train.train` (one call = one iteration).
      mjx_env: the task's ``MujocoEnv`` if already built (its model is used).
    Returns:
      ``(trainer, state, history)``; each history row has ``episode_return`` / ``episode_length``
      (means over the episodes finished in the iteration, unnormalised), the losses and
      ``episodes``.
    """
    cfg = config
    env = HostMujoco(task, cfg.num_envs, seed=cfg.seed, max_steps=cfg.eval_steps, mjx_env=mjx_env)
    nets = make_ppo_networks(env.mjx_env.action_space, cfg.actor_hidden, cfg.critic_hidden, cfg.activation,
                             init_log_std=cfg.init_log_std)
    tx = make_optimizer(cfg)
    sgd = make_sgd(cfg, nets, tx)
    trainer = HostTrainer(cfg, env, nets, normalize_reward, clip_reward)

    init = make_host_init(cfg, nets, tx, env.obs_dim)

    @jax.jit
    def learn(state: HostPPOState, traj: dict, key):
        """GAE and the epochs; ``traj``'s observations are normalised as the policy saw them."""
        next_value = nets.critic.apply(state.params["critic"], traj["final_obs"])
        adv, target = gae(traj["reward"], traj["value"], next_value, traj["terminated"], traj["done"],
                          cfg.gamma, cfg.gae_lambda)
        flat = lambda x: jnp.reshape(x, (cfg.steps_per_iter,) + x.shape[2:])  # noqa: E731
        batch = Batch(obs=flat(traj["obs"]), action=flat(traj["action"]), log_prob=flat(traj["log_prob"]),
                      value=flat(traj["value"]), advantage=flat(adv), target=flat(target))
        return sgd(state.params, state.opt_state, batch, key)

    host = {"obs": None, "ret": np.zeros(cfg.num_envs), "ep_ret": np.zeros(cfg.num_envs),
            "ep_len": np.zeros(cfg.num_envs, np.int64)}

    def update(state: HostPPOState):
        if host["obs"] is None:
            host["obs"] = env.reset()
        key, k_roll, k_sgd = jax.random.split(state.key, 3)
        obs_rms, ret_rms = _NumpyStats(state.obs_stats), _NumpyStats(state.ret_stats)
        T, B = cfg.rollout_len, cfg.num_envs
        tr = {k: np.zeros((T, B) + s, np.float32) for k, s in
              (("obs", (env.obs_dim,)), ("final_obs", (env.obs_dim,)), ("action", (env.act_dim,)),
               ("log_prob", ()), ("value", ()), ("reward", ()))}
        tr["terminated"], tr["done"] = np.zeros((T, B), bool), np.zeros((T, B), bool)
        finished_ret, finished_len = [], []
        fwd = NumpyActorCritic(state.params, cfg.activation)
        rng = np.random.default_rng(np.asarray(jax.random.key_data(k_roll)).ravel())
        for t in range(T):
            obs = host["obs"]
            if cfg.normalize_obs:  # SB3's VecNormalize: the statistics move with every step
                obs_rms.update(obs)
            obs_n = obs_rms.normalize(obs) if cfg.normalize_obs else obs
            mean, value = fwd(obs_n)
            raw = mean + fwd.std * rng.standard_normal(mean.shape).astype(np.float32)
            logp = fwd.log_prob(raw, mean)
            nobs, r, term, trunc, final = env.step(np.tanh(raw))  # the head's tanh squash into [-1, 1]
            host["ep_ret"] += r
            host["ep_len"] += 1
            host["ret"] = host["ret"] * cfg.gamma + r
            if normalize_reward:
                ret_rms.update(host["ret"][:, None])
                r_used = np.clip(r / ret_rms.std[0], -clip_reward, clip_reward)
            else:
                r_used = r * cfg.reward_scale
            done = term | trunc
            tr["obs"][t], tr["action"][t] = obs_n, raw
            tr["final_obs"][t] = obs_rms.normalize(final) if cfg.normalize_obs else final
            tr["log_prob"][t], tr["value"][t], tr["reward"][t] = logp, value, r_used
            tr["terminated"][t], tr["done"][t] = term, done
            for i in np.flatnonzero(done):
                finished_ret.append(host["ep_ret"][i])
                finished_len.append(host["ep_len"][i])
            host["ret"][done], host["ep_ret"][done], host["ep_len"][done] = 0.0, 0.0, 0
            host["obs"] = nobs
        params, opt_state, metrics = learn(state, {k: jnp.asarray(v) for k, v in tr.items()}, k_sgd)
        metrics = {k: float(v) for k, v in metrics.items()}
        metrics.update(episodes=float(len(finished_ret)),
                       episode_return=float(np.mean(finished_ret)) if finished_ret else float("nan"),
                       episode_length=float(np.mean(finished_len)) if finished_len else float("nan"))
        metrics["last_return"] = metrics["episode_return"]
        new = state.replace(params=params, opt_state=opt_state, obs_stats=obs_rms.pytree(), ret_stats=ret_rms.pytree(),
                            key=key, iteration=state.iteration + 1)
        return new, metrics

    def save(s):
        save_train_state(checkpoint_path, s, algo="ppo-host", env_name=env.name, config=cfg,
                         extra={"iteration": int(s.iteration), "env_steps": int(s.iteration) * cfg.steps_per_iter,
                                "normalize_reward": normalize_reward, "clip_reward": clip_reward})

    def load():
        s, _ = load_train_state(checkpoint_path, lambda: init(jax.random.key(0)), algo="ppo-host",
                                env_name=env.name, config=cfg)
        return s

    state, history = train_resumable(
        update, lambda: init(jax.random.key(cfg.seed)), load, save,
        checkpoint_path=checkpoint_path, checkpoint_every=checkpoint_every, resume=resume, on_call=on_call,
        iteration=lambda s: int(s.iteration), num_iters=cfg.num_iters, iters_per_call=1,
        steps_per_iter=cfg.steps_per_iter, progress=progress, desc=f"ppo (host MuJoCo) {env.name}",
    )
    return trainer, state, history


def export_host_policy(trainer: HostTrainer, state: HostPPOState) -> tuple[NetworkPolicy, Params]:
    """The trained actor as the same ``VictimActor`` policy the on-device trainer exports, for the
    MJX env (``trainer.env.mjx_env``)."""
    cfg = trainer.config
    module = VictimActor(actor=trainer.networks.actor, normalize=cfg.normalize_obs)
    stats = state.obs_stats
    params = victim_variables(state.params["actor"], stats.mean if cfg.normalize_obs else None,
                              stats.std if cfg.normalize_obs else None)
    return NetworkPolicy(module, trainer.env.mjx_env.action_space), params



class NumpyActorCritic:
    """The actor's Gaussian mean and the critic's value in numpy, from the flax parameters of
    ``make_ppo_networks`` (Dense torso, ``head`` with ``Dense_0`` + ``log_std``; critic ``MLP_0``): a
    per-step host call without a device dispatch.  Equal to the flax apply up to float rounding
    (``tests/test_mujoco_host.py``)."""

    _ACT = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0),
            "silu": lambda x: x / (1.0 + np.exp(-x))}

    def __init__(self, params: Params, activation: str):
        to_np = lambda tree: jax.tree.map(np.asarray, tree)  # noqa: E731
        actor, critic = to_np(params["actor"]["params"]), to_np(params["critic"]["params"]["MLP_0"])
        self.act = self._ACT[activation]
        self.torso = [actor[f"Dense_{i}"] for i in range(len(actor) - 1)]
        self.head = actor["head"]["Dense_0"]
        self.log_std = actor["head"]["log_std"]
        self.std = np.exp(self.log_std)
        self.critic = [critic[f"Dense_{i}"] for i in range(len(critic))]

    def __call__(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(mean [B, act_dim], value [B])`` of normalised observations ``[B, obs_dim]``."""
        x = obs
        for layer in self.torso:
            x = self.act(x @ layer["kernel"] + layer["bias"])
        mean = x @ self.head["kernel"] + self.head["bias"]
        v = obs
        for layer in self.critic[:-1]:
            v = self.act(v @ layer["kernel"] + layer["bias"])
        value = (v @ self.critic[-1]["kernel"] + self.critic[-1]["bias"])[..., 0]
        return mean, value

    def log_prob(self, raw: np.ndarray, mean: np.ndarray) -> np.ndarray:
        """``DiagGaussian.log_prob`` of the raw (pre-tanh) sample."""
        z = (raw - mean) / self.std
        return np.sum(-0.5 * z**2 - self.log_std - 0.5 * np.log(2 * np.pi), axis=-1).astype(np.float32)


class _NumpyStats:
    """``RunningMeanStd`` on the host in float64 (per-step updates without a device round trip)."""

    def __init__(self, stats: RunningMeanStd):
        self.count = float(stats.count)
        self.mean = np.asarray(stats.mean, np.float64)
        self.var = np.asarray(stats.var, np.float64)

    def update(self, x: np.ndarray) -> None:
        x = np.reshape(x, (-1, self.mean.shape[-1])).astype(np.float64)
        n_b, mean_b, var_b = x.shape[0], x.mean(0), x.var(0)
        n = self.count + n_b
        delta = mean_b - self.mean
        m2 = self.var * self.count + var_b * n_b + delta**2 * self.count * n_b / n
        self.mean, self.var, self.count = self.mean + delta * n_b / n, m2 / n, n

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.var + STD_EPS)

    def normalize(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.mean) / self.std).astype(np.float32)

    def pytree(self) -> RunningMeanStd:
        return RunningMeanStd(count=jnp.asarray(self.count, jnp.float32), mean=jnp.asarray(self.mean, jnp.float32),
                              var=jnp.asarray(self.var, jnp.float32))


def host_evaluate(config: PPOConfig, mjx_env: MujocoEnv, state: HostPPOState, episodes: int = 10,
                  seed: int = 10_000) -> dict:
    """Deterministic episodes (the policy's mode) on fresh native-MuJoCo copies seeded ``seed``:
    a cheap check during training (the reported evaluation is in the MJX env).

    Returns:
      ``return_mean``, ``return_std``, ``fell`` (episodes that ended by the health check) and
      ``length_mean``.
    """
    cfg = config
    env = HostMujoco(mjx_env.name, episodes, seed=seed, max_steps=cfg.eval_steps, mjx_env=mjx_env)
    fwd = NumpyActorCritic(state.params, cfg.activation)
    stats = _NumpyStats(state.obs_stats)
    obs = env.reset()
    ret, length = np.zeros(episodes), np.zeros(episodes, np.int64)
    alive, fell = np.ones(episodes, bool), np.zeros(episodes, bool)
    while alive.any():
        mean, _ = fwd(stats.normalize(obs) if cfg.normalize_obs else obs)
        obs, r, term, trunc, _ = env.step(np.tanh(mean))
        ret += r * alive
        length += alive
        fell |= term & alive
        alive &= ~(term | trunc)
    return {"return_mean": float(ret.mean()), "return_std": float(ret.std()), "fell": int(fell.sum()),
            "length_mean": float(length.mean())}
