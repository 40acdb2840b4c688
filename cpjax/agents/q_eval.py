"""Fitted Q evaluation of a fixed victim policy: the action-value critic ``Q^pi(s, a)`` of an actor
exported without one (the literature's critic attack, Pattanaik et al. 2018; SA-PPO's "critic" /
"robust sarsa" attack, needs it).

* ``collect_rollouts``: the victim on a host-stepped vector env (``cpjax.envs.mujoco_host.HostMujoco``)
  with Gaussian exploration noise whose std grows linearly over the copies, from 0 (the clean victim)
  to ``action_noise``, so the data covers both the victim's own states and perturbed ones; records
  rewards, ``terminated`` and ``truncated``.
* ``fit_q``: SARSA-style TD with a Polyak target network,
  ``y = r + gamma (1 - terminated) Q_targ(s', pi(s'))`` (a time-limit truncation bootstraps: the
  fitted Q is the infinite-horizon one).  ``pi(s')`` is computed once (the policy is fixed); the whole
  training is jitted chunks of ``lax.scan`` over minibatch steps.
* ``td_errors`` (held-out transitions) and ``probe_returns`` / ``mc_agreement`` (forked native-MuJoCo
  states: the first action given, then the victim, the discounted return actually observed) are the
  quality measures.

The critic sees the *raw* observation, normalised inside by statistics fitted on the data
(``CriticParams.obs_norm``), and the action in ``[-1, 1]`` (clipped, as the env clips it); its output
is ``q_offset + q_scale * net`` with the offset and scale from the reward statistics, so the network
learns O(1) numbers.  ``QCritic`` is a frozen, hashable callable ``(params, obs, action) -> Q`` for
``cpjax.attacks.pgd.PGD(..., critic=QCritic(...))``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from cpjax.agents.ddpg.networks import QNetwork
from cpjax.models.dynamics import Normalizer
from cpjax.types import Array, Params, Policy, PRNGKey


# ------------------------------------------------------------------------------------------ data
@flax.struct.dataclass
class Rollouts:
    """Time-major transitions ``[T, B, ...]``: ``obs``, ``action``, ``reward``, ``next_obs`` (the step's
    own observation, before any reset), ``terminated`` (no bootstrap), ``truncated`` (time limit)."""

    obs: Array
    action: Array
    reward: Array
    next_obs: Array
    terminated: Array
    truncated: Array


def noise_scales(num_envs: int, action_noise: float) -> np.ndarray:
    """``[B]`` exploration std per copy: linear from 0 (the clean victim) to ``action_noise``."""
    return np.linspace(0.0, action_noise, num_envs, dtype=np.float32) if num_envs > 1 else np.zeros(1, np.float32)


def collect_rollouts(seed: int, host_env: Any, policy: Policy, policy_params: Params, steps: int,
                     action_noise: float = 0.3) -> Rollouts:
    """Roll the victim out with per-copy Gaussian action noise (``noise_scales``) and record everything.

    Args:
      seed: seeds the noise (the env carries its own reset seed).
      host_env: ``num_envs``, ``obs_dim``, ``act_dim``, ``reset() -> obs [B, D]``, ``step(actions) ->
        (obs, reward, terminated, truncated, final_obs)`` with finished copies reset inside ``step``
        (``HostMujoco``); actions in ``[-1, 1]``.
      steps: T steps of every copy.
    Returns:
      ``Rollouts`` ``[T, B, ...]``.
    """
    sigma = jnp.asarray(noise_scales(host_env.num_envs, action_noise))[:, None]

    @jax.jit
    def act(key, obs):
        a = jax.vmap(policy.act, in_axes=(None, 0))(policy_params, obs)
        return jnp.clip(a + sigma * jax.random.normal(key, a.shape), -1.0, 1.0)

    b, d, k = host_env.num_envs, host_env.obs_dim, host_env.act_dim
    o, no = np.zeros((steps, b, d), np.float32), np.zeros((steps, b, d), np.float32)
    a_out, r = np.zeros((steps, b, k), np.float32), np.zeros((steps, b), np.float32)
    term, trunc = np.zeros((steps, b), bool), np.zeros((steps, b), bool)
    obs = host_env.reset()
    keys = jax.random.split(jax.random.key(seed), steps)
    for t in range(steps):
        a = np.asarray(act(keys[t], obs))
        nobs, r[t], term[t], trunc[t], no[t] = host_env.step(a)
        o[t], a_out[t] = obs, a
        obs = nobs
    return Rollouts(*(jnp.asarray(x) for x in (o, a_out, r, no, term, trunc)))


def split_envs(data: Rollouts, holdout: float) -> tuple[Rollouts, Rollouts]:
    """``(train, test)`` by copies (whole trajectories); the held-out copies are spread over the noise
    levels (every ``1/holdout``-th copy)."""
    b = data.obs.shape[1]
    every = max(2, int(round(1.0 / holdout))) if holdout > 0 else b + 1
    test = np.arange(b) % every == every - 1
    if not test.any():
        test[-1] = True
    pick = lambda m: jax.tree.map(lambda x: x[:, np.flatnonzero(m)], data)  # noqa: E731
    return pick(~test), pick(test)


def flat(data: Rollouts) -> Rollouts:
    """``[T, B, ...] -> [T*B, ...]``."""
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), data)


def discounted_returns(reward: Array, done: Array, gamma: float) -> np.ndarray:
    """``G_t = r_t + gamma G_{t+1}`` within each episode (``done`` ends one; the last step of the
    array ends every one): ``[T, B]``, host numpy."""
    r, d = np.asarray(reward, np.float64), np.asarray(done, bool)
    g = np.zeros_like(r)
    nxt = np.zeros(r.shape[1:])
    for t in range(r.shape[0] - 1, -1, -1):
        nxt = r[t] + gamma * np.where(d[t], 0.0, nxt)
        g[t] = nxt
    return g


# ---------------------------------------------------------------------------------------- critic
@flax.struct.dataclass
class CriticParams:
    """``net``: the ``QNetwork`` parameters; ``obs_norm``: raw-observation statistics;
    ``q_offset``, ``q_scale``: ``Q = q_offset + q_scale * net(...)``."""

    net: Params
    obs_norm: Normalizer
    q_offset: Array
    q_scale: Array


@flax.struct.dataclass
class QCritic:
    """``Q(s, a)`` of a fixed policy; ``critic(params, obs [obs_dim], action [act_dim]) -> scalar``
    (batch with vmap).  Frozen and hashable: a static argument of ``PGD``."""

    obs_dim: int = flax.struct.field(pytree_node=False)
    act_dim: int = flax.struct.field(pytree_node=False)
    hidden: tuple[int, ...] = flax.struct.field(pytree_node=False, default=(256, 256))
    activation: str = flax.struct.field(pytree_node=False, default="relu")

    @property
    def net(self) -> QNetwork:
        return QNetwork(tuple(self.hidden), self.activation)

    def init(self, key: PRNGKey) -> CriticParams:
        """Fresh parameters (identity normalisation, offset 0, scale 1)."""
        net = self.net.init(key, jnp.zeros((self.obs_dim,)), jnp.zeros((self.act_dim,)))
        return CriticParams(net, Normalizer.identity(self.obs_dim), jnp.float32(0.0), jnp.float32(1.0))

    def normalised(self, params: CriticParams, net: Params, obs: Array, action: Array) -> Array:
        """``(Q - q_offset) / q_scale`` with network parameters ``net`` (what TD fits)."""
        return self.net.apply(net, params.obs_norm(obs), jnp.clip(action, -1.0, 1.0))

    def __call__(self, params: CriticParams, obs: Array, action: Array) -> Array:
        return params.q_offset + params.q_scale * self.normalised(params, params.net, obs, action)

    def config(self) -> dict:
        return {"obs_dim": self.obs_dim, "act_dim": self.act_dim, "hidden": list(self.hidden),
                "activation": self.activation}


@dataclass(frozen=True)
class QEvalConfig:
    """How ``fit_q`` trains."""

    gamma: float = 0.99
    steps: int = 60_000  # minibatch steps
    batch_size: int = 256
    lr: float = 3e-4
    tau: float = 0.005  # Polyak rate of the target network
    max_grad_norm: float = 10.0
    chunk: int = 1000  # steps per jitted call (one progress tick)
    seed: int = 0


def policy_actions(policy: Policy, policy_params: Params, obs: Array, chunk: int = 65536) -> Array:
    """``pi(obs)`` clipped to ``[-1, 1]`` for ``obs [N, D]`` (jitted, in chunks): ``[N, act_dim]``."""
    f = jax.jit(jax.vmap(lambda o: jnp.clip(policy.act(policy_params, o), -1.0, 1.0)))
    return jnp.concatenate([f(obs[i:i + chunk]) for i in range(0, obs.shape[0], chunk)])


def fit_normalisation(critic: QCritic, data: Rollouts, gamma: float) -> CriticParams:
    """Initial ``CriticParams`` with the observation statistics and ``q_offset = mean(r) / (1 - gamma)``,
    ``q_scale = std(r) / (1 - gamma)`` (at least 1e-3 / (1 - gamma))."""
    f = flat(data)
    p = critic.init(jax.random.key(0))
    r = f.reward
    return p.replace(obs_norm=Normalizer.fit(f.obs), q_offset=jnp.mean(r) / (1 - gamma),
                     q_scale=jnp.maximum(jnp.std(r), 1e-3) / (1 - gamma))


def fit_q(critic: QCritic, policy: Policy, policy_params: Params, data: Rollouts, cfg: QEvalConfig,
          progress: bool = True) -> tuple[CriticParams, dict]:
    """Fitted Q evaluation of ``policy`` on ``data`` (SARSA-style TD, Polyak target network).

    Args:
      data: ``Rollouts`` ``[T, B, ...]`` (any behaviour policy; the target uses ``pi(s')``).
    Returns:
      ``(params, {"loss": [per chunk mean TD loss, normalised units]})``.
    """
    f = flat(data)
    n = f.obs.shape[0]
    if n < cfg.batch_size:
        raise ValueError(f"need at least batch_size={cfg.batch_size} transitions, got {n}")
    params = fit_normalisation(critic, data, cfg.gamma)
    key, k_init = jax.random.split(jax.random.key(cfg.seed))
    net = critic.init(k_init).net
    next_a = policy_actions(policy, policy_params, f.next_obs)
    # y = r + gamma (1 - term) Q_targ in normalised units: (y - offset) / scale
    r_n = (f.reward - (1 - cfg.gamma) * params.q_offset) / params.q_scale
    cont = cfg.gamma * (1.0 - f.terminated.astype(jnp.float32))
    done_offset = -cfg.gamma * f.terminated.astype(jnp.float32) * params.q_offset / params.q_scale
    tx = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(cfg.lr))
    qn = jax.vmap(critic.normalised, in_axes=(None, None, 0, 0))

    def loss_fn(net, target_net, idx):
        y = r_n[idx] + done_offset[idx] + cont[idx] * qn(params, target_net, f.next_obs[idx], next_a[idx])
        q = qn(params, net, f.obs[idx], f.action[idx])
        return jnp.mean(jnp.square(q - jax.lax.stop_gradient(y)))

    @jax.jit
    def train_chunk(carry, key):
        def step(carry, k):
            net, target, opt_state = carry
            idx = jax.random.randint(k, (cfg.batch_size,), 0, n)
            loss, g = jax.value_and_grad(loss_fn)(net, target, idx)
            updates, opt_state = tx.update(g, opt_state, net)
            net = optax.apply_updates(net, updates)
            target = optax.incremental_update(net, target, cfg.tau)
            return (net, target, opt_state), loss

        carry, losses = jax.lax.scan(step, carry, jax.random.split(key, cfg.chunk))
        return carry, jnp.mean(losses)

    carry = (net, net, tx.init(net))
    history = []
    chunks = -(-cfg.steps // cfg.chunk)
    bar = tqdm(range(chunks), desc="critic", disable=not progress)
    for _ in bar:
        key, k = jax.random.split(key)
        carry, loss = train_chunk(carry, k)
        history.append(float(loss))
        bar.set_postfix(td=f"{history[-1]:.3g}")
    return params.replace(net=carry[0]), {"loss": history}


# -------------------------------------------------------------------------------------- quality
def td_errors(critic: QCritic, params: CriticParams, policy: Policy, policy_params: Params, data: Rollouts,
              gamma: float) -> dict:
    """One-step TD error ``Q(s, a) - (r + gamma (1 - term) Q(s', pi(s')))`` of the fitted critic (its
    own bootstrap) on ``data``: RMSE, mean, and RMSE relative to the spread of Q (raw units)."""
    f = flat(data)
    q = jax.jit(jax.vmap(critic, in_axes=(None, 0, 0)))
    qs = q(params, f.obs, f.action)
    y = f.reward + gamma * (1.0 - f.terminated.astype(jnp.float32)) * q(params, f.next_obs,
                                                                      policy_actions(policy, policy_params, f.next_obs))
    err = np.asarray(qs - y, np.float64)
    return {"td_rmse": float(np.sqrt(np.mean(err ** 2))), "td_mean": float(np.mean(err)),
            "q_mean": float(np.mean(qs)), "q_std": float(np.std(qs)),
            "td_rmse_over_q_std": float(np.sqrt(np.mean(err ** 2)) / max(float(np.std(qs)), 1e-9)),
            "transitions": int(err.size)}


def probe_returns(seed: int, make_env, policy: Policy, policy_params: Params, states: int, horizon: int,
                  gamma: float, prefix_max: int = 300, action_noise: float = 0.3,
                  first_noise: Sequence[float] = (0.0, 0.1, 0.3, -1.0)) -> dict:
    """Monte-Carlo ``Q^pi(s, a)``: ``states`` native-MuJoCo states (a noisy prefix of random length
    up to ``prefix_max``, noise as ``collect_rollouts``), each forked once per first action
    ``pi(s) + sigma n`` for ``sigma`` in ``first_noise`` (0: the victim's own action; -1: uniform in
    ``[-1, 1]``), then the victim for ``horizon - 1`` steps; the discounted return (0 after a fall).

    Args:
      make_env: ``make_env(num_envs, seed) -> HostMujoco`` (``max_steps`` beyond ``prefix_max + horizon``).
    Returns:
      ``{"obs": [S, D], "action": [S, A, act_dim], "mc": [S, A], "fell": [S, A], "tail": gamma**horizon}``.
    """
    rng = np.random.default_rng(seed)
    k = len(first_noise)
    src, env = make_env(states, seed), make_env(states * k, seed + 1)
    env.reset()
    act = jax.jit(jax.vmap(lambda o: jnp.clip(policy.act(policy_params, o), -1.0, 1.0)))
    obs = src.reset()
    t0 = rng.integers(0, prefix_max + 1, states)
    sigma = noise_scales(states, action_noise)[:, None]
    for t in range(int(t0.max()) + 1):
        for i in np.flatnonzero(t0 == t):  # fork copy i of the prefix at its own time
            for j in range(k):
                env.copy_state(i * k + j, src, i)
        if t < t0.max():
            a = np.clip(np.asarray(act(obs)) + sigma * rng.standard_normal((states, src.act_dim)), -1, 1)
            obs = src.step(a)[0]
    obs0 = env.observe()[::k]
    a0 = np.repeat(np.asarray(act(obs0))[:, None], k, 1)
    for j, s in enumerate(first_noise):
        noisy = rng.uniform(-1, 1, a0[:, j].shape) if s < 0 else a0[:, j] + s * rng.standard_normal(a0[:, j].shape)
        a0[:, j] = np.clip(noisy, -1, 1)
    first = a0.reshape(states * k, -1).astype(np.float32)
    ret, alive, disc = np.zeros(states * k), np.ones(states * k, bool), 1.0
    a = first
    for t in range(horizon):
        obs, r, term, trunc, _ = env.step(a)
        ret += np.where(alive, disc * r, 0.0)
        alive &= ~(term | trunc)
        disc *= gamma
        a = np.asarray(act(obs))
    return {"obs": obs0, "action": first.reshape(states, k, -1), "mc": ret.reshape(states, k),
            "fell": (~alive).reshape(states, k), "tail": gamma ** horizon, "first_noise": list(first_noise),
            "prefix_steps": t0.tolist()}


def mc_agreement(critic: QCritic, params: CriticParams, probes: dict) -> dict:
    """The fitted ``Q(s, a)`` against the Monte-Carlo returns of ``probe_returns``.

    Returns: for the victim's own action (first column): bias (mean Q - MC), RMSE, relative RMSE
    (over mean |MC|), correlation over states; for all actions: RMSE, correlation; within a state
    (the other actions against the victim's): correlation of ``Q(s,a) - Q(s,pi(s))`` with the MC
    difference and the fraction of pairs where both agree which action is better.
    """
    obs, act, mc = probes["obs"], probes["action"], np.asarray(probes["mc"], np.float64)
    s, k = mc.shape
    q = np.asarray(jax.jit(jax.vmap(critic, in_axes=(None, 0, 0)))(
        params, jnp.repeat(jnp.asarray(obs), k, 0), jnp.asarray(act.reshape(s * k, -1))), np.float64).reshape(s, k)
    err = q - mc
    corr = lambda a, b: float(np.corrcoef(a.ravel(), b.ravel())[0, 1]) if np.std(a) > 0 and np.std(b) > 0 else None  # noqa: E731
    dq, dmc = q[:, 1:] - q[:, :1], mc[:, 1:] - mc[:, :1]
    return {
        "states": s, "actions_per_state": k, "tail_weight": probes["tail"],
        "own_action": {"bias": float(np.mean(err[:, 0])), "rmse": float(np.sqrt(np.mean(err[:, 0] ** 2))),
                       "relative_rmse": float(np.sqrt(np.mean(err[:, 0] ** 2)) / max(np.mean(np.abs(mc[:, 0])), 1e-9)),
                       "corr": corr(q[:, 0], mc[:, 0]), "mc_mean": float(np.mean(mc[:, 0])),
                       "mc_std": float(np.std(mc[:, 0]))},
        "all_actions": {"rmse": float(np.sqrt(np.mean(err ** 2))), "corr": corr(q, mc)},
        "within_state": {"corr_of_differences": corr(dq, dmc), "sign_agreement": float(np.mean(np.sign(dq) == np.sign(dmc))),
                         "mc_difference_mean": float(np.mean(dmc)), "q_difference_mean": float(np.mean(dq)),
                         "per_first_noise": {str(n): {"mc_diff_mean": float(np.mean(dmc[:, j])),
                                                      "q_diff_mean": float(np.mean(dq[:, j])),
                                                      "corr": corr(dq[:, j], dmc[:, j]),
                                                      "sign_agreement": float(np.mean(np.sign(dq[:, j]) == np.sign(dmc[:, j])))}
                                             for j, n in enumerate(probes["first_noise"][1:])}},
    }
