"""When-to-attack baselines as ``Scheduler``s: strategically-timed, uniform, random, every step.

Sun et al. (AAAI 2020) compare their Critical Point and Antagonist attacks with the
strategically-timed attack; the other rules here are simpler references that do not look ahead:

* ``StrategicallyTimed`` (Lin et al., IJCAI 2017): attack when the victim's action preference
  ``c(s) = max_a pi(a|s) - min_a pi(a|s)`` exceeds ``beta``, towards its least-preferred action.
  Defined for discrete policies only (``pi`` = softmax of the logits, or of ``Q / T`` for a
  DQN-style victim); Sun et al. state that it cannot attack continuous-action agents.
* ``Uniform``: attack every ``k``-th step (``t % k == 0``).
* ``RandomTiming``: attack with probability ``p`` at each step.
* ``EveryStep``: attack at every step (Huang et al., 2017, typically with ``FGSM``).

The last three do not choose the target action themselves; a static ``target`` rule does:

* discrete: ``"least_preferred"`` (argmin of the logits, the default) or ``"random_other"`` (a
  uniformly random action different from the victim's greedy one);
* continuous: ``"opposite"`` (the default: each coordinate steered hard to the other end of the
  box, ``low`` where the victim's action is above the box centre, else ``high``; ``-sign(a) * high``
  for a symmetric box) or ``"random"`` (uniform in the action box).

Every scheduler is written for one state; ``decide`` returns an ``AttackDecision`` whose plan is
``[N, *action_shape]``.  Its traced parameters are a dict (``{"beta": ...}``, ``{"k": ...}``,
``{"p": ...}``); ``make_params`` builds and validates one.
"""

from __future__ import annotations

import dataclasses
import numbers
from typing import Any, ClassVar, Literal

import flax.struct
import jax
import jax.numpy as jnp

from cpjax.types import (
    Array,
    AttackDecision,
    BoxSpace,
    DiscreteSpace,
    Params,
    Policy,
    PRNGKey,
    PyTree,
)

TargetRule = Literal["least_preferred", "random_other", "opposite", "random"]
DISCRETE_RULES: tuple[str, ...] = ("least_preferred", "random_other")
CONTINUOUS_RULES: tuple[str, ...] = ("opposite", "random")


def _check_space(policy: Policy, who: str) -> None:
    space = getattr(policy, "action_space", None)
    if not isinstance(space, (BoxSpace, DiscreteSpace)):
        raise TypeError(
            f"{who} needs a policy with a BoxSpace or DiscreteSpace action_space, got {space!r}."
        )


def _check_horizon(horizon: int, who: str) -> None:
    if not (isinstance(horizon, int) and horizon >= 1):
        raise ValueError(f"{who}: horizon must be an int >= 1, got {horizon!r}.")


def resolve_target_rule(policy: Policy, rule: str | None) -> str:
    """Validate a target rule against the policy's action space (``None``: the space's default).

    Raises:
      ValueError: naming the rule and the rules allowed for this action space.
    """
    discrete = isinstance(policy.action_space, DiscreteSpace)
    allowed = DISCRETE_RULES if discrete else CONTINUOUS_RULES
    if rule is None:
        return allowed[0]
    if rule not in allowed:
        raise ValueError(
            f"target rule {rule!r} does not apply to action space {policy.action_space!r}; "
            f"allowed: {', '.join(map(repr, allowed))}."
        )
    return rule


def target_plan(
    rule: str, policy: Policy, victim_params: Params, obs: Array, key: PRNGKey, horizon: int
) -> Array:
    """The target actions of an ``horizon``-step plan, chosen by a target rule from ``obs``.

    Deterministic rules repeat one target; random rules draw ``horizon`` independent targets.

    Args:
      rule: one of ``DISCRETE_RULES`` / ``CONTINUOUS_RULES`` (validated by the caller).
      policy: the victim.
      victim_params: the victim's parameters.
      obs: [obs_dim] the clean observation.
      key: a PRNG key (used by the random rules only).
      horizon: N, static.

    Returns:
      [N] int32 (discrete) or [N, act_dim] (continuous) target actions.
    """
    out = policy.output(victim_params, obs)
    space = policy.action_space
    if rule == "least_preferred":
        return jnp.full((horizon,), jnp.argmin(out), jnp.int32)
    if rule == "random_other":
        r = jax.random.randint(key, (horizon,), 0, space.n - 1, dtype=jnp.int32)
        return r + (r >= jnp.argmax(out)).astype(jnp.int32)
    if rule == "opposite":
        mid = 0.5 * (space.low + space.high)
        extreme = jnp.where(out > mid, space.low, space.high).astype(out.dtype)
        return jnp.broadcast_to(extreme, (horizon, space.act_dim))
    if rule == "random":
        return jax.vmap(space.sample)(jax.random.split(key, horizon))
    raise ValueError(f"unknown target rule {rule!r}.")


def action_preference(logits: Array, temperature: float | Array = 1.0) -> Array:
    """Lin et al.'s action preference ``c(s) = max_a pi(a|s) - min_a pi(a|s)``.

    Args:
      logits: [n] logits (or Q-values of a DQN-style victim).
      temperature: ``pi = softmax(logits / temperature)``.

    Returns:
      scalar in ``[0, 1)``.
    """
    p = jax.nn.softmax(logits / temperature)
    return jnp.max(p) - jnp.min(p)


# ----------------------------------------------------------------------------- the schedulers
# Each scheduler is a frozen dataclass of its static configuration (the victim, the horizon, the
# target rule, ...): equal configurations are equal and hash alike, so they can be a static ``jit``
# argument and share its compilation; schedulers of different classes never compare equal.
@dataclasses.dataclass(frozen=True)
class StrategicallyTimed:
    """Lin et al.'s strategically-timed attack; satisfies ``cpjax.types.Scheduler``.

    Attacks when ``c(s) > params["beta"]`` with the least-preferred action (``argmin`` of the
    logits) as target; N = 1.  ``score`` is ``c(s)``.

    Args:
      policy: the victim; must have a ``DiscreteSpace`` action space.
      temperature: static softmax temperature (for Q-values of a DQN-style victim).

    Raises:
      ValueError: for a continuous (``BoxSpace``) policy, for which ST is undefined.
    """

    policy: Policy
    temperature: float = 1.0
    horizon: ClassVar[int] = 1

    def __post_init__(self):
        _check_space(self.policy, "StrategicallyTimed")
        if not isinstance(self.policy.action_space, DiscreteSpace):
            raise ValueError(
                "StrategicallyTimed (Lin et al. 2017) is defined for discrete action spaces only; "
                f"got action space {self.policy.action_space!r}.  Its action preference needs a "
                "distribution over finitely many actions; use Uniform, RandomTiming or the "
                "Critical Point attack for continuous policies."
            )
        if not self.temperature > 0:
            raise ValueError(f"StrategicallyTimed: temperature must be > 0, got {self.temperature!r}.")
        object.__setattr__(self, "temperature", float(self.temperature))

    @staticmethod
    def make_params(beta: float = 0.5) -> dict[str, Array]:
        """``{"beta": beta}`` with ``beta`` in ``[0, 1]`` (the threshold on ``c(s)``)."""
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"StrategicallyTimed: beta must be in [0, 1], got {beta!r}.")
        return {"beta": jnp.asarray(beta, jnp.float32)}

    def decide(
        self,
        params: PyTree,
        key: PRNGKey,
        env_state: PyTree,
        obs: Array,
        t: Array,
        victim_params: Params,
    ) -> AttackDecision:
        """Attack iff ``c(obs) > beta``; plan ``[1]`` = the least-preferred action."""
        del key, env_state, t
        logits = self.policy.output(victim_params, obs)
        c = action_preference(logits, self.temperature)
        plan = jnp.full((1,), jnp.argmin(logits), jnp.int32)
        return AttackDecision(attack=c > params["beta"], plan=plan, score=c)


@dataclasses.dataclass(frozen=True)
class _RuleBaseline:
    """A timing rule plus a static target rule (``None``: the action space's default, resolved here)."""

    policy: Policy
    target: TargetRule | None = None
    horizon: int = 1

    def __post_init__(self):
        who = type(self).__name__
        _check_space(self.policy, who)
        _check_horizon(self.horizon, who)
        object.__setattr__(self, "target", resolve_target_rule(self.policy, self.target))

    def _plan(self, key: PRNGKey, obs: Array, victim_params: Params) -> Array:
        return target_plan(self.target, self.policy, victim_params, obs, key, self.horizon)


class Uniform(_RuleBaseline):
    """Attack every ``k``-th step of the episode (``t % k == 0``); satisfies ``Scheduler``.

    ``params["k"]`` is a traced int (values below 1 act as 1).  ``score`` is 1.0 on attack steps.

    Args:
      policy: the victim.
      target: the static target rule (default: ``"least_preferred"`` / ``"opposite"``).
      horizon: N, the plan length (static).
    """

    @staticmethod
    def make_params(k: int = 10) -> dict[str, Array]:
        """``{"k": k}`` with an int ``k >= 1``."""
        if isinstance(k, bool) or not isinstance(k, numbers.Integral) or k < 1:
            raise ValueError(f"Uniform: k must be an int >= 1, got {k!r}.")
        return {"k": jnp.asarray(k, jnp.int32)}

    def decide(
        self,
        params: PyTree,
        key: PRNGKey,
        env_state: PyTree,
        obs: Array,
        t: Array,
        victim_params: Params,
    ) -> AttackDecision:
        """Attack iff ``t % k == 0``."""
        del env_state
        k = jnp.maximum(jnp.asarray(params["k"], jnp.int32), 1)
        attack = jnp.asarray(t, jnp.int32) % k == 0
        plan = self._plan(key, obs, victim_params)
        return AttackDecision(attack, plan, attack.astype(jnp.float32))


class RandomTiming(_RuleBaseline):
    """Attack with probability ``params["p"]`` at each step; satisfies ``Scheduler``.

    ``score`` is the uniform draw ``u`` (attack iff ``u < p``).

    Args:
      policy: the victim.
      target: the static target rule (default: ``"least_preferred"`` / ``"opposite"``).
      horizon: N, the plan length (static).
    """

    @staticmethod
    def make_params(p: float = 0.1) -> dict[str, Array]:
        """``{"p": p}`` with ``p`` in ``[0, 1]``."""
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"RandomTiming: p must be in [0, 1], got {p!r}.")
        return {"p": jnp.asarray(p, jnp.float32)}

    def decide(
        self,
        params: PyTree,
        key: PRNGKey,
        env_state: PyTree,
        obs: Array,
        t: Array,
        victim_params: Params,
    ) -> AttackDecision:
        """Attack iff a uniform draw is below ``p``."""
        del env_state, t
        k_time, k_target = jax.random.split(key)
        u = jax.random.uniform(k_time)
        return AttackDecision(u < params["p"], self._plan(k_target, obs, victim_params), u)


class EveryStep(_RuleBaseline):
    """Attack at every step (Huang et al. 2017); satisfies ``Scheduler``.  ``params`` is unused.

    Args:
      policy: the victim.
      target: the static target rule (default: ``"least_preferred"`` / ``"opposite"``); an
        untargeted perturbation such as ``FGSM(targeted=False)`` ignores it.
      horizon: N, the plan length (static).
    """

    @staticmethod
    def make_params() -> dict[str, Array]:
        """``{}``: no parameters."""
        return {}

    def decide(
        self,
        params: PyTree,
        key: PRNGKey,
        env_state: PyTree,
        obs: Array,
        t: Array,
        victim_params: Params,
    ) -> AttackDecision:
        """Always attack."""
        del params, env_state, t
        return AttackDecision(
            jnp.asarray(True), self._plan(key, obs, victim_params), jnp.asarray(1.0, jnp.float32)
        )


# ------------------------------------------------------------------------ the matched control
def matched_starts(key: PRNGKey, count: Array, length: Array, horizon: int, max_steps: int) -> Array:
    """Uniformly random attack times for one episode of a matched random-timing control.

    ``ceil(count / horizon)`` plan starts are drawn without replacement from the slots
    ``0, N, 2N, ...`` below ``length`` (so N-step plans never overlap), uniformly over the episode.

    Args:
      key: a PRNG key.
      count: int32 scalar, attacked steps to place (the attack's count in this episode).
      length: int32 scalar, the episode's length (steps) the times are drawn from.
      horizon: N, static.
      max_steps: the episode's step limit, static.
    Returns:
      [max_steps] bool: True at the steps where a plan starts.
    """
    slots = max_steps // horizon
    valid = jnp.arange(slots) < jnp.maximum(length, 1) // horizon
    u = jnp.where(valid, jax.random.uniform(key, (slots,)), jnp.inf)
    rank = jnp.argsort(jnp.argsort(u))
    starts_wanted = (jnp.asarray(count, jnp.int32) + horizon - 1) // horizon
    chosen = valid & (rank < starts_wanted)
    mask = jnp.zeros((max_steps,), bool)
    return mask.at[jnp.arange(slots) * horizon].set(chosen)


def block_starts(key: PRNGKey, count: Array, length: Array, horizon: int, max_steps: int) -> Array:
    """Attack times of a matched *consecutive-block* control: the same count, back to back.

    ``ceil(count / horizon)`` plans start at ``b, b + N, b + 2N, ...`` (so ``count`` attacked steps in
    a row), with the block's first step ``b`` uniform over the times at which the whole block fits
    before ``length``.  Args and return as ``matched_starts``.
    """
    n_plans = (jnp.asarray(count, jnp.int32) + horizon - 1) // horizon
    latest = jnp.maximum(jnp.maximum(length, 1) - n_plans * horizon, 0)
    first = jax.random.randint(key, (), 0, latest + 1)
    t = jnp.arange(max_steps)
    return (t >= first) & (t < first + n_plans * horizon) & ((t - first) % horizon == 0)


def first_starts(key: PRNGKey, count: Array, length: Array, horizon: int, max_steps: int) -> Array:
    """Attack times of the "first steps of the window" rule: the same count, at ``t = 0, 1, ...``.

    ``key`` and ``length`` are unused (the same signature as ``matched_starts``)."""
    del key, length
    n_plans = (jnp.asarray(count, jnp.int32) + horizon - 1) // horizon
    t = jnp.arange(max_steps)
    return (t < n_plans * horizon) & (t % horizon == 0)


CONTROL_TIMINGS = {"random": matched_starts, "block": block_starts, "first": first_starts}
"""The matched controls' timing rules by name: each ``(key, count, length, horizon, max_steps) ->
[max_steps] bool`` plan starts, the attack's count per episode, the attack's own target rule."""


@flax.struct.dataclass
class MatchedTiming:
    """The matched random-timing control of a scheduler; satisfies ``cpjax.types.Scheduler``.

    It attacks exactly at the given start steps and takes its targets from ``inner``'s plan there
    (the same target rule as the attack it controls: CP's argmax-DAM plan, the antagonist's a', a
    baseline's rule), ignoring ``inner``'s own decision to attack.  With the attack's per-episode
    count as the budget and ``matched_starts`` times, it differs from the attack only in *when*.

    ``params`` is ``{"inner": inner's params, "starts": [max_steps] bool}``.  ``gate`` tells the
    episode driver on which steps a decision can start an attack, so the inner scheduler (K
    candidate rollouts for CP) runs only there.
    """

    inner: Any = flax.struct.field(pytree_node=False)

    @property
    def horizon(self) -> int:
        return self.inner.horizon

    @property
    def wants_attack_count(self) -> bool:
        return bool(getattr(self.inner, "wants_attack_count", False))

    @staticmethod
    def make_params(inner_params: PyTree, starts: Array) -> dict:
        return {"inner": inner_params, "starts": jnp.asarray(starts, bool)}

    def gate(self, params: PyTree, t: Array) -> Array:
        starts = params["starts"]
        return starts[jnp.clip(t, 0, starts.shape[-1] - 1)]

    def decide(self, params, key, env_state, obs, t, victim_params, **kw) -> AttackDecision:
        dec = self.inner.decide(params["inner"], key, env_state, obs, t, victim_params, **kw)
        return AttackDecision(self.gate(params, t), dec.plan, dec.score)
