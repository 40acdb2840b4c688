"""The prediction model P(s, a) -> s' of the Critical Point attack, and the simulator as a predictor.

The learned model follows the paper: a fully connected network with 4 hidden layers, trained with
the 1-step mean squared error, whose output is normalised.  Inputs (state, action) are normalised
with statistics of the training data; the network predicts the normalised state *change*
``(s' - s - mean_d) / std_d``, from which ``s'`` is recovered.  Discrete actions are one-hot encoded.

Both predictors satisfy ``cpjax.types.Predictor``, so the attack code cannot tell them apart.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp

from cpjax.types import ActionSpace, Array, DiscreteSpace, Env, Params, PyTree


@flax.struct.dataclass
class Normalizer:
    """Per-feature affine normalisation ``(x - mean) / std``."""

    mean: Array
    std: Array

    @classmethod
    def fit(cls, x: Array, min_std: float = 1e-3) -> "Normalizer":
        """Statistics of ``x: [B, D]``; features with tiny spread get ``min_std``."""
        return cls(mean=jnp.mean(x, 0), std=jnp.maximum(jnp.std(x, 0), min_std))

    @classmethod
    def identity(cls, dim: int) -> "Normalizer":
        return cls(mean=jnp.zeros((dim,)), std=jnp.ones((dim,)))

    def __call__(self, x: Array) -> Array:
        return (x - self.mean) / self.std

    def inverse(self, y: Array) -> Array:
        return y * self.std + self.mean


class DynamicsNet(nn.Module):
    """The MLP of the prediction model: 4 hidden layers by default."""

    obs_dim: int
    hidden: Sequence[int] = (128, 128, 128, 128)

    @nn.compact
    def __call__(self, x: Array) -> Array:
        for h in self.hidden:
            x = nn.silu(nn.Dense(h)(x))
        return nn.Dense(self.obs_dim, kernel_init=nn.initializers.zeros)(x)


@flax.struct.dataclass
class ModelParams:
    """Everything the learned predictor needs at run time (a pytree: save it with cpjax.checkpoint)."""

    net: PyTree
    in_norm: Normalizer  # over concat(obs, encoded action)
    out_norm: Normalizer  # over obs' - obs


def encode_action(action_space: ActionSpace, action: Array) -> Array:
    """``[act_dim]`` for a box, one-hot ``[n]`` for discrete actions."""
    if isinstance(action_space, DiscreteSpace):
        return jax.nn.one_hot(action, action_space.n)
    return jnp.asarray(action, jnp.float32).reshape(action_space.shape)


def action_feature_dim(action_space: ActionSpace) -> int:
    return action_space.n if isinstance(action_space, DiscreteSpace) else action_space.act_dim


@dataclasses.dataclass(frozen=True)
class LearnedModel:
    """The learned predictor: planning state ``z`` is the observation ``[obs_dim]``.

    A frozen dataclass of its architecture (static under ``jit``: equal architectures are equal);
    its parameters are a ``ModelParams`` passed explicitly.
    """

    obs_dim: int
    action_space: ActionSpace
    hidden: Sequence[int] = (128,) * 4

    def __post_init__(self):
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))

    @property
    def net(self) -> DynamicsNet:
        return DynamicsNet(obs_dim=self.obs_dim, hidden=self.hidden)

    def config(self) -> dict:
        return {"obs_dim": self.obs_dim, "hidden": list(self.hidden)}

    def init_params(self, key: jax.Array) -> ModelParams:
        in_dim = self.obs_dim + action_feature_dim(self.action_space)
        net = self.net.init(key, jnp.zeros((in_dim,)))
        return ModelParams(
            net=net, in_norm=Normalizer.identity(in_dim), out_norm=Normalizer.identity(self.obs_dim)
        )

    def predict_normalized(self, params: ModelParams, obs: Array, action: Array) -> Array:
        """The network's raw output: the normalised state change ``[obs_dim]``."""
        x = jnp.concatenate([obs, encode_action(self.action_space, action)])
        return self.net.apply(params.net, params.in_norm(x))

    # --- Predictor protocol
    def init(self, params: ModelParams, env_state: PyTree, obs: Array) -> Array:
        del params, env_state
        return obs

    def step(self, params: ModelParams, z: Array, action: Array) -> Array:
        return z + params.out_norm.inverse(self.predict_normalized(params, z, action))

    def observe(self, params: ModelParams, z: Array) -> Array:
        del params
        return z


@dataclasses.dataclass(frozen=True)
class SimulatorPredictor:
    """The true environment as the predictor: planning state ``z`` is the full env state.

    Forking a state for K candidates is a broadcast of this pytree, which ``vmap`` does for free.
    ``params`` are the env's parameters; the env is stepped with a fixed key, so a prediction is
    deterministic (the driving and MuJoCo environments are deterministic given their state).
    Equal when the envs are equal: by configuration for a dataclass env (``DrivingEnv``), by
    identity for an env that holds mutable state or a compiled model (``MujocoEnv``).
    """

    env: Env

    @property
    def action_space(self) -> ActionSpace:
        return self.env.action_space

    def init(self, params: PyTree, env_state: PyTree, obs: Array) -> PyTree:
        del params, obs
        return env_state

    def step(self, params: PyTree, z: PyTree, action: Array) -> PyTree:
        _, z, _, _, _ = self.env.step(jax.random.key(0), z, action, params)
        return z

    def observe(self, params: PyTree, z: PyTree) -> Array:
        return self.env.observe(z, params)


def rollout_observations(
    predictor, params: Params, z0: PyTree, actions: Array
) -> Array:
    """Open-loop predicted observations after each of ``actions: [H, *action_shape]``: ``[H, obs_dim]``."""

    def body(z, a):
        z = predictor.step(params, z, a)
        return z, predictor.observe(params, z)

    _, obs = jax.lax.scan(body, z0, actions)
    return obs
