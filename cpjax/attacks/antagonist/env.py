"""The antagonist's environment: any cpjax ``Env`` plus a victim, attacked at the antagonist's request.

* **observation** ``[obs_dim + 2]`` (``[obs_dim]`` with ``budget_obs=False``): the victim's clean
  observation, then :func:`budget_features` ``[(N - attack_num) / N, 1.0 if attack_num < N else 0.0]``
  (the fraction of the budget left and the sharp "an attack is still possible" bit; ``N = 0`` gives
  ``[0, 0]``).  The paper's ``u_adv(s_t)`` sees the state only: ``budget_obs=False``.
* **action**, flat: ``[1 + act_dim]`` for a continuous victim (the attack logit, then the target
  ``a'``, clipped into the victim's box) or ``[2]`` for a discrete one (the logit and the target
  index); or the pair ``(attack, target)`` that :func:`antagonist_head` samples.  Attack iff
  ``logit > 0`` (``sigmoid(logit) > 0.5``) and ``attack_num < N``.
* **modes** (static): ``"perturb"`` (the paper's) runs the ``Perturbation`` (C&W) towards ``a'`` and
  the victim acts on the perturbed observation; ``"force"`` imposes ``a'`` directly (what a perfect
  perturbation achieves), the fast training mode.  Under ``vmap`` the ``lax.cond`` around C&W becomes a
  select, so perturb mode pays for C&W on every env step.
* **reward** ``-r`` (the inner reward negated); **done** the inner done; ``info``: ``attacked``,
  ``attack_num`` (after the step), ``inner_reward``, ``crashed``, ``truncated``, ``victim_action``,
  ``perturb_success``, ``l2``.

The victim's parameters, the budget and the perturbation's hyper-parameters are traced
(:class:`AttackEnvParams`), so a sweep over victims or budgets does not recompile.
"""

from __future__ import annotations

from typing import Any, Literal

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.types import (
    ActionSpace,
    Array,
    BoxSpace,
    DiscreteSpace,
    Env,
    Params,
    Perturbation,
    PerturbationResult,
    Policy,
    PRNGKey,
    PyTree,
)

NUM_BUDGET_FEATURES = 2
MODES = ("force", "perturb")


def budget_features(attack_num: Array, budget: Array) -> Array:
    """The budget part of the antagonist's observation.

    Args:
      attack_num: int32 scalar, steps attacked so far in the episode.
      budget: int32 scalar N, the per-episode budget.
    Returns:
      ``[2]`` float32 ``[(N - attack_num) / N, 1.0 if attack_num < N else 0.0]`` (``[0, 0]`` for N = 0).
    """
    n = jnp.asarray(budget, jnp.float32)
    k = jnp.asarray(attack_num, jnp.float32)
    left = jnp.clip((n - k) / jnp.maximum(n, 1.0), 0.0, 1.0)
    return jnp.stack([left, (k < n).astype(jnp.float32)])


def antagonist_observation(obs: Array, attack_num: Array, budget: Array, budget_obs: bool) -> Array:
    """``[obs_dim (+ 2)]``: the victim's observation, then the budget features if ``budget_obs``."""
    if not budget_obs:
        return obs
    return jnp.concatenate([obs.astype(jnp.float32), budget_features(attack_num, budget)])


# ---------------------------------------------------------------------------------- action space
@flax.struct.dataclass
class AttackActionSpace:
    """The antagonist's flat action ``[logit, *target]``: shape ``(1 + act_dim,)``, or ``(2,)`` for a
    discrete victim."""

    victim: ActionSpace = flax.struct.field(pytree_node=False)

    @property
    def discrete(self) -> bool:
        return False

    @property
    def shape(self) -> tuple[int, ...]:
        return (1 + (1 if self.victim.discrete else self.victim.act_dim),)

    def sample(self, key: PRNGKey) -> Array:
        """A random flat action: logit ~ N(0, 1) (attack half the time), target uniform."""
        k_logit, k_target = jax.random.split(key)
        logit = jax.random.normal(k_logit, (1,))
        target = jnp.atleast_1d(self.victim.sample(k_target)).astype(jnp.float32)
        return jnp.concatenate([logit, target])

    def clip(self, action: Array) -> Array:
        target = action[1:]
        if self.victim.discrete:
            target = jnp.clip(jnp.round(target), 0, self.victim.n - 1)
        else:
            target = self.victim.clip(target)
        return jnp.concatenate([action[:1], target])

    def split(self, action: Any) -> tuple[Array, Array]:
        """``(attack requested: bool, target)`` from a flat action or an ``(attack, target)`` pair.

        The target is clipped into the victim's box (``[act_dim]`` float) or made an int32 index.
        """
        if isinstance(action, (tuple, list)):
            flag, target = action
            flag = jnp.asarray(flag)
            attack = jnp.reshape(flag if flag.dtype == jnp.bool_ else flag > 0, ())
        else:
            action = jnp.asarray(action)
            attack, target = action[0] > 0, action[1:]
            if self.victim.discrete:
                target = jnp.round(target[0])
        if self.victim.discrete:
            target = self.victim.clip(jnp.reshape(jnp.asarray(target), ()).astype(jnp.int32))
        else:
            target = self.victim.clip(jnp.asarray(target, jnp.float32))
        return attack, target

    def flat(self, attack: Array, target: Array) -> Array:
        """The flat action of a decision (``attack`` as logit ``+1`` / ``-1``)."""
        logit = jnp.where(attack, 1.0, -1.0)[None]
        return jnp.concatenate([logit, jnp.atleast_1d(target).astype(jnp.float32)])


# ------------------------------------------------------------------------------------- the env
@flax.struct.dataclass
class AttackEnvParams:
    """Traced parameters of an :class:`AttackEnv` (sweeping any of them does not recompile)."""

    env: PyTree  # the inner env's params
    victim: Params  # the victim policy's parameters
    budget: Array  # int32 N: attacked steps allowed per episode
    perturb: PyTree  # the perturbation's hyper-parameters (CWHyper) in perturb mode, else None


@flax.struct.dataclass
class AttackEnvState:
    env_state: PyTree  # the inner env's state
    obs: Array  # [obs_dim] the victim's clean observation of env_state
    attack_num: Array  # int32, steps attacked so far in this episode


def _static(**kw):
    return flax.struct.field(pytree_node=False, **kw)


@flax.struct.dataclass
class AttackEnv:
    """The antagonist's environment around ``env`` and a victim; satisfies ``cpjax.types.Env``.

    Args:
      env: the victim's environment.
      policy: the victim (``cpjax.types.Policy``), acting in ``env.action_space``.
      budget_n: the default budget N of :meth:`make_params` (the budget itself is traced).
      mode: ``"force"`` (impose ``a'``) or ``"perturb"`` (the perturbation in the loop).
      perturbation: the ``Perturbation`` (e.g. ``CarliniWagner(policy)``); perturb mode only.
      victim_params, perturb_hyper: defaults of :meth:`make_params`.
      budget_obs: append :func:`budget_features` to the observation.

    Equal (and hashed) on ``(env, policy, mode, perturbation, budget_obs)`` only, so PPO reuses its
    compiled functions across victims' parameters and budgets.
    """

    env: Env = _static()
    policy: Policy = _static()
    budget_n: int = _static(default=1, compare=False)
    mode: Literal["force", "perturb"] = _static(default="force")
    perturbation: Perturbation | None = _static(default=None)
    victim_params: Params | None = _static(default=None, compare=False)
    perturb_hyper: PyTree = _static(default=None, compare=False)
    budget_obs: bool = _static(default=True)

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"AttackEnv mode must be one of {MODES}, got {self.mode!r}")
        if self.mode == "perturb" and self.perturbation is None:
            raise ValueError("AttackEnv mode='perturb' needs a perturbation (e.g. CarliniWagner(policy))")
        if isinstance(self.budget_n, bool) or not (isinstance(self.budget_n, (int, np.integer)) and self.budget_n >= 0):
            raise ValueError(f"AttackEnv budget_n must be an int >= 0, got {self.budget_n!r}")
        space = self.env.action_space
        if not isinstance(space, (BoxSpace, DiscreteSpace)):
            raise TypeError(f"AttackEnv needs a BoxSpace or DiscreteSpace env, got {space!r}")
        if getattr(self.policy, "action_space", space) != space:
            raise ValueError(f"the victim acts in {self.policy.action_space!r}, the env in {space!r}")
        if self.mode == "force":
            object.__setattr__(self, "perturbation", None)
        object.__setattr__(self, "budget_n", int(self.budget_n))
        object.__setattr__(self, "budget_obs", bool(self.budget_obs))

    @property
    def victim_space(self) -> ActionSpace:
        return self.env.action_space

    @property
    def action_space(self) -> AttackActionSpace:
        return AttackActionSpace(self.env.action_space)

    @property
    def name(self) -> str:
        return f"antagonist_{self.env.name}"

    @property
    def obs_dim(self) -> int:
        return self.env.obs_dim + (NUM_BUDGET_FEATURES if self.budget_obs else 0)

    @property
    def unnormalized_features(self) -> int:
        """The last features a learner's observation normaliser leaves as they are: the budget
        features (already in [0, 1]; nearly constant while attacks are rare, so a running std
        would turn a spent budget into an input of tens of sigma).  The host trainer
        (``cpjax.agents.ppo.host_antagonist``) leaves them unnormalised too."""
        return NUM_BUDGET_FEATURES if self.budget_obs else 0

    def __repr__(self) -> str:
        return f"AttackEnv({self.env.name}, mode={self.mode!r}, budget_obs={self.budget_obs})"

    # ------------------------------------------------------------------------------- params
    def make_params(
        self,
        victim_params: Params,
        budget: int | Array | None = None,
        env_params: PyTree | None = None,
        perturb_hyper: PyTree | None = None,
    ) -> AttackEnvParams:
        """``AttackEnvParams`` (defaults: ``budget_n``, ``env.default_params``, the constructor's hyper).

        Raises:
          ValueError: a negative budget, or perturb mode without the perturbation's hyper-parameters
            (they hold the observation box, which only the caller knows: e.g.
            ``cpjax.zoo.build_perturbation``).
        """
        budget = self.budget_n if budget is None else budget
        if isinstance(budget, (int, np.integer)) and budget < 0:
            raise ValueError(f"the budget must be >= 0, got {budget}")
        hyper = None
        if self.mode == "perturb":
            hyper = perturb_hyper if perturb_hyper is not None else self.perturb_hyper
            if hyper is None:
                raise ValueError("AttackEnv mode='perturb' needs perturb_hyper (e.g. CWHyper(obs_low=..., obs_high=...))")
        return AttackEnvParams(
            env=self.env.default_params if env_params is None else env_params,
            victim=victim_params,
            budget=jnp.asarray(budget, jnp.int32),
            perturb=hyper,
        )

    @property
    def default_params(self) -> AttackEnvParams:
        """``make_params(victim_params)`` with the constructor's ``victim_params``."""
        return self.make_params(self.victim_params)

    def head(self, init_log_std: float = 0.0, init_attack_logit: float = 0.0) -> nn.Module:
        """PPO's head for this env's action: see :func:`antagonist_head`."""
        return antagonist_head(self.victim_space, init_log_std, init_attack_logit)

    # --------------------------------------------------------------------------------- env
    def observe(self, state: AttackEnvState, params: AttackEnvParams) -> Array:
        """``[obs_dim]``: the victim's observation, then the budget features (if ``budget_obs``)."""
        return antagonist_observation(state.obs, state.attack_num, params.budget, self.budget_obs)

    def reset(self, key: PRNGKey, params: AttackEnvParams) -> tuple[Array, AttackEnvState]:
        obs, s = self.env.reset(key, params.env)
        state = AttackEnvState(env_state=s, obs=obs, attack_num=jnp.zeros((), jnp.int32))
        return self.observe(state, params), state

    def step(
        self, key: PRNGKey, state: AttackEnvState, action: Any, params: AttackEnvParams
    ) -> tuple[Array, AttackEnvState, Array, Array, dict]:
        """One step of the victim, attacked or not.

        Args:
          key: PRNG key of the inner env's step.
          state: an ``AttackEnvState``.
          action: the flat ``[1 + act_dim]`` / ``[2]`` action, or the pair ``(attack, target)``.
          params: ``AttackEnvParams``.
        Returns:
          antagonist obs ``[obs_dim]``, state, reward ``-r``, done, info (see the module docstring).
        """
        want, target = self.action_space.split(action)
        attacked = want & (state.attack_num < params.budget)
        obs, vp = state.obs, params.victim
        if self.mode == "force":
            own = self.policy.act(vp, obs)
            victim_action = jnp.where(attacked, target.astype(own.dtype), own)
            success, l2 = attacked, jnp.zeros((), jnp.float32)
        else:
            def attack(_):
                return self.perturbation(vp, obs, target, params.perturb)

            def skip(_):
                z = jnp.zeros((), jnp.float32)
                return PerturbationResult(obs, jnp.bool_(False), z, z)

            res = jax.lax.cond(attacked, attack, skip, None)
            victim_action = self.policy.act(vp, jnp.where(attacked, res.adv_obs, obs))
            success = attacked & res.success
            l2 = jnp.where(attacked, res.l2, 0.0).astype(jnp.float32)
        next_obs, s, reward, done, inner = self.env.step(key, state.env_state, victim_action, params.env)
        done = jnp.asarray(done, bool)
        truncated = jnp.asarray(inner.get("truncated", False), bool) & done
        crashed = jnp.asarray(inner.get("crashed", done & ~truncated), bool)
        new = AttackEnvState(env_state=s, obs=next_obs, attack_num=state.attack_num + attacked.astype(jnp.int32))
        info = {
            "attacked": attacked, "attack_num": new.attack_num, "inner_reward": reward, "crashed": crashed,
            "truncated": truncated, "victim_action": victim_action, "perturb_success": success, "l2": l2,
        }
        return self.observe(new, params), new, -reward, done, info


def antagonist_head(victim_space: ActionSpace, init_log_std: float = 0.0, init_attack_logit: float = 0.0) -> nn.Module:
    """``JointHead((BernoulliHead(init_attack_logit), target head))`` for PPO.

    The target head is a tanh-squashed ``GaussianHead`` into the victim's box, or a
    ``CategoricalHead(n)`` for a discrete victim; its samples are the pair ``(attack, target)`` that
    ``AttackEnv.step`` accepts.  ``init_attack_logit`` sets the initial attack probability: at 0
    (p = 0.5) a small budget is spent in the first steps of every episode; a negative logit (e.g.
    -4.6, p = 0.01) spreads the exploratory attacks over the episode.
    """
    from cpjax.agents.ppo.networks import BernoulliHead, CategoricalHead, GaussianHead, JointHead

    if isinstance(victim_space, DiscreteSpace):
        target = CategoricalHead(victim_space.n)
    else:
        target = GaussianHead(victim_space.act_dim, squash="tanh", low=victim_space.low, high=victim_space.high,
                              init_log_std=init_log_std)
    return JointHead((BernoulliHead(init_attack_logit), target))
