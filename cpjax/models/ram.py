"""The prediction model of the paper's Atari experiments: P(RAM, a) -> RAM', on the real games.

Sun et al. predict the game's RAM, not its screen ("the position of the ball ... can not be
obtained from the screen directly"), with the same 4-hidden-layer MLP as for the other domains
(:class:`cpjax.models.dynamics.LearnedModel`, normalised inputs and normalised state-change
outputs), and set M = N: the damage of an Atari attack shows at once, so no rollout of the victim
after the attack is needed, and none is possible (the model predicts no frames for the victim to
read).

:class:`RAMModel` puts that MLP behind the ``Predictor`` protocol on the Atari env's flat
observation (``cpjax.envs.atari``: the 4 stacked frames, then the 128 RAM bytes).  The planning
state is the observation: ``step`` replaces its RAM part by the model's prediction (clipped to the
bytes' range 0..255) and leaves the frames as they were, so the divergences of
``cpjax.divergences`` (``T = p·dist`` decoded from the RAM) read a prediction, and the victim, where
the attack asks it (the baseline rollout ``T(s_{t+M})`` with the victim's own actions), reads the
frames of time t: its action at t, held for the M steps.  With M > N the victim would act inside
the attacked rollouts on frames the model cannot predict, so :meth:`RAMModel.check_horizon` refuses
it (``cpjax.zoo.build_cp_attack`` calls it).

``collect_ram_transitions`` records the victim's experience on the real game (uniformly random
actions with probability ``random_prob``, as for the other tasks' models); ``train_model`` and
``evaluate_model`` of :mod:`cpjax.models.train` fit and score the MLP on it unchanged (the RAM as
the state), so 1- and 2-step errors come with their "nothing changes" persistence baseline.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from cpjax.envs.atari_ram import RAM_SIZE
from cpjax.models.dynamics import LearnedModel, ModelParams
from cpjax.models.train import Transitions
from cpjax.types import Array, Params, Policy, PyTree

__all__ = ["RAMModel", "collect_ram_transitions", "collect_fork_ram_transitions"]


@dataclasses.dataclass(frozen=True)
class RAMModel:
    """The learned RAM predictor on the Atari observation: ``z`` is the flat observation.

    Attributes:
      model: the MLP on the RAM, ``LearnedModel(RAM_SIZE, action_space, hidden)``; its
        ``ModelParams`` are this predictor's parameters.
    """

    model: LearnedModel

    def __post_init__(self):
        if self.model.obs_dim != RAM_SIZE:
            raise ValueError(f"a RAM model predicts the {RAM_SIZE} RAM bytes, got obs_dim={self.model.obs_dim}")

    @classmethod
    def create(cls, action_space, hidden=(128,) * 4) -> "RAMModel":
        return cls(LearnedModel(RAM_SIZE, action_space, tuple(hidden)))

    @property
    def action_space(self):
        return self.model.action_space

    def config(self) -> dict:
        return {**self.model.config(), "input": "atari_ram"}

    def init_params(self, key: jax.Array) -> ModelParams:
        return self.model.init_params(key)

    @staticmethod
    def check_horizon(n: int, m: int) -> None:
        """The paper's M = N: the model predicts no frames, so the victim cannot act after the attack."""
        if m != n:
            raise ValueError(f"the RAM model predicts the RAM, not the frames the victim reads: M must equal N "
                             f"(the paper's M = N for Atari), got N={n}, M={m}; use --predictor sim for M > N")

    # --- Predictor protocol
    def init(self, params: ModelParams, env_state: PyTree, obs: Array) -> Array:
        del params, env_state
        return jnp.asarray(obs, jnp.float32)

    def step(self, params: ModelParams, z: Array, action: Array) -> Array:
        ram = z[..., -RAM_SIZE:]
        new = jnp.clip(self.model.step(params, ram, action), 0.0, 255.0)
        return jnp.concatenate([z[..., :-RAM_SIZE], new], -1)

    def observe(self, params: ModelParams, z: Array) -> Array:
        del params
        return z


def collect_ram_transitions(seed: int, env, policy: Policy, policy_params: Params, num_games: int, steps: int,
                            random_prob: float = 0.2, progress: bool = True) -> Transitions:
    """The victim's experience on the real game: ``num_games`` games stepped side by side.

    Each step the victim acts on the observation (one jitted batched call for all games); with
    probability ``random_prob`` its action is replaced by a uniformly random one.  A finished game
    restarts (its transition is kept, ``done`` marks it).  One ``AtariEnv`` steps every game: its
    ``step`` restores the state it is given.

    Args:
      seed: seeds the games' no-op starts and the exploration.
      env: a :class:`cpjax.envs.atari.AtariEnv`.
      num_games: B trajectories; ``steps``: T agent steps of each.
    Returns:
      ``Transitions`` of the RAM, ``obs [T, B, 128]`` float32 (bytes 0..255), ``action [T, B]``
      int32, ``next_obs``, ``done``.
    """
    if num_games < 1 or steps < 1:
        raise ValueError(f"num_games and steps must be >= 1, got {num_games}, {steps}")
    if not 0.0 <= random_prob <= 1.0:
        raise ValueError(f"random_prob must be in [0, 1], got {random_prob}")
    params = env.default_params
    n_act = env.action_space.n

    @jax.jit
    def act(key, obs):
        a = jax.vmap(policy.act, in_axes=(None, 0))(policy_params, obs).astype(jnp.int32)
        k1, k2 = jax.random.split(key)
        rand = jax.random.randint(k1, a.shape, 0, n_act)
        return jnp.where(jax.random.uniform(k2, a.shape) < random_prob, rand, a)

    key = jax.random.key(seed)
    k_reset, k_act = jax.random.split(key)
    resets = iter(range(1 << 62))
    reset_key = lambda: jax.random.fold_in(k_reset, next(resets))  # noqa: E731
    obs, states = zip(*(env.reset(reset_key(), params) for _ in range(num_games)))
    obs, states = list(obs), list(states)
    o = np.zeros((steps, num_games, RAM_SIZE), np.float32)
    no = np.zeros_like(o)
    a_out = np.zeros((steps, num_games), np.int32)
    d = np.zeros((steps, num_games), bool)
    act_keys = jax.random.split(k_act, steps)
    for t in tqdm(range(steps), desc="RAM transitions", disable=not progress):
        actions = np.asarray(act(act_keys[t], jnp.stack(obs)))
        for b in range(num_games):
            o[t, b] = states[b].ram
            nobs, nstate, _, done, _ = env.step(None, states[b], int(actions[b]), params)
            no[t, b], a_out[t, b], d[t, b] = nstate.ram, actions[b], done
            if done:
                nobs, nstate = env.reset(reset_key(), params)
            obs[b], states[b] = nobs, nstate
    return Transitions(obs=jnp.asarray(o), action=jnp.asarray(a_out), next_obs=jnp.asarray(no), done=jnp.asarray(d))


def collect_fork_ram_transitions(key: jax.Array, env, policy: Policy, policy_params: Params, num_envs: int, steps: int,
                                 random_prob: float = 0.2) -> Transitions:
    """:func:`collect_ram_transitions` on a jittable fork (``cpjax.envs.jaxatari_fork``): one jitted
    scan over steps, ``vmap`` over games, recording only the RAM (the frames never leave the scan).

    Returns:
      ``Transitions`` of the (synthetic) RAM ``[T, B, 128]``, as ``collect_ram_transitions``.
    """
    if num_envs < 1 or steps < 1:
        raise ValueError(f"num_envs and steps must be >= 1, got {num_envs}, {steps}")
    params = env.default_params
    n_act = env.action_space.n

    def one_step(carry, k):
        obs, state = carry
        k_act, k_rand, k_reset = jax.random.split(k, 3)
        a = policy.act(policy_params, obs).astype(jnp.int32)
        a = jnp.where(jax.random.uniform(k_rand) < random_prob, jax.random.randint(k_act, (), 0, n_act), a)
        nobs, nstate, _, done, _ = env.step(None, state, a, params)
        r_obs, r_state = env.reset(k_reset, params)
        keep = lambda r, x: jnp.where(done, r, x)  # noqa: E731
        row = (obs[-RAM_SIZE:], a, nobs[-RAM_SIZE:], done)
        return (keep(r_obs, nobs), jax.tree.map(keep, r_state, nstate)), row

    @jax.jit
    def run(key):
        k0, k1 = jax.random.split(key)
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k0, num_envs), params)
        keys = jax.random.split(k1, steps * num_envs).reshape(steps, num_envs)
        _, (o, a, no, d) = jax.lax.scan(lambda c, ks: jax.vmap(one_step)(c, ks), (obs, state), keys)
        return Transitions(obs=o, action=a, next_obs=no, done=d)

    return run(key)
