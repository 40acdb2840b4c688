"""Training the prediction model on (s, a, s') transitions from the victim's experience.

``collect_transitions`` runs the victim (with exploration: uniformly random actions with probability
``random_prob``, so the data covers the actions an attacker forces) in ``num_envs`` vmapped
environments for ``steps`` steps, all inside one ``lax.scan``.  ``train_model`` fits the MLP with the
1-step MSE on normalised targets; each epoch is one jitted scan over minibatches.
``evaluate_model`` reports the 1-step and the M-step (open-loop, through the real actions) errors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from cpjax.models.dynamics import LearnedModel, ModelParams, Normalizer, encode_action
from cpjax.types import Array, Env, Params, Policy, PyTree


@flax.struct.dataclass
class Transitions:
    """A batch of trajectories, time-major: ``obs [T, B, D]``, ``action [T, B, ...]``, ``next_obs``,
    ``done [T, B]`` (``next_obs`` is the terminal observation when done; the env then resets)."""

    obs: Array
    action: Array
    next_obs: Array
    done: Array


def collect_transitions(
    key: jax.Array,
    env: Env,
    env_params: PyTree,
    policy: Policy,
    policy_params: Params,
    num_envs: int,
    steps: int,
    random_prob: float = 0.2,
    action_noise: float = 0.1,
) -> Transitions:
    """Roll the victim out with exploration and record transitions (one jitted scan).

    Args:
      num_envs: B parallel environments.
      steps: T steps for each.
      random_prob: probability of replacing the victim's action by a uniformly random one.
      action_noise: std of Gaussian noise added to continuous actions (clipped to the box).
    Returns:
      ``Transitions`` with leading axes ``[T, B]``.
    """
    space = env.action_space

    def act(key, obs):
        k1, k2, k3 = jax.random.split(key, 3)
        a = policy.act(policy_params, obs)
        if not space.discrete:
            a = space.clip(a + action_noise * jax.random.normal(k1, a.shape))
        return jnp.where(jax.random.uniform(k2) < random_prob, space.sample(k3), a)

    def one_step(carry, key):
        obs, state = carry
        k_act, k_step, k_reset = jax.random.split(key, 3)
        a = act(k_act, obs)
        next_obs, next_state, _, done, _ = env.step(k_step, state, a, env_params)
        r_obs, r_state = env.reset(k_reset, env_params)
        new_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), r_state, next_state)
        new_obs = jnp.where(done, r_obs, next_obs)
        return (new_obs, new_state), (obs, a, next_obs, done)

    @jax.jit
    def run(key):
        k0, k1 = jax.random.split(key)
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k0, num_envs), env_params)
        keys = jax.random.split(k1, steps * num_envs).reshape(steps, num_envs)

        def scan_step(carry, keys_t):
            return jax.vmap(one_step)(carry, keys_t)

        _, (o, a, no, d) = jax.lax.scan(scan_step, (obs, state), keys)
        return Transitions(obs=o, action=a, next_obs=no, done=d)

    return run(key)


def collect_host_transitions(
    seed: int,
    host_env: Any,
    policy: Policy,
    policy_params: Params,
    steps: int,
    random_prob: float = 0.2,
    action_noise: float = 0.1,
) -> Transitions:
    """:func:`collect_transitions` on a host-stepped vector env (e.g.
    :class:`cpjax.envs.mujoco_host.HostMujoco`, the same physics as the MJX task on native MuJoCo,
    ~50x faster on a CPU): the same exploration rule, one jitted policy call per step for all
    ``host_env.num_envs`` copies.

    Args:
      seed: seeds the exploration (the env carries its own reset seed).
      host_env: ``reset() -> obs [B, D]``, ``step(actions) -> (obs, reward, terminated, truncated,
        final_obs)`` with finished copies reset inside ``step``.
    Returns:
      ``Transitions`` with leading axes ``[T, B]``; ``next_obs`` is the step's own observation
      (before any reset), ``done`` terminated or truncated.
    """
    act_dim = host_env.act_dim  # the MuJoCo tasks' action box is [-1, 1]

    @jax.jit
    def act(key, obs):
        a = jax.vmap(policy.act, in_axes=(None, 0))(policy_params, obs)
        k1, k2, k3 = jax.random.split(key, 3)
        a = jnp.clip(a + action_noise * jax.random.normal(k1, a.shape), -1.0, 1.0)
        rand = jax.random.uniform(k3, a.shape, minval=-1.0, maxval=1.0)
        return jnp.where(jax.random.uniform(k2, a.shape[:1] + (1,)) < random_prob, rand, a)

    b = host_env.num_envs
    o = np.zeros((steps, b, host_env.obs_dim), np.float32)
    a_out = np.zeros((steps, b, act_dim), np.float32)
    no = np.zeros_like(o)
    d = np.zeros((steps, b), bool)
    obs = host_env.reset()
    keys = jax.random.split(jax.random.key(seed), steps)
    for t in range(steps):
        a = np.asarray(act(keys[t], obs))
        nobs, _, term, trunc, final = host_env.step(a)
        o[t], a_out[t], no[t], d[t] = obs, a, final, term | trunc
        obs = nobs
    return Transitions(obs=jnp.asarray(o), action=jnp.asarray(a_out), next_obs=jnp.asarray(no), done=jnp.asarray(d))


@dataclass(frozen=True)
class ModelTrainConfig:
    """How the prediction model is trained."""

    epochs: int = 30
    batch_size: int = 512
    lr: float = 1e-3
    weight_decay: float = 1e-5
    holdout: float = 0.2  # fraction of trajectories (envs) held out for evaluation
    seed: int = 0
    min_std: float = 1e-3  # floor of the normalisers' per-feature std (the RAM model: 1, one byte)


def flatten(tr: Transitions) -> tuple[Array, Array, Array]:
    """``[T, B, ...] -> [T*B, ...]`` arrays of (obs, action, next_obs)."""
    f = lambda x: x.reshape((-1,) + x.shape[2:])
    return f(tr.obs), f(tr.action), f(tr.next_obs)


def split_holdout(tr: Transitions, holdout: float) -> tuple[Transitions, Transitions]:
    """Split by environment (whole trajectories), so held-out data is really unseen."""
    b = tr.obs.shape[1]
    n_test = max(1, int(round(b * holdout)))
    train = jax.tree.map(lambda x: x[:, : b - n_test], tr)
    test = jax.tree.map(lambda x: x[:, b - n_test :], tr)
    return train, test


def fit_normalizers(model: LearnedModel, obs: Array, action: Array, next_obs: Array,
                    min_std: float = 1e-3) -> tuple[Normalizer, Normalizer]:
    enc = jax.vmap(lambda a: encode_action(model.action_space, a))(action)
    in_norm = Normalizer.fit(jnp.concatenate([obs, enc], -1), min_std)
    # an action's one-hot feature keeps its own spread (the floor is for the state's features)
    in_norm = in_norm.replace(std=in_norm.std.at[obs.shape[-1]:].set(jnp.maximum(jnp.std(enc, 0), 1e-3)))
    return in_norm, Normalizer.fit(next_obs - obs, min_std)


def train_model(
    model: LearnedModel, data: Transitions, cfg: ModelTrainConfig, progress: bool = True
) -> tuple[ModelParams, dict]:
    """Fit the prediction model with the 1-step MSE (normalised targets).

    Args:
      data: training transitions ``[T, B, ...]`` (done transitions are kept: ``next_obs`` is real).
    Returns:
      ``(params, history)`` where history holds the per-epoch training loss.
    """
    obs, action, next_obs = flatten(data)
    n = obs.shape[0]
    if n < cfg.batch_size:
        raise ValueError(f"need at least batch_size={cfg.batch_size} transitions, got {n}")
    key = jax.random.key(cfg.seed)
    k_init, key = jax.random.split(key)
    params = model.init_params(k_init)
    in_norm, out_norm = fit_normalizers(model, obs, action, next_obs, cfg.min_std)
    params = params.replace(in_norm=in_norm, out_norm=out_norm)
    tx = optax.adamw(cfg.lr, weight_decay=cfg.weight_decay)
    opt_state = tx.init(params.net)
    n_batches = n // cfg.batch_size

    def loss_fn(net, o, a, no):
        p = params.replace(net=net)
        pred = jax.vmap(model.predict_normalized, in_axes=(None, 0, 0))(p, o, a)
        target = out_norm(no - o)
        return jnp.mean((pred - target) ** 2)

    @jax.jit
    def epoch(net, opt_state, key, lr_scale):
        perm = jax.random.permutation(key, n)[: n_batches * cfg.batch_size].reshape(n_batches, -1)

        def step(carry, idx):
            net, opt_state = carry
            loss, g = jax.value_and_grad(loss_fn)(net, obs[idx], action[idx], next_obs[idx])
            updates, opt_state = tx.update(g, opt_state, net)
            updates = jax.tree.map(lambda u: u * lr_scale, updates)
            return (optax.apply_updates(net, updates), opt_state), loss

        (net, opt_state), losses = jax.lax.scan(step, (net, opt_state), perm)
        return net, opt_state, jnp.mean(losses)

    history = []
    net = params.net
    bar = tqdm(range(cfg.epochs), desc="model", disable=not progress)
    for e in bar:
        key, k = jax.random.split(key)
        lr_scale = 0.5 * (1 + np.cos(np.pi * e / cfg.epochs))  # cosine decay
        net, opt_state, loss = epoch(net, opt_state, k, lr_scale)
        history.append(float(loss))
        bar.set_postfix(loss=f"{history[-1]:.4g}")
    return params.replace(net=net), {"train_loss": history}


def evaluate_model(
    model: LearnedModel, params: ModelParams, data: Transitions, horizons: tuple[int, ...] = (1, 3, 10)
) -> dict:
    """1-step and open-loop H-step prediction errors on held-out trajectories.

    The H-step error feeds the model its own predictions for H steps along the real action sequence
    and compares with the real observation H steps later, over windows that contain no episode end.
    Reported per horizon: ``mse_{h}`` (mean over features, observation units), ``persist_mse_{h}``
    (the same for the trivial prediction "nothing changes", s_{t+h} = s_t) and their ratio
    ``rel_{h}`` (< 1: the model beats persistence), plus the 1-step MSE per feature.

    Args:
      data: ``Transitions`` ``[T, B, ...]``.
    """
    out = {}
    t_len = data.obs.shape[0]
    for h in horizons:
        if h > t_len:
            continue
        starts = jnp.arange(t_len - h + 1)

        def window(s, b):
            acts = jax.lax.dynamic_slice_in_dim(data.action[:, b], s, h, 0)
            pred = rollout_last(model, params, data.obs[s, b], acts)
            true = data.next_obs[s + h - 1, b]
            dones = jax.lax.dynamic_slice_in_dim(data.done[:, b], s, h, 0)
            valid = ~jnp.any(dones[:-1])  # the last step may end the episode: next_obs is real
            return (pred - true) ** 2, (data.obs[s, b] - true) ** 2, valid

        bs = jnp.arange(data.obs.shape[1])
        err, persist, valid = jax.jit(jax.vmap(jax.vmap(window, (None, 0)), (0, None)))(starts, bs)
        w = valid[..., None].astype(jnp.float32)
        n = jnp.maximum(jnp.sum(w), 1.0)
        per_feat = jnp.sum(err * w, (0, 1)) / n
        per_feat_p = jnp.sum(persist * w, (0, 1)) / n
        out[f"mse_{h}"] = float(jnp.mean(per_feat))
        out[f"persist_mse_{h}"] = float(jnp.mean(per_feat_p))
        out[f"rel_{h}"] = out[f"mse_{h}"] / max(out[f"persist_mse_{h}"], 1e-12)
        if h == 1:
            out["mse_1_per_feature"] = [float(x) for x in per_feat]
    return out


def rollout_last(model: LearnedModel, params: ModelParams, obs: Array, actions: Array) -> Array:
    def body(z, a):
        return model.step(params, z, a), None

    z, _ = jax.lax.scan(body, obs, actions)
    return z
