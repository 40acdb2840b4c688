"""The antagonist's environment on native MuJoCo, in numpy: the CPU training path for MuJoCo.

:class:`HostAttackEnv` is :class:`~cpjax.attacks.antagonist.env.AttackEnv` in force mode with the
MJX env replaced by :class:`cpjax.envs.mujoco_host.HostMujoco` (the same model, observation,
reward and health checks) and the victim by :class:`NumpyVictim` (the shipped ``VictimActor`` as a
numpy forward pass).  Per copy it keeps the attack counter; its observation, action and reward are
``AttackEnv``'s:

* **observation** ``[obs_dim + 2]``: the victim's clean observation, then
  :func:`budget_features_np` ``[(N - k) / N, 1.0 if k < N else 0.0]`` (``[obs_dim]`` without
  ``budget_obs``);
* **action**: ``attack [B]`` bool (the Bernoulli's sample) and ``target [B, act_dim]`` (``a'``, clipped
  into the victim's box); attacked iff ``attack`` and ``k < N``; then the victim takes ``a'`` (force
  mode), or, with ``perturb``, the action it takes on an observation perturbed toward ``a'`` (e.g. an
  ε-bounded PGD: PA-AD's director trained with its gradient actor in the loop);
* **reward** ``-r``; episodes end as in ``HostMujoco`` (health termination, ``max_steps``
  truncation) and reset inside :meth:`HostAttackEnv.step` with a fresh budget.

A policy trained here is evaluated in the MJX env by the JAX evaluator unchanged
(``tests/test_antagonist_host.py`` checks the two envs step for step).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from cpjax.envs.mujoco import MujocoEnv
from cpjax.envs.mujoco_host import HostMujoco
from cpjax.types import Params

__all__ = ["NumpyVictim", "HostAttackEnv", "budget_features_np"]

_ACT = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0), "silu": lambda x: x / (1.0 + np.exp(-x))}


def budget_features_np(attack_num: np.ndarray, budget: int) -> np.ndarray:
    """``[B, 2]`` float32: :func:`cpjax.attacks.antagonist.env.budget_features` of each copy."""
    k = np.asarray(attack_num, np.float32)
    n = np.float32(budget)
    left = np.clip((n - k) / max(n, np.float32(1.0)), 0.0, 1.0)
    return np.stack([left, (k < n).astype(np.float32)], axis=-1).astype(np.float32)


class NumpyVictim:
    """A PPO victim's deterministic action in numpy, from ``VictimActor`` variables
    (``{"params": {"actor": ...}, "obs_norm": {...}}``, as ``cpjax.zoo.load_victim`` returns them).

    Args:
      params: the victim's variables.
      activation: the actor's activation (the victim manifest's ``config["activation"]``).
      low, high: the victim's action box (the tanh squash ``mid + half tanh(mean)``).
    """

    def __init__(self, params: Params, activation: str, low: float = -1.0, high: float = 1.0):
        actor = params["params"]["actor"]
        dense = lambda layer: {n: np.asarray(layer[n], np.float32) for n in ("kernel", "bias")}  # noqa: E731
        self.act = _ACT[activation]
        self.torso = [dense(actor[f"Dense_{i}"]) for i in range(len(actor) - 1)]
        self.head = dense(actor["head"]["Dense_0"])
        norm = params.get("obs_norm")
        self.mean = None if norm is None else np.asarray(norm["mean"], np.float32)
        self.std = None if norm is None else np.asarray(norm["std"], np.float32)
        self.mid, self.half = 0.5 * (high + low), 0.5 * (high - low)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """``[B, act_dim]`` actions of raw observations ``[B, obs_dim]``."""
        x = obs if self.mean is None else (obs - self.mean) / self.std
        for layer in self.torso:
            x = self.act(x @ layer["kernel"] + layer["bias"])
        return (self.mid + self.half * np.tanh(x @ self.head["kernel"] + self.head["bias"])).astype(np.float32)


class HostAttackEnv:
    """``num_envs`` host MuJoCo copies of a task with the victim in the loop, attacked on request.

    Args:
      task: ``hopper``, ``walker2d`` or ``halfcheetah``.
      num_envs: copies stepped together.
      victim: the victim's numpy forward (:class:`NumpyVictim`).
      budget: N, attacked steps allowed per episode (>= 1).
      seed: seeds the reset noise.
      max_steps: episode length.
      mjx_env: the task's ``MujocoEnv`` (its model), built if None.
      budget_obs: append the budget features to the observation (``AttackEnv``'s default).
      perturb: None (force mode: an attacked victim takes ``a'``), or
        ``perturb(victim_obs [B, obs_dim], target [B, act_dim]) -> [B, act_dim]``, the actions the
        victim takes on observations perturbed toward the targets (every row is computed; the
        attacked rows are used), e.g. :func:`cpjax.protocol.antagonists.host_eps_actor`.
    """

    def __init__(self, task: str, num_envs: int, victim: NumpyVictim, budget: int, *, seed: int = 0,
                 max_steps: int = 1000, mjx_env: MujocoEnv | None = None, budget_obs: bool = True,
                 perturb: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None):
        if isinstance(budget, bool) or int(budget) != budget or budget < 1:
            raise ValueError(f"HostAttackEnv budget must be an int >= 1, got {budget!r}")
        self.inner = HostMujoco(task, num_envs, seed=seed, max_steps=max_steps, mjx_env=mjx_env)
        self.victim, self.budget, self.budget_obs, self.perturb = victim, int(budget), bool(budget_obs), perturb
        self.num_envs, self.max_steps = num_envs, max_steps
        self.victim_obs_dim, self.act_dim = self.inner.obs_dim, self.inner.act_dim
        self.obs_dim = self.victim_obs_dim + (2 if self.budget_obs else 0)
        self.name = f"antagonist_{self.inner.name}"
        self.attack_num = np.zeros(num_envs, np.int64)
        self._victim_obs = np.zeros((num_envs, self.victim_obs_dim), np.float32)

    def _observe(self, victim_obs: np.ndarray, attack_num: np.ndarray) -> np.ndarray:
        if not self.budget_obs:
            return victim_obs.astype(np.float32)
        return np.concatenate([victim_obs, budget_features_np(attack_num, self.budget)], axis=-1)

    def time_fraction(self) -> np.ndarray:
        """``[B]`` float32: each copy's step in its episode over ``max_steps`` (for a critic)."""
        return (self.inner.t / self.max_steps).astype(np.float32)

    def reset(self) -> np.ndarray:
        """Reset every copy (and its budget); ``[B, obs_dim]``."""
        self._victim_obs = self.inner.reset()
        self.attack_num[:] = 0
        return self._observe(self._victim_obs, self.attack_num)

    def step(self, attack: np.ndarray, target: np.ndarray):
        """One step of every copy's victim, attacked where requested and the budget allows.

        Args:
          attack: ``[B]`` bool, the attack requests.
          target: ``[B, act_dim]`` ``a'``, clipped into ``[-1, 1]``.
        Returns:
          ``obs [B, obs_dim]`` (after any reset), ``reward [B]`` (``-r``), ``terminated [B]``,
          ``truncated [B]``, ``final_obs [B, obs_dim]`` (the step's own observation, counter after
          the step), ``info``: ``attacked [B]``, ``live [B]`` (an attack was possible, ``k < N``
          before the step), ``attack_num [B]`` (after the step), ``inner_reward [B]``,
          ``victim_action [B, act_dim]``, ``final_time [B]`` (``t / max_steps`` of ``final_obs``).
        """
        live = self.attack_num < self.budget
        attacked = np.asarray(attack, bool) & live
        own = self.victim(self._victim_obs)
        target = np.clip(np.asarray(target, np.float32), -1.0, 1.0)
        if self.perturb is not None and attacked.any():  # the action the perturbation reaches, not a'
            target = np.asarray(self.perturb(self._victim_obs.astype(np.float32), target), np.float32)
        action = np.where(attacked[:, None], target, own)
        final_time = (self.inner.t + 1) / self.max_steps  # before HostMujoco resets a finished copy
        obs, r, term, trunc, final = self.inner.step(action)
        done = term | trunc
        self.attack_num += attacked
        final_obs = self._observe(final, self.attack_num)
        info = {"attacked": attacked, "live": live, "attack_num": self.attack_num.copy(), "inner_reward": r,
                "victim_action": action, "final_time": final_time.astype(np.float32)}
        self.attack_num[done] = 0
        self._victim_obs = obs
        return self._observe(obs, self.attack_num), -r, term, trunc, final_obs, info
