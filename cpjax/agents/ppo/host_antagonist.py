"""Training the antagonist on native MuJoCo (:class:`~cpjax.envs.mujoco_host_attack.HostAttackEnv`).

``cpjax.agents.ppo.host``'s recipe (host rollout with a numpy forward pass, SB3-style running
observation and return normalisation, GAE and the epochs in one jitted call) with the
antagonist's head (:func:`~cpjax.attacks.antagonist.env.antagonist_head`) and two changes that
only touch the learner, never the env:

* **masked log-probabilities**: the Bernoulli's part counts only where an attack was possible
  (``k < N``) and the target's only where the step was attacked; elsewhere those samples did not
  act, and their zero-mean gradient noise is left out (an unbiased estimator with less variance);
* **unnormalised budget features** (the victim's part of the observation is normalised as usual);
* **a critic that sees the time** (``time_critic``): ``[obs, t / max_steps]``.  The antagonist's
  return, ``-`` the victim's remaining reward, depends on the time left; the actor sees exactly
  ``AttackEnv``'s observation, so the exported :class:`Antagonist` runs in the MJX evaluator unchanged.

Budget-aware exploration: the initial attack probability ``init_attack_logit``, e.g.
:func:`spread_logit` (``N * rate`` expected attack requests per episode, spread over it rather than
spent in the first steps), and ``attack_prior``, a KL penalty that keeps the attack probability at
that rate wherever attacking has not earned more (without it, an early success raises the attack
probability everywhere, the budget moves to the first steps and stays there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.agents.common import load_train_state, save_train_state, train_resumable
from cpjax.agents.normalization import STD_EPS, RunningMeanStd, init_running_stats
from cpjax.agents.ppo.host import HostPPOState, _NumpyStats
from cpjax.agents.ppo.losses import gae, ppo_objective
from cpjax.agents.ppo.networks import PPONetworks, make_ppo_networks
from cpjax.agents.ppo.train import PPOConfig, make_optimizer, make_sgd
from cpjax.attacks.antagonist.env import antagonist_head
from cpjax.envs.mujoco_host_attack import HostAttackEnv, NumpyVictim
from cpjax.attacks.antagonist.scheduler import Antagonist, AntagonistParams
from cpjax.checkpoint import CheckpointError
from cpjax.envs.mujoco import MujocoEnv
from cpjax.types import Array, BoxSpace, Params

__all__ = ["HostAntagonistTrainer", "WarmStart", "spread_logit", "train_host_antagonist", "export_host_antagonist",
           "host_evaluate_antagonist"]

ALGO = "ppo-host-antagonist"


def spread_logit(budget: int, max_steps: int, rate: float = 1.0) -> float:
    """The attack logit whose probability ``p = rate * N / max_steps`` requests ``rate * N`` attacks
    per ``max_steps``-step episode on average (``rate * N >= max_steps`` gives p = 0.5 - like)."""
    p = min(0.5, rate * budget / max_steps)
    return float(math.log(p / (1.0 - p)))


class HostAntagonistTrainer(NamedTuple):
    config: PPOConfig
    env: HostAttackEnv
    networks: PPONetworks
    victim_space: BoxSpace
    time_critic: bool


@flax.struct.dataclass
class HostAntagonistBatch:
    """One (mini)batch; leaves share the leading ``[N]``."""

    obs: Array  # [N, obs_dim] normalised antagonist observations
    critic_obs: Array  # [N, obs_dim (+1)]
    action: tuple  # (attack [N] bool, raw target [N, act_dim])
    live: Array  # [N] bool: an attack was possible
    attacked: Array  # [N] bool
    log_prob: Array
    value: Array
    advantage: Array
    target: Array
    actor_on: Array  # [N] float: 1 where the actor learns, 0 during the critic's warm-up


def bernoulli_kl(logit: Array, prior_logit: float) -> Array:
    """``KL(Bernoulli(sigmoid(logit)) || Bernoulli(sigmoid(prior_logit)))``, elementwise."""
    p = jax.nn.sigmoid(logit)
    return (p * (jax.nn.log_sigmoid(logit) - jax.nn.log_sigmoid(prior_logit))
            + (1.0 - p) * (jax.nn.log_sigmoid(-logit) - jax.nn.log_sigmoid(-prior_logit)))


def masked_log_prob(dist, action: tuple, live: Array, attacked: Array) -> Array:
    """``[N]``: the Bernoulli's log-probability where ``live``, plus the target's where ``attacked``."""
    bern, target = dist.parts
    return jnp.where(live, bern.log_prob(action[0]), 0.0) + jnp.where(attacked, target.log_prob(action[1]), 0.0)


def _attack_bias(params: Params) -> Array:
    return params["actor"]["params"]["head"]["heads_0"]["Dense_0"]["bias"]


def _with_attack_bias(params: Params, bias: Array) -> Params:
    """``params`` with the attack logit's bias replaced (a shallow copy along the path)."""
    actor = params["actor"]["params"]
    head = {**actor["head"], "heads_0": {"Dense_0": {**actor["head"]["heads_0"]["Dense_0"], "bias": bias}}}
    return {**params, "actor": {**params["actor"], "params": {**actor, "head": head}}}


def _dense(layer) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(layer["kernel"], np.float32), np.asarray(layer["bias"], np.float32)


class _NumpyAntagonist:
    """The actor's attack logit and target mean, and the critic's value, in numpy."""

    def __init__(self, params: Params, activation: str):
        actor, critic = params["actor"]["params"], params["critic"]["params"]["MLP_0"]
        self.act = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0)}[activation]
        self.torso = [_dense(actor[f"Dense_{i}"]) for i in range(len(actor) - 1)]
        self.logit = _dense(actor["head"]["heads_0"]["Dense_0"])
        self.mean = _dense(actor["head"]["heads_1"]["Dense_0"])
        self.log_std = np.asarray(actor["head"]["heads_1"]["log_std"], np.float32)
        self.critic = [_dense(critic[f"Dense_{i}"]) for i in range(len(critic))]

    def __call__(self, obs: np.ndarray, critic_obs: np.ndarray):
        x = obs
        for w, b in self.torso:
            x = self.act(x @ w + b)
        v = critic_obs
        for w, b in self.critic[:-1]:
            v = self.act(v @ w + b)
        w, b = self.critic[-1]
        return (x @ self.logit[0] + self.logit[1])[:, 0], x @ self.mean[0] + self.mean[1], (v @ w + b)[:, 0]


def _pin_budget_stats(rms: _NumpyStats, k: int) -> None:
    """Leave the last ``k`` (budget) features unnormalised: mean 0, std 1.

    While attacks are rare, the budget features are almost constant, so a running normaliser
    would blow a spent budget up to ~ -1 / sqrt(var) (e.g. -30): inputs the networks have barely
    seen, whose values bias every attack's advantage.
    """
    if k:
        rms.mean[-k:], rms.var[-k:] = 0.0, 1.0 - STD_EPS


def _log_sigmoid(x: np.ndarray) -> np.ndarray:
    return -np.logaddexp(0.0, -x)


def train_host_antagonist(
    config: PPOConfig,
    task: str,
    victim_params: Params,
    victim_activation: str,
    budget: int,
    *,
    init_attack_logit: float = 0.0,
    time_critic: bool = True,
    freeze_attack_bias: bool = False,
    attack_prior: float = 0.0,
    budget_obs: bool = True,
    normalize_reward: bool = True,
    clip_reward: float = 10.0,
    progress: bool = True,
    checkpoint_path: str | Path | None = None,
    checkpoint_every: int = 0,
    resume: bool = False,
    on_call: Callable[[HostPPOState, dict], Any] | None = None,
    mjx_env: MujocoEnv | None = None,
    perturb: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    perturb_identity: dict | None = None,
    warm_start: WarmStart | None = None,
    critic_warmup: int = 0,
) -> tuple[HostAntagonistTrainer, HostPPOState, list[dict]]:
    """Train an antagonist for budget N on ``task``'s native-MuJoCo copy, force mode (``a'`` imposed)
    or with a perturbation in the loop (``perturb``).

    Args:
      config: PPO hyper-parameters (``num_envs`` host envs, ``rollout_len`` steps each per iteration;
        ``eval_steps`` is the episode length).
      task: ``hopper``, ``walker2d`` or ``halfcheetah``.
      victim_params, victim_activation: the victim's ``VictimActor`` variables and activation.
      budget: N.
      init_attack_logit: the Bernoulli head's initial logit (e.g. :func:`spread_logit`).
      time_critic: the critic also sees ``t / max_steps``.
      freeze_attack_bias: keep the attack logit's bias at ``init_attack_logit`` (only its state-dependent
        part learns), so that the base rate of attack requests stays spread over the episode.
      attack_prior: weight of ``KL(Bernoulli(p(s)) || Bernoulli(sigmoid(init_attack_logit)))`` at the
        steps where an attack was possible, added to the loss (a prior on the attack rate, as an
        entropy bonus is one on the action; the env and its reward are untouched).
      budget_obs: the antagonist observes its remaining budget.
      normalize_reward, clip_reward, progress, checkpoint_path, checkpoint_every, resume, on_call,
        mjx_env: as :func:`cpjax.agents.ppo.host.train_host`.
      perturb: :class:`HostAttackEnv`'s ``perturb`` (None: force mode); the learner still scores the
        antagonist's own ``a'``, the env makes the victim take what the perturbation reaches.
      perturb_identity: what defines ``perturb`` (e.g. ``{"kind": "pgd", "eps": 0.075, ...}``), recorded
        in the checkpoint; resuming with another refuses.
      warm_start: start the actor and the observation normaliser from a trained antagonist (a curriculum
        over budgets: an N = 3 antagonist that attacks once or twice is a start for N = 1); the critic
        and the optimiser start fresh.  Recorded in the checkpoint; resuming with another refuses.
      critic_warmup: the first iterations in which only the critic learns (the actor's gradient is
        stopped), so that a warm-started actor is not moved by a fresh critic's advantages.
    Returns:
      ``(trainer, state, history)``; history rows add ``attack_return`` (the antagonist's, ``-r``),
      ``victim_return``, ``fell`` (fraction of finished episodes ended by the health check),
      ``attacks_per_episode``, ``p_attack`` (the mean attack probability where attacks were possible) and
      ``p_over_half`` (the fraction of those where the deterministic antagonist would attack) and
      ``attack_time`` (the mean ``t / max_steps`` of the attacked steps; with ``time_critic``).
    """
    cfg = config
    env = HostAttackEnv(task, cfg.num_envs, NumpyVictim(victim_params, victim_activation), budget, seed=cfg.seed,
                        max_steps=cfg.eval_steps, mjx_env=mjx_env, budget_obs=budget_obs, perturb=perturb)
    if (perturb is None) != (perturb_identity is None):
        raise ValueError("train_host_antagonist: pass perturb and perturb_identity together")
    space = env.inner.mjx_env.action_space
    head = antagonist_head(space, cfg.init_log_std, init_attack_logit)
    nets = make_ppo_networks(space, cfg.actor_hidden, cfg.critic_hidden, cfg.activation, head=head)
    tx = make_optimizer(cfg)
    c_dim = env.obs_dim + (1 if time_critic else 0)

    def loss(params, b: HostAntagonistBatch):
        if freeze_attack_bias:
            params = _with_attack_bias(params, jax.lax.stop_gradient(_attack_bias(params)))
        on = b.actor_on[0] > 0
        params = {**params, "actor": jax.tree_util.tree_map(lambda x: jnp.where(on, x, jax.lax.stop_gradient(x)),
                                                             params["actor"])}
        dist = nets.actor.apply(params["actor"], b.obs)
        value = nets.critic.apply(params["critic"], b.critic_obs)
        total, metrics = ppo_objective(masked_log_prob(dist, b.action, b.live, b.attacked), value, dist.entropy(),
                                       b, cfg.clip, cfg.vf_coef, cfg.ent_coef, cfg.clip_value,
                                       cfg.normalize_advantage)
        kl = jnp.sum(jnp.where(b.live, bernoulli_kl(dist.parts[0].logit, init_attack_logit), 0.0)) / jnp.maximum(
            jnp.sum(b.live), 1)
        return total + attack_prior * kl, {**metrics, "attack_kl": kl}

    sgd = make_sgd(cfg, nets, tx, loss=loss)
    trainer = HostAntagonistTrainer(cfg, env, nets, space, time_critic)

    @jax.jit
    def init(key):
        k_actor, k_critic, k_state = jax.random.split(key, 3)
        params = {"actor": nets.actor.init(k_actor, jnp.zeros((env.obs_dim,))),
                  "critic": nets.critic.init(k_critic, jnp.zeros((c_dim,)))}
        obs_stats = init_running_stats(env.obs_dim)
        if warm_start is not None:
            params["actor"], obs_stats = warm_start.actor, warm_start.obs_stats
        return HostPPOState(params=params, opt_state=tx.init(params), obs_stats=obs_stats,
                            ret_stats=init_running_stats(1), key=k_state, iteration=jnp.zeros((), jnp.int32))

    if warm_start is not None:
        warm_start.check(jax.eval_shape(lambda: nets.actor.init(jax.random.key(0), jnp.zeros((env.obs_dim,)))),
                         env.obs_dim)

    @jax.jit
    def learn(state: HostPPOState, tr: dict, key):
        next_value = nets.critic.apply(state.params["critic"], tr["final_critic_obs"])
        adv, target = gae(tr["reward"], tr["value"], next_value, tr["terminated"], tr["done"], cfg.gamma,
                          cfg.gae_lambda)
        flat = lambda x: jnp.reshape(x, (cfg.steps_per_iter,) + x.shape[2:])  # noqa: E731
        batch = HostAntagonistBatch(
            obs=flat(tr["obs"]), critic_obs=flat(tr["critic_obs"]), action=(flat(tr["attack"]), flat(tr["raw"])),
            live=flat(tr["live"]), attacked=flat(tr["attacked"]), log_prob=flat(tr["log_prob"]),
            value=flat(tr["value"]), advantage=flat(adv), target=flat(target),
            actor_on=jnp.full((cfg.steps_per_iter,), state.iteration >= critic_warmup, jnp.float32))
        return sgd(state.params, state.opt_state, batch, key)

    host = {"obs": None, "ret": np.zeros(cfg.num_envs), "ep": np.zeros((cfg.num_envs, 3))}  # ep: -r, r, length

    def critic_obs(obs_n: np.ndarray, time: np.ndarray) -> np.ndarray:
        return np.concatenate([obs_n, time[:, None]], axis=-1) if time_critic else obs_n

    def update(state: HostPPOState):
        if host["obs"] is None:
            host["obs"] = env.reset()
        key, k_roll, k_sgd = jax.random.split(state.key, 3)
        obs_rms, ret_rms = _NumpyStats(state.obs_stats), _NumpyStats(state.ret_stats)
        T, B, A = cfg.rollout_len, cfg.num_envs, env.act_dim
        tr = {k: np.zeros((T, B) + s, np.float32) for k, s in
              (("obs", (env.obs_dim,)), ("critic_obs", (c_dim,)), ("final_critic_obs", (c_dim,)), ("raw", (A,)),
               ("log_prob", ()), ("value", ()), ("reward", ()))}
        for k in ("attack", "live", "attacked", "terminated", "done"):
            tr[k] = np.zeros((T, B), bool)
        finished, p_live, attack_t = [], [], []
        fwd = _NumpyAntagonist(state.params, cfg.activation)
        std = np.exp(fwd.log_std)
        rng = np.random.default_rng(np.asarray(jax.random.key_data(k_roll)).ravel())
        for t in range(T):
            obs = host["obs"]
            if cfg.normalize_obs:
                obs_rms.update(obs)
                _pin_budget_stats(obs_rms, env.obs_dim - env.victim_obs_dim)
            obs_n = obs_rms.normalize(obs) if cfg.normalize_obs else obs
            c_obs = critic_obs(obs_n, env.time_fraction())
            logit, mean, value = fwd(obs_n, c_obs)
            attack = rng.random(B) < 1.0 / (1.0 + np.exp(-logit))
            raw = mean + std * rng.standard_normal(mean.shape).astype(np.float32)
            nobs, r, term, trunc, final, info = env.step(attack, np.tanh(raw))  # the head's squash into [-1, 1]
            live, attacked = info["live"], info["attacked"]
            lp_attack = np.where(attack, _log_sigmoid(logit), _log_sigmoid(-logit))
            lp_target = np.sum(-0.5 * ((raw - mean) / std) ** 2 - fwd.log_std - 0.5 * np.log(2 * np.pi), axis=-1)
            p_live.extend((1.0 / (1.0 + np.exp(-logit)))[live].tolist())
            attack_t.extend(c_obs[attacked, -1].tolist() if time_critic else [])
            host["ep"] += np.stack([r, info["inner_reward"], np.ones(B)], axis=-1)
            host["ret"] = host["ret"] * cfg.gamma + r
            if normalize_reward:
                ret_rms.update(host["ret"][:, None])
                r_used = np.clip(r / ret_rms.std[0], -clip_reward, clip_reward)
            else:
                r_used = r * cfg.reward_scale
            done = term | trunc
            final_n = obs_rms.normalize(final) if cfg.normalize_obs else final
            tr["obs"][t], tr["critic_obs"][t], tr["final_critic_obs"][t] = obs_n, c_obs, critic_obs(final_n, info["final_time"])
            tr["raw"][t], tr["attack"][t], tr["live"][t], tr["attacked"][t] = raw, attack, live, attacked
            tr["log_prob"][t] = np.where(live, lp_attack, 0.0) + np.where(attacked, lp_target, 0.0)
            tr["value"][t], tr["reward"][t], tr["terminated"][t], tr["done"][t] = value, r_used, term, done
            for i in np.flatnonzero(done):
                finished.append((*host["ep"][i], float(term[i]), float(info["attack_num"][i])))
            host["ret"][done], host["ep"][done] = 0.0, 0.0
            host["obs"] = nobs
        params, opt_state, metrics = learn(state, {k: jnp.asarray(v) for k, v in tr.items()}, k_sgd)
        metrics = {k: float(v) for k, v in metrics.items()}
        f = np.asarray(finished) if finished else np.full((1, 5), np.nan)
        metrics.update(episodes=float(len(finished)), attack_return=float(np.mean(f[:, 0])),
                       victim_return=float(np.mean(f[:, 1])), episode_length=float(np.mean(f[:, 2])),
                       fell=float(np.mean(f[:, 3])), attacks_per_episode=float(np.mean(f[:, 4])),
                       p_attack=float(np.mean(p_live)) if p_live else float("nan"),
                       p_over_half=float(np.mean(np.asarray(p_live) > 0.5)) if p_live else float("nan"),
                       attack_time=float(np.mean(attack_t)) if attack_t else float("nan"))
        metrics["last_return"] = metrics["attack_return"]
        new = state.replace(params=params, opt_state=opt_state, obs_stats=obs_rms.pytree(), ret_stats=ret_rms.pytree(),
                            key=key, iteration=state.iteration + 1)
        return new, metrics

    extra = {"budget": int(budget), "init_attack_logit": float(init_attack_logit), "time_critic": bool(time_critic),
             "freeze_attack_bias": bool(freeze_attack_bias), "attack_prior": float(attack_prior),
             "budget_obs": bool(budget_obs), "normalize_reward": normalize_reward, "clip_reward": clip_reward}
    if perturb_identity is not None:  # force-mode checkpoints from before this key match
        extra["perturb"] = dict(perturb_identity)
    if warm_start is not None:  # likewise: cold-started checkpoints have no such key
        extra["warm_start"] = dict(warm_start.identity)
    if critic_warmup:
        extra["critic_warmup"] = int(critic_warmup)

    prior_history = [{"from_iteration": 0, "attack_prior": float(attack_prior)}]

    def save(s):
        save_train_state(checkpoint_path, s, algo=ALGO, env_name=env.name, config=cfg,
                         extra={**extra, "iteration": int(s.iteration), "env_steps": int(s.iteration) * cfg.steps_per_iter,
                                "attack_prior_history": prior_history})

    def load():
        s, manifest = load_train_state(checkpoint_path, lambda: init(jax.random.key(0)), algo=ALGO, env_name=env.name,
                                       config=cfg)
        for k, v in {"perturb": None, "warm_start": None, "critic_warmup": None, **extra}.items():  # attack_prior may change: a run can continue with a weaker prior
            if k != "attack_prior" and manifest.get(k) != v:
                raise CheckpointError(f"checkpoint {checkpoint_path} was trained with {k}={manifest.get(k)!r}, this run has {v!r}")
        old = manifest.get("attack_prior_history") or [{"from_iteration": 0, "attack_prior": manifest.get("attack_prior")}]
        prior_history[:] = old + ([{"from_iteration": int(s.iteration), "attack_prior": float(attack_prior)}]
                                  if old[-1]["attack_prior"] != attack_prior else [])
        return s

    state, history = train_resumable(
        update, lambda: init(jax.random.key(cfg.seed)), load, save,
        checkpoint_path=checkpoint_path, checkpoint_every=checkpoint_every, resume=resume, on_call=on_call,
        iteration=lambda s: int(s.iteration), num_iters=cfg.num_iters, iters_per_call=1,
        steps_per_iter=cfg.steps_per_iter, progress=progress, desc=f"antagonist (host MuJoCo) {task} N={budget}",
    )
    return trainer, state, history


@dataclass(frozen=True)
class WarmStart:
    """A trained antagonist's actor and observation statistics, to start another budget's training from.

    ``identity`` (its path, digest, budget and env steps) goes into the new run's manifest.
    """

    actor: Params
    obs_stats: RunningMeanStd
    identity: dict

    @classmethod
    def from_antagonist(cls, params: AntagonistParams, identity: dict, count: float) -> "WarmStart":
        """From a saved antagonist's parameters; ``count`` is the weight its normaliser statistics keep
        (the env steps they were gathered over)."""
        std = np.asarray(params.obs_std, np.float64)
        var = np.maximum(std**2 - STD_EPS, 0.0)
        stats = RunningMeanStd(count=jnp.float32(max(count, 1.0)), mean=jnp.asarray(params.obs_mean, jnp.float32),
                               var=jnp.asarray(var, jnp.float32))
        return cls(jax.tree_util.tree_map(jnp.asarray, params.actor), stats, dict(identity))

    def check(self, template: Params, obs_dim: int) -> None:
        """Refuse a start whose actor does not fit this run's (another architecture or observation)."""
        shapes = lambda t: jax.tree_util.tree_map(lambda x: tuple(x.shape), t)  # noqa: E731
        if self.obs_stats.mean.shape != (obs_dim,) or shapes(self.actor) != shapes(template):
            raise ValueError(f"warm start {self.identity.get('path')}: its actor does not fit this run's (observation "
                             f"{self.obs_stats.mean.shape[0]} vs {obs_dim}, or another network); it must come from "
                             f"the same task and the same actor_hidden / budget_obs settings")


def export_host_antagonist(trainer: HostAntagonistTrainer, state: HostPPOState) -> tuple[Antagonist, AntagonistParams]:
    """The trained actor as the :class:`Antagonist` (and its parameters) that the MJX evaluator runs,
    the same as ``export_antagonist`` of an on-device run."""
    cfg, env = trainer.config, trainer.env
    ant = Antagonist(trainer.networks.actor, trainer.victim_space, env.victim_obs_dim, env.budget_obs)
    stats = state.obs_stats
    params = AntagonistParams(
        actor=jax.tree_util.tree_map(jnp.asarray, state.params["actor"]),
        obs_mean=jnp.asarray(stats.mean) if cfg.normalize_obs else jnp.zeros((env.obs_dim,)),
        obs_std=jnp.asarray(stats.std) if cfg.normalize_obs else jnp.ones((env.obs_dim,)),
        budget=jnp.asarray(env.budget, jnp.int32),
    )
    return ant, params


def host_evaluate_antagonist(trainer: HostAntagonistTrainer, state: HostPPOState, episodes: int = 10,
                             seed: int = 10_000) -> dict:
    """Deterministic attacked episodes (attack iff ``p > 0.5``, ``a'`` the target's mode) on fresh host
    copies seeded ``seed``: a cheap check during training (the reported evaluation is the MJX one).

    Returns:
      ``return_mean``, ``return_std`` (the victim's), ``fell``, ``attacks_mean``, ``length_mean``.
    """
    cfg, tenv = trainer.config, trainer.env
    env = HostAttackEnv(tenv.inner.name, episodes, tenv.victim, tenv.budget, seed=seed, max_steps=tenv.max_steps,
                        mjx_env=tenv.inner.mjx_env, budget_obs=tenv.budget_obs, perturb=tenv.perturb)
    fwd = _NumpyAntagonist(state.params, cfg.activation)
    stats = _NumpyStats(state.obs_stats)
    obs = env.reset()
    ret, length, attacks = np.zeros(episodes), np.zeros(episodes), np.zeros(episodes)
    alive, fell = np.ones(episodes, bool), np.zeros(episodes, bool)
    while alive.any():
        obs_n = stats.normalize(obs) if cfg.normalize_obs else obs
        logit, mean, _ = fwd(obs_n, np.concatenate([obs_n, env.time_fraction()[:, None]], -1)
                             if trainer.time_critic else obs_n)
        obs, r, term, trunc, _, info = env.step(logit > 0, np.tanh(mean))
        ret += info["inner_reward"] * alive
        attacks += info["attacked"] * alive
        length += alive
        fell |= term & alive
        alive &= ~(term | trunc)
    return {"return_mean": float(ret.mean()), "return_std": float(ret.std()), "fell": int(fell.sum()),
            "attacks_mean": float(attacks.mean()), "length_mean": float(length.mean())}
