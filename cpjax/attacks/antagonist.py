"""The Antagonist attack (Sun et al., AAAI 2020, "Antagonist Attack" and Algorithm 2).

An adversarial agent, the *antagonist*, learns the attack strategy from the victim's end goal
alone: at every step it observes the state and outputs ``(p, a')``; if ``p > 0.5`` and fewer than
``N`` steps of the episode have been attacked, the victim is made to take ``a'`` (C&W perturbs its
observation so that its policy outputs ``a'``), otherwise the victim acts on its own.  The
antagonist's reward is the negative of the victim's, ``r_adv = -r``; it is trained with PPO.

Three pieces, all pure and single-instance (batch with ``vmap`` at the edge):

:class:`AttackEnv`
  The antagonist's environment: any cpjax ``Env`` plus a victim whose parameters live in the env
  params (traced), so a sweep over victims or budgets does not recompile.  It satisfies the
  ``Env`` protocol, so ``cpjax.agents.ppo.train`` trains the antagonist unchanged, thousands of
  copies at once under ``vmap``.

  * **observation** ``[obs_dim + 2]`` (``[obs_dim]`` with ``budget_obs=False``): the victim's
    clean observation followed by two budget features (:func:`budget_features`)
    ``[(N - attack_num) / N, 1.0 if attack_num < N else 0.0]``: the fraction of the budget left
    and whether an attack is still possible (the second is the sharp "budget exhausted" bit the
    value function needs; ``N = 0`` gives ``[0, 0]``).  The paper's ``u_adv(s_t)`` sees the state
    only; ``budget_obs=False`` is that variant.
  * **action**, flat: ``[1 + act_dim]`` for a continuous victim (entry 0 the attack logit, the rest
    the target ``a'``, clipped into the victim's box) or ``[2]`` for a discrete victim (the logit
    and the target index, rounded and clipped).  ``step`` also takes the pair
    ``(attack, target)`` that PPO's ``JointHead((BernoulliHead(), GaussianHead|CategoricalHead))``
    produces (``attack`` a bool sample, or a float logit; ``target`` already in the box / an
    int32 index); :meth:`AttackEnv.head` builds that head.  Attack iff ``logit > 0``, i.e.
    ``sigmoid(logit) > 0.5``, and ``attack_num < N``.
  * **modes** (static): ``"perturb"`` is the paper's: the ``Perturbation`` (C&W) runs on the
    victim's network with target ``a'`` and the victim acts on the perturbed observation.
    ``"force"`` is a **faster training mode**: ``a'`` is imposed on the victim directly (what a
    perfect perturbation achieves), no C&W at all.  Under ``vmap`` JAX turns the per-env
    ``lax.cond`` around C&W into a select, so perturb mode runs C&W on *every* env step
    (``CWConfig.steps * search_steps`` victim forward/backward passes each): train in force mode and
    evaluate with C&W in the loop (the gap between the two is what ``experiments/train_antagonist.py``
    reports), or train in perturb mode with a short ``CWConfig``.
  * **reward** exactly ``-r`` (the inner env's reward negated), **done** the inner done.  ``info``:
    ``attacked`` (bool), ``attack_num`` (int32, after this step), ``inner_reward``, ``crashed``,
    ``truncated``, ``victim_action``, ``perturb_success``, ``l2``.

:class:`Antagonist`
  The trained antagonist as a ``Scheduler`` (horizon 1): ``decide`` returns ``attack = p > 0.5``
  (the Bernoulli's mode), ``plan = [a']`` (the target's mode) and ``score = p``; it plugs into
  ``cpjax.attacks.episode.make_episode_fn`` with force mode or C&W, the driver enforcing the budget
  through ``AttackParams.budget``.  Its observation needs ``attack_num``, which the driver does not
  pass to ``decide``; :class:`AttackCounter` wraps the env so that the state carries it (see there).
  :func:`evaluate` assembles all of it consistently.

Training and export: :func:`train` (PPO with :meth:`AttackEnv.head`, checkpointed and resumable via
PPO's checkpoints), :func:`export_antagonist`, :func:`save_antagonist` / :func:`load_antagonist`
(msgpack + JSON manifest, never pickle), :func:`summarize` (mean return with a 95% CI, attacked
steps, C&W success and L2 of a batch of evaluated episodes).

Example::

    aenv = AttackEnv(env, victim_policy, budget_n=2, mode="force")
    params = aenv.make_params(victim_params)
    trainer, state, _ = train(PPOConfig(num_envs=64, total_steps=500_000), aenv, params)
    antagonist, ant_params = export_antagonist(trainer, state)
    m = evaluate(antagonist, ant_params, env, env.default_params, victim_policy, victim_params,
                 perturbation=CarliniWagner(victim_policy), perturb_hyper=CWHyper(...))
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any, Literal

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax import checkpoint
from cpjax.attacks.episode import AttackParams, EpisodeConfig, EpisodeMetrics, make_episode_fn
from cpjax.types import (
    ActionSpace,
    Array,
    AttackDecision,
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

__all__ = [
    "NUM_BUDGET_FEATURES",
    "MODES",
    "budget_features",
    "AttackActionSpace",
    "AttackEnvParams",
    "AttackEnvState",
    "AttackEnv",
    "antagonist_head",
    "AntagonistParams",
    "Antagonist",
    "AttackCounter",
    "CountedParams",
    "CountedState",
    "train",
    "train_budgets",
    "budget_slice",
    "stack_params",
    "export_antagonist",
    "save_antagonist",
    "load_antagonist",
    "evaluate",
    "evaluate_budgets",
    "summarize",
]

NUM_BUDGET_FEATURES = 2
MODES = ("force", "perturb")


def budget_features(attack_num: Array, budget: Array) -> Array:
    """The budget part of the antagonist's observation.

    Args:
      attack_num: int32 scalar, steps attacked so far in the episode.
      budget: int32 scalar N, the per-episode budget.
    Returns:
      ``[2]`` float32: ``[(N - attack_num) / N, 1.0 if attack_num < N else 0.0]`` (``[0, 0]`` for
      ``N = 0``).
    """
    n = jnp.asarray(budget, jnp.float32)
    k = jnp.asarray(attack_num, jnp.float32)
    left = jnp.clip((n - k) / jnp.maximum(n, 1.0), 0.0, 1.0)
    return jnp.stack([left, (k < n).astype(jnp.float32)])


# ---------------------------------------------------------------------------------- action space
@flax.struct.dataclass
class AttackActionSpace:
    """The antagonist's flat action ``[logit, *target]``; see the module docstring.

    ``shape`` is ``(1 + act_dim,)`` for a continuous victim, ``(2,)`` for a discrete one.
    """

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
            attack = flag if flag.dtype == jnp.bool_ else flag > 0
            attack = jnp.reshape(attack, ())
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
        """The flat action of a decision (``attack`` bool as logit ``+1`` / ``-1``)."""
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


class AttackEnv:
    """The antagonist's environment around ``env`` and a victim; see the module docstring.

    Args:
      env: the victim's environment (any ``cpjax.types.Env``).
      victim_policy: the victim (``cpjax.types.Policy``), acting in ``env.action_space``.
      budget_n: the default budget N of :meth:`make_params` (the budget itself is traced).
      mode: ``"force"`` (impose ``a'``; the fast training mode) or ``"perturb"`` (C&W in the loop).
      perturbation: the ``Perturbation`` (e.g. ``CarliniWagner(victim_policy)``); perturb mode only.
      victim_params: the victim parameters ``default_params`` uses (else pass them to
        :meth:`make_params`).
      perturb_hyper: default hyper-parameters of the perturbation for :meth:`make_params`.
      budget_obs: append :func:`budget_features` to the observation (the paper's ``u_adv(s_t)``
        sees ``s_t`` only: ``False``).

    Hashable on its structure only (env, victim policy, mode, perturbation, budget_obs), not on the
    default parameters, so PPO reuses its compiled functions across victims and budgets.
    """

    def __init__(
        self,
        env: Env,
        victim_policy: Policy,
        budget_n: int = 1,
        mode: Literal["force", "perturb"] = "force",
        perturbation: Perturbation | None = None,
        *,
        victim_params: Params | None = None,
        perturb_hyper: PyTree = None,
        budget_obs: bool = True,
    ):
        if mode not in MODES:
            raise ValueError(f"AttackEnv mode must be one of {MODES}, got {mode!r}")
        if mode == "perturb" and perturbation is None:
            raise ValueError("AttackEnv mode='perturb' needs a perturbation (e.g. CarliniWagner(victim_policy))")
        if not (isinstance(budget_n, (int, np.integer)) and budget_n >= 0):
            raise ValueError(f"AttackEnv budget_n must be an int >= 0, got {budget_n!r}")
        space = env.action_space
        if not isinstance(space, (BoxSpace, DiscreteSpace)):
            raise TypeError(f"AttackEnv needs a BoxSpace or DiscreteSpace env, got {space!r}")
        if getattr(victim_policy, "action_space", space) != space:
            raise ValueError(
                f"the victim acts in {victim_policy.action_space!r}, the env in {space!r}"
            )
        self.env = env
        self.policy = victim_policy
        self.mode = mode
        self.perturbation = perturbation if mode == "perturb" else None
        self.budget_n = int(budget_n)
        self.budget_obs = bool(budget_obs)
        self.victim_params = victim_params
        self.perturb_hyper = perturb_hyper
        self.victim_space = space
        self.action_space = AttackActionSpace(space)
        self.name = f"antagonist_{env.name}"
        self.obs_dim = env.obs_dim + (NUM_BUDGET_FEATURES if self.budget_obs else 0)

    def _key(self) -> tuple:
        return (self.env, self.policy, self.mode, self.perturbation, self.budget_obs)

    def __hash__(self) -> int:
        return hash((AttackEnv,) + self._key())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, AttackEnv) and self._key() == other._key()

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
        """``AttackEnvParams`` (defaults: ``budget_n``, ``env.default_params``, the default hyper)."""
        budget = self.budget_n if budget is None else budget
        if isinstance(budget, (int, np.integer)) and budget < 0:
            raise ValueError(f"the budget must be >= 0, got {budget}")
        hyper = None
        if self.mode == "perturb":
            hyper = perturb_hyper if perturb_hyper is not None else self.perturb_hyper
            if hyper is None:
                from cpjax.attacks.cw import CWHyper
                from cpjax.zoo import obs_box

                low, high = obs_box(self.env)
                hyper = CWHyper(obs_low=low, obs_high=high)
        return AttackEnvParams(
            env=self.env.default_params if env_params is None else env_params,
            victim=victim_params,
            budget=jnp.asarray(budget, jnp.int32),
            perturb=hyper,
        )

    @property
    def default_params(self) -> AttackEnvParams:
        """``make_params(victim_params)`` with the constructor's ``victim_params`` (None if not given,
        which only suits a victim without parameters: otherwise call :meth:`make_params`)."""
        return self.make_params(self.victim_params)

    def head(self, init_log_std: float = 0.0, init_attack_logit: float = 0.0) -> nn.Module:
        """PPO's head for this env's action: see :func:`antagonist_head`."""
        return antagonist_head(self.victim_space, init_log_std, init_attack_logit)

    # --------------------------------------------------------------------------------- env
    def observe(self, state: AttackEnvState, params: AttackEnvParams) -> Array:
        """``[obs_dim]``: the victim's observation, then the budget features (if ``budget_obs``)."""
        if not self.budget_obs:
            return state.obs
        return jnp.concatenate(
            [state.obs.astype(jnp.float32), budget_features(state.attack_num, params.budget)]
        )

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
        obs = state.obs
        vp = params.victim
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
            seen = jnp.where(attacked, res.adv_obs, obs)
            victim_action = self.policy.act(vp, seen)
            success = attacked & res.success
            l2 = jnp.where(attacked, res.l2, 0.0).astype(jnp.float32)
        next_obs, s, reward, done, inner = self.env.step(key, state.env_state, victim_action, params.env)
        done = jnp.asarray(done, bool)
        truncated = jnp.asarray(inner.get("truncated", False), bool) & done
        crashed = jnp.asarray(inner.get("crashed", done & ~truncated), bool)
        new = AttackEnvState(env_state=s, obs=next_obs, attack_num=state.attack_num + attacked.astype(jnp.int32))
        info = {
            "attacked": attacked,
            "attack_num": new.attack_num,
            "inner_reward": reward,
            "crashed": crashed,
            "truncated": truncated,
            "victim_action": victim_action,
            "perturb_success": success,
            "l2": l2,
        }
        return self.observe(new, params), new, -reward, done, info


def antagonist_head(victim_space: ActionSpace, init_log_std: float = 0.0, init_attack_logit: float = 0.0) -> nn.Module:
    """``JointHead((BernoulliHead(init_attack_logit), target head))`` for PPO.

    The target head is a tanh-squashed ``GaussianHead`` into the victim's box, or a
    ``CategoricalHead(n)`` for a discrete victim.  Its samples are the pair ``(attack, target)``
    that ``AttackEnv.step`` accepts.  ``init_attack_logit`` sets the initial attack probability
    sigmoid(logit): at 0 (p = 0.5) a small budget is spent in the first steps of every episode, so
    the antagonist only ever sees attacks there; a negative logit (e.g. -4.6, p = 0.01) spreads its
    exploratory attacks over the whole episode.
    """
    from cpjax.agents.ppo.networks import BernoulliHead, CategoricalHead, GaussianHead, JointHead

    if isinstance(victim_space, DiscreteSpace):
        target = CategoricalHead(victim_space.n)
    else:
        target = GaussianHead(
            victim_space.act_dim, squash="tanh", low=victim_space.low, high=victim_space.high,
            init_log_std=init_log_std,
        )
    return JointHead((BernoulliHead(init_attack_logit), target))


# ------------------------------------------------------------------------ the trained antagonist
@flax.struct.dataclass
class AntagonistParams:
    """Traced parameters of an :class:`Antagonist` (give leaves a leading ``[B]`` for a batch)."""

    actor: Params  # the PPO actor's variables
    obs_mean: Array  # [obs_dim] observation normaliser (0 when PPO did not normalise)
    obs_std: Array  # [obs_dim] (1 when PPO did not normalise)
    budget: Array  # int32 N, for the budget features


class Antagonist:
    """A trained antagonist as a ``cpjax.types.Scheduler`` (horizon 1).

    ``decide`` returns ``AttackDecision(attack = p > 0.5, plan = [a'] ([1, act_dim] or [1]),
    score = p)`` from the deterministic policy (the modes of the Bernoulli and of the target head).
    With ``budget_obs`` (the default) the observation needs ``attack_num``, which
    ``make_episode_fn`` does not pass to ``decide``; it is read, in this order, from the keyword
    ``attacked``, or from an :class:`AttackCounter` state (which holds the decision itself), and
    otherwise ``decide`` raises a ``TypeError``.

    Args:
      actor: the PPO ``Actor`` module (torso + :func:`antagonist_head`).
      victim_space: the victim's action space.
      victim_obs_dim: the victim's observation size.
      budget_obs: whether the observation ends with :func:`budget_features`.
    """

    horizon = 1

    def __init__(self, actor: nn.Module, victim_space: ActionSpace, victim_obs_dim: int, budget_obs: bool = True):
        self.actor = actor
        self.victim_space = victim_space
        self.victim_obs_dim = int(victim_obs_dim)
        self.budget_obs = bool(budget_obs)

    def _key(self) -> tuple:
        return (self.actor, self.victim_space, self.victim_obs_dim, self.budget_obs)

    def __hash__(self) -> int:
        return hash((Antagonist,) + self._key())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Antagonist) and self._key() == other._key()

    def __repr__(self) -> str:
        return f"Antagonist(victim_obs_dim={self.victim_obs_dim}, {self.victim_space!r}, budget_obs={self.budget_obs})"

    @property
    def obs_dim(self) -> int:
        return self.victim_obs_dim + (NUM_BUDGET_FEATURES if self.budget_obs else 0)

    # -------------------------------------------------------------------------- construction
    def init(self, key: PRNGKey, budget: int = 1) -> AntagonistParams:
        """Random parameters (a template for loading)."""
        actor = self.actor.init(key, jnp.zeros((self.obs_dim,)))
        return AntagonistParams(
            actor=actor, obs_mean=jnp.zeros((self.obs_dim,)), obs_std=jnp.ones((self.obs_dim,)),
            budget=jnp.asarray(budget, jnp.int32),
        )

    def config(self) -> dict:
        """JSON-able description that :meth:`from_config` rebuilds the module from."""
        sp = self.victim_space
        space = {"kind": "discrete", "n": sp.n} if sp.discrete else {
            "kind": "box", "act_dim": sp.act_dim, "low": sp.low, "high": sp.high}
        return {
            "victim_obs_dim": self.victim_obs_dim,
            "victim_space": space,
            "actor_hidden": list(self.actor.hidden),
            "activation": self.actor.activation,
            "budget_obs": self.budget_obs,
            "init_attack_logit": float(getattr(self.actor.head.heads[0], "init_logit", 0.0)),
        }

    @classmethod
    def from_config(cls, cfg: dict) -> "Antagonist":
        from cpjax.agents.ppo.networks import Actor

        s = cfg["victim_space"]
        if s["kind"] == "discrete":
            space: ActionSpace = DiscreteSpace(int(s["n"]))
        elif s["kind"] == "box":
            space = BoxSpace(act_dim=int(s["act_dim"]), low=float(s["low"]), high=float(s["high"]))
        else:
            raise checkpoint.CheckpointError(f"unknown victim action space kind {s['kind']!r}; allowed: box, discrete")
        head = antagonist_head(space, init_attack_logit=float(cfg.get("init_attack_logit", 0.0)))
        actor = Actor(tuple(cfg["actor_hidden"]), head, cfg["activation"])
        return cls(actor, space, cfg["victim_obs_dim"], cfg["budget_obs"])

    # ------------------------------------------------------------------------------ policy
    def observation(self, params: AntagonistParams, obs: Array, attack_num: Array) -> Array:
        """``[obs_dim]``: the victim's observation (then the budget features), as in ``AttackEnv``."""
        if not self.budget_obs:
            return obs
        return jnp.concatenate([obs.astype(jnp.float32), budget_features(attack_num, params.budget)])

    def distribution(self, params: AntagonistParams, obs: Array, attack_num: Array):
        """The ``Joint((Bernoulli, target))`` distribution on the victim's observation ``[victim_obs_dim]``."""
        x = (self.observation(params, obs, attack_num) - params.obs_mean) / params.obs_std
        return self.actor.apply(params.actor, x)

    def act(self, params: AntagonistParams, obs: Array, attack_num: Array) -> AttackDecision:
        """The deterministic decision: attack iff ``p > 0.5``, target the mode of the target head."""
        dist = self.distribution(params, obs, attack_num)
        bern, target = dist.parts
        a = target.postprocess(target.mode())
        a = a.astype(jnp.int32) if self.victim_space.discrete else a.astype(jnp.float32)
        return AttackDecision(attack=bern.mode(), plan=a[None], score=bern.prob)

    # the episode driver passes ``attacked=`` (the steps attacked so far) to schedulers that say so
    wants_attack_count = True

    def decide(
        self,
        params: AntagonistParams,
        key: PRNGKey,
        env_state: PyTree,
        obs: Array,
        t: Array,
        victim_params: Params,
        attacked: Array | None = None,
    ) -> AttackDecision:
        """The ``Scheduler`` interface; see the class docstring for where ``attack_num`` comes from."""
        del key, t, victim_params
        if attacked is not None or not self.budget_obs:
            return self.act(params, obs, jnp.int32(0) if attacked is None else attacked)
        if isinstance(env_state, CountedState):
            return env_state.decision
        raise TypeError(
            "this Antagonist observes its remaining budget, but the episode driver does not pass the "
            "number of attacked steps to decide(): wrap the env in AttackCounter(env, antagonist) "
            "(cpjax.attacks.antagonist.evaluate does), or build the antagonist with budget_obs=False"
        )


# ------------------------------------------------------------------------ counting for the driver
@flax.struct.dataclass
class CountedParams:
    env: PyTree  # the inner env's params
    antagonist: AntagonistParams  # the same parameters the scheduler gets (unbatched)


@flax.struct.dataclass
class CountedState:
    env_state: PyTree  # the inner env's state
    attack_num: Array  # int32 steps attacked so far in the episode
    decision: AttackDecision  # the antagonist's decision on the current observation and count


class AttackCounter:
    """An ``Env`` wrapper that carries the antagonist's ``attack_num`` (and decision) in the state.

    ``make_episode_fn`` calls ``Scheduler.decide(params, key, env_state, obs, t, victim_params)``
    without the number of steps attacked so far, which an antagonist with ``budget_obs`` observes.
    This wrapper computes the antagonist's (deterministic) decision on every observation it returns
    and stores it in the state; :meth:`Antagonist.decide` returns that stored decision.  On ``step``
    it counts an attack iff the stored decision attacks and ``attack_num < budget``, which is
    exactly the driver's rule for a horizon-1 scheduler (``decide`` is called on every step; the
    driver attacks iff the decision attacks, the episode is alive and ``attacked < budget``), so
    ``attack_num`` equals the driver's count by construction.  Requirement: ``params.antagonist``
    (budget included) is the scheduler's parameters and ``AttackParams.budget`` equals its
    ``budget``; :func:`evaluate` builds both from one value.

    Args:
      env: the victim's env.
      antagonist: the :class:`Antagonist`.
    """

    def __init__(self, env: Env, antagonist: Antagonist):
        self.env = env
        self.antagonist = antagonist
        self.name = env.name
        self.obs_dim = env.obs_dim
        self.action_space = env.action_space

    def __hash__(self) -> int:
        return hash((AttackCounter, self.env, self.antagonist))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, AttackCounter) and (self.env, self.antagonist) == (other.env, other.antagonist)

    def __getattr__(self, name: str) -> Any:  # obs_low / obs_high etc. of the inner env
        if name in ("env", "antagonist"):
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def default_params(self) -> PyTree:
        raise ValueError("AttackCounter params need the antagonist's: use make_params(env_params, antagonist_params)")

    def make_params(self, env_params: PyTree, antagonist_params: AntagonistParams) -> CountedParams:
        return CountedParams(env=env_params, antagonist=antagonist_params)

    def observe(self, state: CountedState, params: CountedParams) -> Array:
        return self.env.observe(state.env_state, params.env)

    def reset(self, key: PRNGKey, params: CountedParams) -> tuple[Array, CountedState]:
        obs, s = self.env.reset(key, params.env)
        n = jnp.zeros((), jnp.int32)
        return obs, CountedState(s, n, self.antagonist.act(params.antagonist, obs, n))

    def step(
        self, key: PRNGKey, state: CountedState, action: Array, params: CountedParams
    ) -> tuple[Array, CountedState, Array, Array, dict]:
        attacked = state.decision.attack & (state.attack_num < params.antagonist.budget)
        obs, s, reward, done, info = self.env.step(key, state.env_state, action, params.env)
        n = state.attack_num + attacked.astype(jnp.int32)
        return obs, CountedState(s, n, self.antagonist.act(params.antagonist, obs, n)), reward, done, info


# ------------------------------------------------------------------------------ train and export
def train(config, attack_env: AttackEnv, env_params: AttackEnvParams, **kwargs):
    """Train the antagonist with ``cpjax.agents.ppo.train`` and :meth:`AttackEnv.head`.

    Args:
      config: a ``PPOConfig``.
      attack_env: the :class:`AttackEnv`.
      env_params: its ``AttackEnvParams`` (victim, budget, ...).
      **kwargs: forwarded to ``ppo.train`` (``checkpoint_path``, ``checkpoint_every``, ``resume``,
        ``progress``, ``on_call``); ``init_log_std`` and ``init_attack_logit`` go to the head
        (:func:`antagonist_head`).
    Returns:
      ``(trainer, state, history)`` as ``ppo.train``.
    """
    from cpjax.agents.ppo.train import train as ppo_train

    head = attack_env.head(kwargs.pop("init_log_std", 0.0), kwargs.pop("init_attack_logit", 0.0))
    return ppo_train(config, attack_env, env_params, head=head, **kwargs)


def train_budgets(
    config,
    attack_env: AttackEnv,
    env_params: AttackEnvParams,
    budgets: tuple[int, ...] | list[int],
    *,
    init_log_std: float = 0.0,
    init_attack_logit: float = 0.0,
    progress: bool = True,
    checkpoint_path: str | Path | None = None,
    checkpoint_every: int = 0,
    resume: bool = False,
    on_call=None,
):
    """Train one antagonist per budget N in one program: PPO's update ``vmap``-ped over the budget.

    Every budget's run is the run :func:`train` makes with the same config and seed (same initial
    parameters, same keys; only ``env_params.budget`` differs), but all of them advance in one
    jitted call over ``len(budgets) * config.num_envs`` envs, which keeps an accelerator busy where
    one budget's envs alone would not.  The budget is the only batched input (``in_axes``): the
    victim and the inner env's params are shared, not copied.

    Args:
      config: a ``PPOConfig`` (per budget: ``num_envs`` envs each).
      attack_env: the :class:`AttackEnv`.
      env_params: its ``AttackEnvParams``; its ``budget`` is replaced by each of ``budgets``.
      budgets: the N to train, each >= 1.
      init_log_std, init_attack_logit, progress, checkpoint_path, checkpoint_every, resume, on_call: as
        :func:`train` (the two ``init_`` arguments go to :func:`antagonist_head`)
        (the checkpoint holds all budgets' states; it resumes only for the same budgets).
    Returns:
      ``(trainer, state, history)``: ``state`` is a ``PPOState`` whose leaves have a leading
      ``[len(budgets)]`` axis (:func:`budget_slice` takes one out, for :func:`export_antagonist`);
      each ``history`` row holds the metrics per budget as ``<name>/n<N>``.
    """
    from cpjax.agents.common import load_train_state, save_train_state, train_resumable
    from cpjax.agents.ppo.train import make_train

    budgets = tuple(int(n) for n in budgets)
    if not budgets or min(budgets) < 1 or len(set(budgets)) != len(budgets):
        raise ValueError(f"budgets must be distinct ints >= 1, got {budgets}")
    trainer = make_train(config, attack_env, env_params, attack_env.head(init_log_std, init_attack_logit))
    fns = trainer.fns
    batched = env_params.replace(budget=jnp.asarray(budgets, jnp.int32))
    axes = jax.tree_util.tree_map(lambda _: None, env_params).replace(budget=0)
    init = jax.jit(jax.vmap(fns.init, in_axes=(None, axes)))  # one seed: every budget starts alike

    @jax.jit
    def update(state):
        state, metrics = jax.vmap(fns.update, in_axes=(0, axes))(state, batched)
        rows = {f"{k}/n{n}": v[i] for k, v in metrics.items() for i, n in enumerate(budgets)}
        return state, {**rows, "last_return": jnp.nanmean(metrics["last_return"], axis=0)}  # the bar's figure

    algo = "ppo-antagonist-budgets-" + "-".join(map(str, budgets))

    def save(state):
        it = int(state.iteration[0])
        save_train_state(checkpoint_path, state, algo=algo, env_name=attack_env.name, config=config,
                         extra={"budgets": list(budgets), "iteration": it, "env_steps": it * config.steps_per_iter})

    def load():
        return load_train_state(checkpoint_path, lambda: init(jax.random.key(config.seed), batched), algo=algo,
                                env_name=attack_env.name, config=config)[0]

    state, history = train_resumable(
        update, lambda: init(jax.random.key(config.seed), batched), load, save,
        checkpoint_path=checkpoint_path, checkpoint_every=checkpoint_every, resume=resume, on_call=on_call,
        iteration=lambda s: int(s.iteration[0]), num_iters=config.num_iters, iters_per_call=config.iters_per_call,
        steps_per_iter=config.steps_per_iter, progress=progress,
        desc=f"antagonists {attack_env.env.name} N={','.join(map(str, budgets))}",
    )
    return trainer, state, history


def budget_slice(state: PyTree, i: int) -> PyTree:
    """Budget ``i``'s state (by position in ``budgets``) out of :func:`train_budgets`' batched state."""
    return jax.tree_util.tree_map(lambda x: x[i], state)


def stack_params(params: list[AntagonistParams]) -> AntagonistParams:
    """Several antagonists' parameters (same structure) stacked on a leading axis, for :func:`evaluate_budgets`."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *params)


def export_antagonist(trainer, state, budget: int | Array | None = None) -> tuple[Antagonist, AntagonistParams]:
    """The trained PPO actor as an :class:`Antagonist` and its parameters.

    Args:
      trainer: the ``PPOTrainer`` of an :class:`AttackEnv`.
      state: its ``PPOState``.
      budget: N for the budget features (default: the trainer's ``env_params.budget``).
    """
    aenv = trainer.env
    if not isinstance(aenv, AttackEnv):
        raise TypeError(f"export_antagonist needs a trainer of an AttackEnv, got env {aenv!r}")
    cfg = trainer.config
    ant = Antagonist(trainer.networks.actor, aenv.victim_space, aenv.env.obs_dim, aenv.budget_obs)
    budget = trainer.env_params.budget if budget is None else budget
    stats = state.obs_stats
    d = aenv.obs_dim
    params = AntagonistParams(
        actor=jax.tree_util.tree_map(jnp.asarray, state.params["actor"]),
        obs_mean=jnp.asarray(stats.mean) if cfg.normalize_obs else jnp.zeros((d,)),
        obs_std=jnp.asarray(stats.std) if cfg.normalize_obs else jnp.ones((d,)),
        budget=jnp.asarray(budget, jnp.int32),
    )
    return ant, params


def save_antagonist(path: str | Path, antagonist: Antagonist, params: AntagonistParams, **manifest: Any) -> None:
    """Save ``NAME.msgpack`` + ``NAME.json``; the manifest holds what rebuilds the antagonist."""
    checkpoint.save(path, params, {**manifest, "kind": "antagonist", "antagonist": antagonist.config(),
                                   "budget": int(params.budget)})


def load_antagonist(path: str | Path, env: Env | None = None) -> tuple[Antagonist, AntagonistParams, dict]:
    """Load an antagonist saved by :func:`save_antagonist`.

    Args:
      path: ``NAME`` or ``NAME.msgpack``.
      env: if given, the victim env it must have been trained for (name and observation size).
    Raises:
      cpjax.checkpoint.CheckpointError: not an antagonist, another env, or mismatched arrays.
    """
    manifest = checkpoint.load_manifest(path)
    if manifest.get("kind") != "antagonist":
        raise checkpoint.CheckpointError(f"{path} is not an antagonist checkpoint (kind={manifest.get('kind')!r})")
    ant = Antagonist.from_config(manifest["antagonist"])
    if env is not None:
        if manifest.get("env") is not None and manifest["env"] != env.name:
            raise checkpoint.CheckpointError(f"antagonist {path} was trained on env={manifest['env']!r}, not {env.name!r}")
        if ant.victim_obs_dim != env.obs_dim or ant.victim_space != env.action_space:
            raise checkpoint.CheckpointError(
                f"antagonist {path} expects obs_dim={ant.victim_obs_dim}, {ant.victim_space!r}; env {env.name} "
                f"has obs_dim={env.obs_dim}, {env.action_space!r}"
            )
    template = ant.init(jax.random.key(0), manifest.get("budget", 1))
    params, manifest = checkpoint.load(path, template)
    params = jax.tree_util.tree_map(lambda t, x: jnp.asarray(x, jnp.asarray(t).dtype), template, params)
    return ant, params, manifest


# ------------------------------------------------------------------------------------ evaluation
@functools.lru_cache(maxsize=16)
def _runner(cfg: EpisodeConfig, env: AttackCounter, policy: Policy, antagonist: Antagonist, perturbation):
    return jax.jit(make_episode_fn(cfg, env, policy, antagonist, perturbation))


def evaluate(
    antagonist: Antagonist,
    params: AntagonistParams,
    env: Env,
    env_params: PyTree,
    policy: Policy,
    victim_params: Params,
    *,
    seeds: int = 20,
    max_steps: int | None = None,
    budget: int | None = None,
    perturbation: Perturbation | None = None,
    perturb_hyper: PyTree = None,
    record: bool = False,
) -> tuple[EpisodeMetrics, Any]:
    """Attacked episodes (seeds ``0..seeds-1``) through ``make_episode_fn``.

    Force mode if ``perturbation`` is None (``a'`` imposed), else the perturbation (C&W) in the loop.
    ``budget=0`` gives the unattacked reference through the same compiled function.

    Returns:
      ``(EpisodeMetrics with [seeds] numpy leaves, trace or None)``.
    """
    max_steps = max_steps or int(getattr(env_params, "max_steps", 1000))
    budget = int(params.budget) if budget is None else int(budget)
    params = params.replace(budget=jnp.asarray(budget, jnp.int32))
    counted = AttackCounter(env, antagonist)
    cfg = EpisodeConfig(max_steps=max_steps, force=perturbation is None, record=record)
    run = _runner(cfg, counted, policy, antagonist, perturbation)
    m, trace = run(_seed_keys(seeds), *_episode_inputs(counted, env_params, params, victim_params, seeds,
                                                       perturbation, perturb_hyper))
    return jax.device_get(m), (jax.device_get(trace) if record else None)


def _seed_keys(seeds: int) -> Array:
    return jax.vmap(jax.random.key)(jnp.arange(seeds))


def _episode_inputs(counted: AttackCounter, env_params: PyTree, params: AntagonistParams, victim_params: Params,
                    seeds: int, perturbation: Perturbation | None, perturb_hyper: PyTree):
    """``(env params, victim params, AttackParams)`` of ``make_episode_fn`` for ``seeds`` episodes of one
    antagonist, run with its own ``params.budget``."""
    bcast = lambda tree: jax.tree_util.tree_map(  # noqa: E731
        lambda x: jnp.broadcast_to(jnp.asarray(x), (seeds,) + jnp.shape(x)), tree
    )
    hyper = jnp.zeros((seeds,)) if perturbation is None else bcast(perturb_hyper)
    ap = AttackParams(scheduler=bcast(params), perturb=hyper, budget=jnp.full((seeds,), params.budget, jnp.int32))
    return counted.make_params(env_params, params), victim_params, ap


@functools.lru_cache(maxsize=16)
def _runner_budgets(cfg: EpisodeConfig, env: AttackCounter, policy: Policy, antagonist: Antagonist, perturbation):
    return jax.jit(jax.vmap(make_episode_fn(cfg, env, policy, antagonist, perturbation), in_axes=(None, 0, None, 0)))


def evaluate_budgets(
    antagonist: Antagonist,
    params: AntagonistParams,
    env: Env,
    env_params: PyTree,
    policy: Policy,
    victim_params: Params,
    *,
    seeds: int = 20,
    max_steps: int | None = None,
    perturbation: Perturbation | None = None,
    perturb_hyper: PyTree = None,
) -> EpisodeMetrics:
    """:func:`evaluate` for K antagonists at once (one per budget), in one jitted call.

    Args:
      params: ``AntagonistParams`` with a leading ``[K]`` axis (``params.budget`` ``[K]``: each
        antagonist is run with its own budget), e.g. stacked from :func:`train_budgets`' export.
      the rest: as :func:`evaluate` (the same seeds ``0..seeds-1`` for every antagonist).
    Returns:
      ``EpisodeMetrics`` with ``[K, seeds]`` numpy leaves; row k equals ``evaluate`` of antagonist k
      (the episode driver ``vmap``-ped over the antagonists: under it the driver's ``lax.cond``
      around the perturbation becomes a select, so C&W runs on every step of every episode).
    """
    max_steps = max_steps or int(getattr(env_params, "max_steps", 1000))
    counted = AttackCounter(env, antagonist)
    cfg = EpisodeConfig(max_steps=max_steps, force=perturbation is None, record=False)
    run = _runner_budgets(cfg, counted, policy, antagonist, perturbation)
    counted_params, _, attack_params = jax.vmap(
        lambda p: _episode_inputs(counted, env_params, p, None, seeds, perturbation, perturb_hyper)
    )(params)
    m, _ = run(_seed_keys(seeds), counted_params, victim_params, attack_params)
    return jax.device_get(m)


def summarize(m: EpisodeMetrics) -> dict:
    """Mean return with a 95% CI, attacked steps, crashes, C&W success and L2 of a batch of episodes."""
    ret = np.asarray(m.ret, float)
    att = np.asarray(m.attacked)
    n_att = int(att.sum())
    ci = float(1.96 * ret.std(ddof=1) / math.sqrt(len(ret))) if len(ret) > 1 else 0.0
    return {
        "return_mean": float(ret.mean()), "return_ci95": ci, "return_std": float(ret.std()),
        "returns": ret.tolist(), "steps_mean": float(np.mean(m.steps)),
        "attacked_mean": float(att.mean()), "crashed": int(np.sum(m.crashed)), "episodes": len(ret),
        "perturb_success_rate": float(np.sum(m.perturb_success)) / n_att if n_att else None,
        "l2_mean": float(np.sum(m.l2_sum)) / n_att if n_att else None,
        "linf_max": float(np.max(m.linf_max)) if len(ret) else None,
        "first_attack_mean": float(np.mean(np.asarray(m.first_attack)[att > 0])) if n_att else None,
    }
