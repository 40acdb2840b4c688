"""The protocols every swappable part of cpjax implements.

Conventions used throughout the package:

* Everything is written for ONE instance (one state, one observation, one candidate) and batched
  with ``jax.vmap`` at the edge.
* Observations are flat float vectors ``[obs_dim]``.
* Actions are either continuous ``[act_dim]`` float vectors in ``[low, high]`` (``BoxSpace``) or a
  scalar int32 index (``DiscreteSpace``).  An N-step candidate attack sequence is therefore
  ``[N, act_dim]`` or ``[N]``.
* Anything that changes compiled shapes (N, M, K, hidden sizes) is static; anything a user sweeps
  (thresholds, budgets, C&W constants, parameters) is a traced argument.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any, Callable, ClassVar, NamedTuple, Protocol, runtime_checkable

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array
PRNGKey = jax.Array
Params = Any
PyTree = Any


# ------------------------------------------------------------------------------ static values
@dataclasses.dataclass(frozen=True)
class StaticArray:
    """A numpy array as a static (hashable, comparable) value: equal iff dtype, shape and bytes are.

    For configuration that holds a table (an action set, say) and must be a static ``jit`` argument:
    two equal tables share a compilation, two tables that differ in one bit never collide.
    ``StaticArray.of(x)`` wraps; ``.array`` is a read-only view.
    """

    data: bytes = dataclasses.field(repr=False)
    shape: tuple[int, ...]
    dtype: str

    @classmethod
    def of(cls, x: Any) -> "StaticArray":
        x = np.ascontiguousarray(x)
        return cls(x.tobytes(), tuple(int(n) for n in x.shape), x.dtype.str)

    @property
    def array(self) -> np.ndarray:
        return np.frombuffer(self.data, np.dtype(self.dtype)).reshape(self.shape)


# ----------------------------------------------------------------------------------- action spaces
@flax.struct.dataclass
class BoxSpace:
    """A continuous action box ``[low, high]^act_dim``."""

    act_dim: int = flax.struct.field(pytree_node=False)
    low: float = flax.struct.field(pytree_node=False, default=-1.0)
    high: float = flax.struct.field(pytree_node=False, default=1.0)

    @property
    def discrete(self) -> bool:
        return False

    @property
    def shape(self) -> tuple[int, ...]:
        return (self.act_dim,)

    def sample(self, key: PRNGKey) -> Array:
        return jax.random.uniform(key, self.shape, minval=self.low, maxval=self.high)

    def clip(self, action: Array) -> Array:
        return jnp.clip(action, self.low, self.high)


@flax.struct.dataclass
class DiscreteSpace:
    """``n`` discrete actions; an action is a scalar int32 index."""

    n: int = flax.struct.field(pytree_node=False)

    @property
    def discrete(self) -> bool:
        return True

    @property
    def shape(self) -> tuple[int, ...]:
        return ()

    def sample(self, key: PRNGKey) -> Array:
        return jax.random.randint(key, (), 0, self.n, dtype=jnp.int32)

    def clip(self, action: Array) -> Array:
        return jnp.clip(action, 0, self.n - 1).astype(jnp.int32)


ActionSpace = BoxSpace | DiscreteSpace


# ------------------------------------------------------------------------------------ environments
class StepResult(NamedTuple):
    obs: Array
    state: PyTree
    reward: Array
    done: Array
    info: dict


@runtime_checkable
class Env(Protocol):
    """A pure, unbatched environment in the gymnax style.

    ``reset(key, params) -> (obs, state)`` and
    ``step(key, state, action, params) -> (obs, state, reward, done, info)``.
    The state is a pytree (a ``flax.struct.dataclass``), so it can be copied ("forked") K times by
    broadcasting, which is what the simulator predictor of the Critical Point attack does.
    """

    name: str
    obs_dim: int
    action_space: ActionSpace

    @property
    def default_params(self) -> PyTree: ...

    def reset(self, key: PRNGKey, params: PyTree) -> tuple[Array, PyTree]: ...

    def step(
        self, key: PRNGKey, state: PyTree, action: Array, params: PyTree
    ) -> tuple[Array, PyTree, Array, Array, dict]: ...

    def observe(self, state: PyTree, params: PyTree) -> Array: ...


# ------------------------------------------------------------------------------------------ policy
@runtime_checkable
class Policy(Protocol):
    """A victim (or any) deterministic policy, as the attacker sees it.

    ``output`` is the raw network output the perturbation attacks: logits ``[n]`` for a discrete
    policy, the action ``[act_dim]`` (already squashed into the box) for a continuous one.
    ``act`` is the action the agent takes: ``argmax(logits)`` or ``output``.
    """

    action_space: ActionSpace

    def output(self, params: Params, obs: Array) -> Array: ...

    def act(self, params: Params, obs: Array) -> Array: ...


# --------------------------------------------------------------------------------------- predictors
@runtime_checkable
class Predictor(Protocol):
    """What the Critical Point attack rolls forward: the learned model P(s, a) -> s' or the simulator.

    A predictor works on its own *planning state* ``z``: the observation for a learned model, the
    full environment state for the simulator.  ``params`` is the model's parameters or the env's.
    """

    def init(self, params: Params, env_state: PyTree, obs: Array) -> PyTree: ...

    def step(self, params: Params, z: PyTree, action: Array) -> PyTree: ...

    def observe(self, params: Params, z: PyTree) -> Array: ...


@runtime_checkable
class Divergence(Protocol):
    """T(s): a scalar that grows as the agent approaches the least favourable state.

    Takes an observation ``[obs_dim]``, returns a scalar.  One with ``reads_state = True`` takes the
    predictor's planning state instead (``cpjax.divergences.return_drop``: a simulator fork's return).
    """

    def __call__(self, obs: Array) -> Array: ...


# ----------------------------------------------------------------------------------------- planners
Objective = Callable[[Array], Array]
"""``objective(seq) -> DAM``: the Critical Point damage of one candidate ``[N, *action_shape]``.

Built by the attack at each decision from the *traced* predictor and victim parameters and the
current planning state, so a planner that calls it always scores with the values being swept.  It is
differentiable in ``seq`` wherever the predictor, the victim and T are (the learned model; the
simulator where its physics are).  Vmap it to score a population.
"""


class Scored(NamedTuple):
    """Candidates a planner has already scored: the attack reduces over ``dams`` and rolls nothing out.

    ``candidates: [K, N, *action_shape]`` and ``dams: [K]`` (``objective`` of each row), where K is the
    planner's ``num_candidates``.  The ``first`` selection rule reads them in row order.
    """

    candidates: Array
    dams: Array


@runtime_checkable
class Planner(Protocol):
    """Proposes candidate N-step attack sequences for the Critical Point attack.

    ``num_candidates`` (K) and ``horizon`` (N) are static.  At every decision the attack calls
    ``prepare(key, z, objective)`` once, with the planning state ``z`` and the ``Objective`` (the DAM
    of one sequence).  What ``prepare`` returns decides what happens next:

    * any pytree (a *lazy* planner: ``Enumerate``, ``RandomShooting``): the attack asks
      ``candidate(prepared, i)`` for the i-th sequence ``[N, *action_shape]``, one index at a time,
      and scores the K sequences itself in memory-bounded chunks, never holding them all;
    * a ``Scored`` (an *iterative* planner: ``CEM``, ``GradientPlanner``, a user's own): the planner
      has searched with ``objective`` and hands back its K scored sequences; the attack selects among
      them without re-scoring, and ``candidate`` is not called.

    Lazy planners may ignore ``objective`` (and ``z``); ``objective`` defaults to ``None`` so that
    analysis code can ask for the candidates alone.

    ``protocol_version`` names the version of this protocol a planner was written for
    (:data:`PLANNER_PROTOCOL`; version 1's ``prepare(key, z)`` had no objective).  A planner may leave
    it out (its ``prepare``'s signature is then all that is checked); :func:`check_planner`, called by
    the attack's constructor, refuses another version and a ``prepare`` that cannot take
    ``(key, z, objective)``.
    """

    protocol_version: ClassVar[int]
    num_candidates: int
    horizon: int

    def prepare(self, key: PRNGKey, z: PyTree, objective: Objective | None = None) -> PyTree | Scored: ...

    def candidate(self, prepared: PyTree, i: Array) -> Array: ...


PLANNER_PROTOCOL = 2  # prepare(key, z, objective=None): the planner receives the attack's objective


def check_planner(planner: Any) -> None:
    """Refuse, in one line, a planner written for another version of :class:`Planner`.

    Raises:
      ValueError: its ``protocol_version`` is not :data:`PLANNER_PROTOCOL`, or its ``prepare`` cannot be
        called as ``prepare(key, z, objective)`` (version 1's ``prepare(key, z)``).
    """
    name = type(planner).__name__
    version = getattr(planner, "protocol_version", PLANNER_PROTOCOL)
    if version != PLANNER_PROTOCOL:
        raise ValueError(f"planner {name} has protocol_version={version!r}; this cpjax takes version {PLANNER_PROTOCOL}: "
                         "prepare(key, z, objective=None) (cpjax.types.Planner)")
    prepare = getattr(planner, "prepare", None)
    if not callable(prepare):
        raise ValueError(f"planner {name} has no prepare(key, z, objective=None) (cpjax.types.Planner)")
    try:
        inspect.signature(prepare).bind(None, None, None)
    except TypeError:
        raise ValueError(f"planner {name}.prepare{inspect.signature(prepare)} is version 1's prepare(key, z); "
                         f"version {PLANNER_PROTOCOL} planners take prepare(key, z, objective=None) (cpjax.types.Planner)") from None
    except ValueError:  # a builtin without a signature: nothing to check
        pass


# ------------------------------------------------------------------------------------ perturbations
class PerturbationResult(NamedTuple):
    adv_obs: Array  # [obs_dim] the perturbed observation the victim sees
    success: Array  # bool: the victim's output reaches the target
    l2: Array  # ||dx||_2 of the perturbation dx = adv_obs - obs
    linf: Array  # ||dx||_inf


@runtime_checkable
class Perturbation(Protocol):
    """How-to-attack: finds a perturbation ``dx`` so that the victim's policy outputs ``target`` on ``obs + dx``.

    ``hyper`` holds the traced hyper-parameters (e.g. the C&W constant, step size, budget).
    """

    def __call__(
        self, policy_params: Params, obs: Array, target: Array, hyper: PyTree
    ) -> PerturbationResult: ...


# ------------------------------------------------------------------------------- when-to-attack
class AttackDecision(NamedTuple):
    attack: Array  # bool scalar: start an N-step attack now
    plan: Array  # [N, *action_shape]: the target actions forced on the victim for the next N steps
    score: Array  # scalar: the criterion behind the decision (DAM, action preference c, p, ...)


@runtime_checkable
class Scheduler(Protocol):
    """When-to-attack and which action: Critical Point, antagonist, strategically-timed, uniform, random.

    ``horizon`` (N, static) is the length of the plan a decision commits to.  ``decide`` is called by
    the attacked-episode driver on every step where no plan is in progress and the budget allows.

    Args of ``decide``:
      params: the scheduler's traced parameters (e.g. ``{"delta": Δ}`` for CP).
      key: a PRNG key.
      env_state: the true environment state (unbatched).
      obs: ``[obs_dim]`` the clean observation.
      t: int32 scalar, the step index in the episode.
      victim_params: the victim's policy parameters (the scheduler may query the victim).
    """

    horizon: int

    def decide(
        self,
        params: PyTree,
        key: PRNGKey,
        env_state: PyTree,
        obs: Array,
        t: Array,
        victim_params: Params,
    ) -> AttackDecision: ...
