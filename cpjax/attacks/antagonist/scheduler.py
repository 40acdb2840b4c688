"""The trained antagonist as a ``cpjax.types.Scheduler``, and its checkpoint.

``decide`` returns ``attack = p > 0.5`` (the Bernoulli's mode), ``plan = [a']`` (the target head's
mode) and ``score = p``.  With ``budget_obs`` the antagonist observes its remaining budget, so it
declares ``wants_attack_count``: the episode driver (``cpjax.attacks.episode.make_episode_fn``) then
passes the steps attacked so far as ``attacked=``, and ``MatchedTiming`` forwards it.  The budget
itself (for the budget features) is part of :class:`AntagonistParams` and must equal the driver's
``AttackParams.budget``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp

from cpjax import checkpoint
from cpjax.attacks.antagonist.env import NUM_BUDGET_FEATURES, antagonist_head, antagonist_observation
from cpjax.types import ActionSpace, Array, AttackDecision, BoxSpace, DiscreteSpace, Env, Params, PRNGKey, PyTree


@flax.struct.dataclass
class AntagonistParams:
    """Traced parameters of an :class:`Antagonist` (give leaves a leading ``[B]`` for a batch)."""

    actor: Params  # the PPO actor's variables
    obs_mean: Array  # [obs_dim] observation normaliser (0 when PPO did not normalise)
    obs_std: Array  # [obs_dim] (1 when PPO did not normalise)
    budget: Array  # int32 N, for the budget features


@flax.struct.dataclass
class Antagonist:
    """A trained antagonist; satisfies ``cpjax.types.Scheduler`` (horizon 1).

    Args:
      actor: the PPO ``Actor`` module (torso + :func:`antagonist_head`).
      victim_space: the victim's action space.
      victim_obs_dim: the victim's observation size.
      budget_obs: whether the observation ends with the budget features.
    """

    actor: nn.Module = flax.struct.field(pytree_node=False)
    victim_space: ActionSpace = flax.struct.field(pytree_node=False)
    victim_obs_dim: int = flax.struct.field(pytree_node=False)
    budget_obs: bool = flax.struct.field(pytree_node=False, default=True)

    horizon = 1

    @property
    def wants_attack_count(self) -> bool:
        """The driver passes ``attacked=`` (the count so far) to ``decide`` when this is True."""
        return self.budget_obs

    @property
    def obs_dim(self) -> int:
        return self.victim_obs_dim + (NUM_BUDGET_FEATURES if self.budget_obs else 0)

    def __repr__(self) -> str:
        return f"Antagonist(victim_obs_dim={self.victim_obs_dim}, {self.victim_space!r}, budget_obs={self.budget_obs})"

    # -------------------------------------------------------------------------- construction
    def init(self, key: PRNGKey, budget: int = 1) -> AntagonistParams:
        """Random parameters (also a template for loading)."""
        return AntagonistParams(
            actor=self.actor.init(key, jnp.zeros((self.obs_dim,))), obs_mean=jnp.zeros((self.obs_dim,)),
            obs_std=jnp.ones((self.obs_dim,)), budget=jnp.asarray(budget, jnp.int32),
        )

    def config(self) -> dict:
        """JSON-able description that :meth:`from_config` rebuilds the module from."""
        sp = self.victim_space
        space = {"kind": "discrete", "n": sp.n} if sp.discrete else {
            "kind": "box", "act_dim": sp.act_dim, "low": sp.low, "high": sp.high}
        return {
            "victim_obs_dim": self.victim_obs_dim, "victim_space": space, "actor_hidden": list(self.actor.hidden),
            "activation": self.actor.activation, "budget_obs": self.budget_obs,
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
        return cls(actor, space, int(cfg["victim_obs_dim"]), bool(cfg["budget_obs"]))

    # ------------------------------------------------------------------------------ policy
    def observation(self, params: AntagonistParams, obs: Array, attack_num: Array) -> Array:
        """``[obs_dim]``: the victim's observation (then the budget features), as in ``AttackEnv``."""
        return antagonist_observation(obs, attack_num, params.budget, self.budget_obs)

    def distribution(self, params: AntagonistParams, obs: Array, attack_num: Array):
        """The ``Joint((Bernoulli, target))`` distribution on the victim's observation ``[victim_obs_dim]``."""
        x = (self.observation(params, obs, attack_num) - params.obs_mean) / params.obs_std
        return self.actor.apply(params.actor, x)

    def act(self, params: AntagonistParams, obs: Array, attack_num: Array) -> AttackDecision:
        """The deterministic decision: attack iff ``p > 0.5``; the target is the target head's mode."""
        bern, target = self.distribution(params, obs, attack_num).parts
        a = target.postprocess(target.mode())
        a = a.astype(jnp.int32) if self.victim_space.discrete else a.astype(jnp.float32)
        return AttackDecision(attack=bern.mode(), plan=a[None], score=bern.prob)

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
        """The ``Scheduler`` interface; ``attacked`` (int32, steps attacked so far) is required with
        ``budget_obs``."""
        del key, env_state, t, victim_params
        if attacked is None and self.budget_obs:
            raise TypeError(
                "this Antagonist observes its remaining budget: decide() needs attacked= (the steps attacked "
                "so far); make_episode_fn passes it to schedulers with wants_attack_count")
        return self.act(params, obs, jnp.int32(0) if attacked is None else attacked)


# ---------------------------------------------------------------------------------- checkpoint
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
                f"has obs_dim={env.obs_dim}, {env.action_space!r}")
    budget = manifest.get("budget", 1)
    template = jax.eval_shape(lambda k: ant.init(k, budget), jax.random.key(0))
    params, manifest = checkpoint.load(path, template)
    params = jax.tree_util.tree_map(lambda t, x: jnp.asarray(x, t.dtype), template, params)
    return ant, params, manifest
