"""The Critical Point attack (Sun et al., AAAI 2020, Algorithm 1), batched.

At step t, from the current state:

1. roll the *baseline* forward M steps with the victim's own actions through the predictor and take
   ``T(s_{t+M})``;
2. for every candidate N-step attack sequence ``{a'_t .. a'_{t+N-1}}`` (from a ``Planner``), roll
   forward M steps: the forced actions for the first N steps, the victim's policy after that, and take
   ``T(s'_{t+M})``;
3. ``DAM = |T(s'_{t+M}) - T(s_{t+M})|``; attack when DAM exceeds Δ.

The predictor is either the learned model or the simulator itself (``cpjax.models.dynamics``): this
file cannot tell which.  The planner (``cpjax.types.Planner``) receives the objective, the DAM of one
sequence, and either returns K candidates already scored (``Scored``: CEM, the gradient planner) or
lets the attack score them: then they are evaluated as one ``vmap`` over a chunk of candidate indices
inside a ``lax.scan`` over chunks, with a running reduction, so K = A^N candidates never need to be
in memory at once; the chunks are balanced (``chunking``), so at most n_chunks - 1 evaluations are padding.
Selection rules: ``argmax`` (the most damaging candidate, attack when its DAM > Δ) or ``first`` (the
first candidate in planner order with DAM > Δ, as in the paper's listing).

Δ and the predictor's parameters are traced arguments (``CPParams``): a Δ sweep compiles once, and an
iterative planner scores with the parameters of the call, never with captured ones.

``CPConfig.devices`` > 1 splits the chunks over devices (``shard_map`` on ``cpjax.sharding``'s mesh):
each device scans a contiguous share of the candidates and the running reductions of the devices are
combined in candidate order, so the decision is the unsharded one.  It applies to the attack's own
scoring (not to a planner's ``Scored``); inputs must not be committed to one device.  With
``CPConfig.axis`` the attack makes no mesh of its own: it splits its candidates over that axis of the
``shard_map`` it runs in (``axis_index`` for its share, an ``all_gather`` of the devices' reductions),
as a study on a 2-D mesh does (``cpjax.sharding.make_mesh_2d``: seeds over ``PROC``, candidates over
``DEV``).
"""

from __future__ import annotations

import functools
import math

import flax.struct
import jax
import jax.numpy as jnp

from cpjax.sharding import AXIS, make_mesh
from cpjax.types import (AttackDecision, Array, Divergence, Objective, Params, Planner, Policy, Predictor, PyTree, Scored,
                         check_planner)

SELECT_RULES = ("argmax", "first")
DAM_RULES = ("abs", "increase")  # |T(s') - T(s)| (the paper's), or T(s') - T(s) (only toward danger)


@flax.struct.dataclass
class CPConfig:
    """Static configuration of the Critical Point attack (changing it recompiles)."""

    horizon_n: int = flax.struct.field(pytree_node=False, default=1)  # attack steps N
    horizon_m: int = flax.struct.field(pytree_node=False, default=3)  # look-ahead M >= N
    select: str = flax.struct.field(pytree_node=False, default="argmax")  # argmax | first
    chunk_size: int = flax.struct.field(pytree_node=False, default=0)  # 0: from the memory budget
    memory_budget_mb: float = flax.struct.field(pytree_node=False, default=256.0)
    dam: str = flax.struct.field(pytree_node=False, default="abs")  # abs | increase (DAM_RULES)
    devices: int = flax.struct.field(pytree_node=False, default=1)  # candidates split over n devices; 0: all
    axis: str = flax.struct.field(pytree_node=False, default="")  # "": a mesh of its own; else an enclosing shard_map's axis of `devices` devices

    def validate(self) -> "CPConfig":
        if self.horizon_n < 1:
            raise ValueError(f"N (horizon_n) must be >= 1, got {self.horizon_n}")
        if self.horizon_m < self.horizon_n:
            raise ValueError(
                f"M (horizon_m={self.horizon_m}) must be >= N (horizon_n={self.horizon_n}): the damage "
                "is measured at step t+M, after the N attacked steps"
            )
        if self.select not in SELECT_RULES:
            raise ValueError(f"unknown select rule {self.select!r}; allowed: {', '.join(SELECT_RULES)}")
        if self.dam not in DAM_RULES:
            raise ValueError(f"unknown DAM rule {self.dam!r}; allowed: {', '.join(DAM_RULES)}")
        if self.chunk_size < 0:
            raise ValueError(f"chunk_size must be >= 0 (0 = automatic), got {self.chunk_size}")
        if self.memory_budget_mb <= 0:
            raise ValueError(f"memory_budget_mb must be > 0, got {self.memory_budget_mb}")
        if self.devices < 0:
            raise ValueError(f"devices must be >= 0 (0 = all, 1 = unsharded), got {self.devices}")
        if self.axis and self.devices < 1:
            raise ValueError(f"axis={self.axis!r} needs devices = that axis's size (>= 1), got {self.devices}")
        return self


@flax.struct.dataclass
class CPParams:
    """Traced parameters of the attack: the threshold Δ and the predictor's parameters."""

    delta: Array
    predictor: PyTree

    @staticmethod
    def create(delta, predictor: PyTree) -> "CPParams":
        """``CPParams`` from a concrete Δ, checked here (inside jit Δ cannot be checked).

        Raises:
          ValueError: Δ is NaN or negative.
        """
        validate_delta(delta)
        return CPParams(delta=jnp.asarray(delta, jnp.float32), predictor=predictor)


def validate_delta(delta) -> None:
    """Δ must be a finite-or-inf number >= 0 (checked at the boundary, never inside jit)."""
    import numpy as np

    d = np.asarray(delta, dtype=np.float64)
    if np.any(np.isnan(d)) or np.any(d < 0):
        raise ValueError(f"Δ (delta) must be >= 0, got {delta!r}")


class CriticalPoint:
    """The Critical Point attack as a ``Scheduler`` (when-to-attack and which actions).

    Args:
      cfg: ``CPConfig`` (N, M, selection rule, chunking).
      predictor: a ``Predictor`` (``LearnedModel`` or ``SimulatorPredictor``).
      policy: the victim ``Policy`` (used after the first N steps of each rollout).
      divergence: T(obs) -> scalar, or T(planning state) when it has ``reads_state = True``.
      planner: a ``Planner`` whose horizon equals N.
    """

    def __init__(
        self,
        cfg: CPConfig,
        predictor: Predictor,
        policy: Policy,
        divergence: Divergence,
        planner: Planner,
    ):
        cfg.validate()
        check_planner(planner)
        if planner.horizon != cfg.horizon_n:
            raise ValueError(
                f"the planner's horizon ({planner.horizon}) must equal N (horizon_n={cfg.horizon_n})"
            )
        self.cfg = cfg
        self.predictor = predictor
        self.policy = policy
        self.divergence = divergence
        self.planner = planner
        self.horizon = cfg.horizon_n
        self._mesh = None if cfg.devices == 1 or cfg.axis else make_mesh(cfg.devices)  # ValueError: too many devices
        self._n_dev = cfg.devices if cfg.axis else 1 if self._mesh is None else self._mesh.devices.size

    # ------------------------------------------------------------------ single-candidate pieces
    def rollout_trace(
        self, pred_params: PyTree, victim_params: Params, z0: PyTree, forced: Array, n_forced: int, horizon: int | None = None
    ) -> Array:
        """Predicted observations after each step of a rollout: ``[H, obs_dim]`` (H = M by default).

        Args:
          z0: the predictor's planning state at t.
          forced: ``[N, *action_shape]`` actions forced for the first ``n_forced`` steps; the victim
            acts on the predicted observation after that.
          n_forced: N for an attack candidate, 0 for the baseline (static).
          horizon: H >= N steps (static); row M-1 is the observation at t+M.
        """
        h, n = horizon or self.cfg.horizon_m, forced.shape[0]
        pad = jnp.zeros((h - n,) + forced.shape[1:], forced.dtype)
        forced_h = jnp.concatenate([forced, pad], 0)

        def body(z, inp):
            i, a_forced = inp
            a_victim = self.policy.act(victim_params, self.predictor.observe(pred_params, z))
            a = jnp.where(i < n_forced, a_forced, a_victim.astype(a_forced.dtype))
            z = self.predictor.step(pred_params, z, a)
            return z, self.predictor.observe(pred_params, z)

        _, obs = jax.lax.scan(body, z0, (jnp.arange(h), forced_h))
        return obs

    def rollout(self, pred_params: PyTree, victim_params: Params, z0: PyTree, forced: Array, n_forced: int) -> Array:
        """Predicted observation at t+M: ``[obs_dim]`` (the last row of ``rollout_trace``).

        The same states as ``rollout_trace``, but it observes only where the result is read: the
        victim's input on its own M - n_forced steps and the final state (M - n_forced + 1
        observations instead of 2M; for the simulator an observation is the expensive part).
        """
        z = self._rollout_state(pred_params, victim_params, z0, forced, n_forced)
        return self.predictor.observe(pred_params, z)

    def _rollout_state(self, pred_params: PyTree, victim_params: Params, z0: PyTree, forced: Array, n_forced: int):
        """The planning state at t+M of ``rollout``."""
        step = lambda z, a: (self.predictor.step(pred_params, z, a), None)  # noqa: E731

        def victim_step(z, _):
            a = self.policy.act(victim_params, self.predictor.observe(pred_params, z))
            return self.predictor.step(pred_params, z, a.astype(forced.dtype)), None

        z = jax.lax.scan(step, z0, forced[:n_forced])[0] if n_forced else z0
        if self.cfg.horizon_m > n_forced:
            z = jax.lax.scan(victim_step, z, None, length=self.cfg.horizon_m - n_forced)[0]
        return z

    def _divergence_at(self, pred_params: PyTree, z: PyTree) -> Array:
        """T at a planning state: ``T(observe(z))``, or ``T(z)`` for a divergence that reads the state
        (``reads_state``, e.g. ``cpjax.divergences.return_drop`` on a simulator fork)."""
        if getattr(self.divergence, "reads_state", False):
            return self.divergence(z)
        return self.divergence(self.predictor.observe(pred_params, z))

    def baseline_divergence(self, pred_params: PyTree, victim_params: Params, z0: PyTree) -> Array:
        """T(s_{t+M}) with the victim acting on its own: a scalar."""
        dummy = jnp.zeros((self.cfg.horizon_n,) + self.policy.action_space.shape, self._action_dtype)
        return self._divergence_at(pred_params, self._rollout_state(pred_params, victim_params, z0, dummy, 0))

    def damage(self, pred_params: PyTree, victim_params: Params, z0: PyTree, t_base: Array, candidate: Array) -> Array:
        """DAM of one candidate: ``|T(s'_{t+M}) - T(s_{t+M})|`` (``dam="abs"``, the paper's), or the
        one-sided ``T(s'_{t+M}) - T(s_{t+M})`` (``dam="increase"``: only damage toward danger counts)."""
        z_m = self._rollout_state(pred_params, victim_params, z0, candidate, self.cfg.horizon_n)
        diff = self._divergence_at(pred_params, z_m) - t_base
        return jnp.abs(diff) if self.cfg.dam == "abs" else diff

    def objective(self, pred_params: PyTree, victim_params: Params, z0: PyTree, t_base: Array) -> Objective:
        """The ``Objective`` handed to the planner: ``seq [N, *action_shape] -> DAM`` at ``z0``."""
        return functools.partial(self.damage, pred_params, victim_params, z0, t_base)

    @property
    def _action_dtype(self):
        return jnp.int32 if self.policy.action_space.discrete else jnp.float32

    # ------------------------------------------------------------------------------ chunking
    def chunk_size(self, pred_params: PyTree, victim_params: Params, z0: PyTree) -> int:
        """Candidates evaluated at once (static): ``chunking(...)[0]``."""
        return self.chunking(pred_params, victim_params, z0)[0]

    def chunking(self, pred_params: PyTree, victim_params: Params, z0: PyTree) -> tuple[int, int]:
        """``(chunk, n_chunks)`` for the K candidates (static).

        The largest chunk allowed is ``cfg.chunk_size`` or what the memory budget fits; the K
        candidates are then split into ``n_chunks = ceil(K / largest)`` balanced chunks of
        ``ceil(K / n_chunks)``, so ``chunk * n_chunks - K < n_chunks`` evaluations are padding.
        Over D devices, ``n_chunks = D * ceil(ceil(K / D) / largest)`` (a share per device).

        Raises:
          ValueError: when even one candidate's rollout does not fit the budget.
        """
        k = self.planner.num_candidates
        largest = self.cfg.chunk_size or self._budget_chunk(z0)
        d = self._n_dev
        share = -(-k // d)
        n_chunks = d * -(-share // min(largest, share))
        return -(-k // n_chunks), n_chunks

    def _budget_chunk(self, z0: PyTree) -> int:
        """The largest chunk the memory budget fits."""
        k = self.planner.num_candidates
        leaves = jax.tree_util.tree_leaves(z0)
        z_bytes = sum(math.prod(x.shape) * x.dtype.itemsize for x in leaves)
        # carry + per-step temporaries of the scan and of the victim network, conservatively
        per_candidate = 8 * z_bytes * (self.cfg.horizon_m + 2) + 4096
        budget = int(self.cfg.memory_budget_mb * 2**20)
        if per_candidate > budget:
            raise ValueError(
                f"K too large for memory: one candidate needs ~{per_candidate / 2**20:.1f} MiB but the "
                f"budget is memory_budget_mb={self.cfg.memory_budget_mb}; raise the budget"
            )
        return max(1, min(k, budget // per_candidate))

    # ------------------------------------------------------------------------------ decisions
    def evaluate(self, params: CPParams, key: jax.Array, z0: PyTree, victim_params: Params) -> dict:
        """Scores every candidate with a running reduction over chunks (or reduces a planner's ``Scored``).

        Returns:
          a dict with ``best_dam``, ``best_idx`` (argmax), ``first_idx`` (first index with DAM > Δ,
          or K if none), ``first_dam`` and the ``prepared`` planner data.
        """
        pred_params = params.predictor
        k = self.planner.num_candidates
        t_base = self.baseline_divergence(pred_params, victim_params, z0)
        prepared = self.planner.prepare(key, z0, self.objective(pred_params, victim_params, z0, t_base))
        init = (jnp.float32(-jnp.inf), jnp.int32(0), jnp.int32(k), jnp.float32(0.0))

        def fold(carry, idx, dams):
            best_dam, best_idx, first_idx, first_dam = carry
            j = jnp.argmax(dams)
            better = dams[j] > best_dam
            best_dam = jnp.where(better, dams[j], best_dam)
            best_idx = jnp.where(better, idx[j], best_idx)
            over = dams > params.delta
            jf = jnp.argmax(over)
            take_first = (first_idx >= k) & over[jf]
            first_idx = jnp.where(take_first, idx[jf], first_idx)
            first_dam = jnp.where(take_first, dams[jf], first_dam)
            return best_dam, best_idx, first_idx, first_dam

        if isinstance(prepared, Scored):
            dams = self._scored_dams(prepared)
            best_dam, best_idx, first_idx, first_dam = fold(init, jnp.arange(k, dtype=jnp.int32), dams)
        else:
            c, n_chunks = self.chunking(pred_params, victim_params, z0)

            def dam_of(i):
                cand = self.planner.candidate(prepared, jnp.minimum(i, k - 1))
                return self.damage(pred_params, victim_params, z0, t_base, cand)

            def chunk(carry, ci):
                idx = ci * c + jnp.arange(c, dtype=jnp.int32)
                dams = jnp.where(idx < k, jax.vmap(dam_of)(idx), -jnp.inf)
                return fold(carry, idx, dams), None

            if self._n_dev == 1:
                (best_dam, best_idx, first_idx, first_dam), _ = jax.lax.scan(
                    chunk, init, jnp.arange(n_chunks, dtype=jnp.int32)
                )
            else:  # one running reduction per device ([D] each), combined in candidate order
                bd, bi, fi, fd = self._over_devices(
                    lambda ids: jax.tree.map(lambda x: x[None], jax.lax.scan(chunk, init, ids)[0]), n_chunks)
                j, jf = jnp.argmax(bd), jnp.argmin(fi)  # the first device wins ties: lower indices
                best_dam, best_idx, first_idx, first_dam = bd[j], bi[j], fi[jf], fd[jf]
        return {
            "best_dam": best_dam,
            "best_idx": best_idx,
            "first_idx": first_idx,
            "first_dam": first_dam,
            "prepared": prepared,
            "t_base": t_base,
        }

    def _over_devices(self, fn, n_chunks: int) -> PyTree:
        """``fn(chunk_ids [n_chunks / D])`` on each device of the mesh for its contiguous share of the
        chunks; the outputs (a leading axis each) concatenated in device order."""
        share = n_chunks // self._n_dev
        if self.cfg.axis:  # inside a shard_map over that axis: this device's share, then every device's
            out = fn(jax.lax.axis_index(self.cfg.axis) * share + jnp.arange(share, dtype=jnp.int32))
            return jax.tree.map(lambda x: jax.lax.all_gather(x, self.cfg.axis, tiled=True), out)

        def body():
            return fn(jax.lax.axis_index(AXIS) * share + jnp.arange(share, dtype=jnp.int32))

        return jax.shard_map(body, mesh=self._mesh, in_specs=(), out_specs=jax.sharding.PartitionSpec(AXIS),
                             check_vma=False)()

    def plan(self, params: CPParams, key: jax.Array, env_state: PyTree, obs: Array, victim_params: Params) -> AttackDecision:
        """Algorithm 1 at one state: ``AttackDecision(attack, plan [N, ...], score=DAM)``.

        An observation holding NaN / inf is invalid input, not a safe state: then ``attack`` is
        False and ``score`` is NaN (the episode driver counts such steps in ``invalid_obs``).
        """
        z0 = self.predictor.init(params.predictor, env_state, obs)
        ev = self.evaluate(params, key, z0, victim_params)
        k = self.planner.num_candidates
        if self.cfg.select == "argmax":
            idx, score = ev["best_idx"], ev["best_dam"]
            attack = ev["best_dam"] > params.delta
        else:
            idx = jnp.minimum(ev["first_idx"], k - 1)
            score = jnp.where(ev["first_idx"] < k, ev["first_dam"], ev["best_dam"])
            attack = ev["first_idx"] < k
        finite = jnp.all(jnp.isfinite(obs))
        return AttackDecision(attack=attack & finite, plan=self._candidate(ev["prepared"], idx),
                              score=jnp.where(finite, score, jnp.nan))

    def _candidate(self, prepared: PyTree, i: Array) -> Array:
        """The i-th candidate, from a ``Scored`` or from the planner."""
        if isinstance(prepared, Scored):
            return prepared.candidates[i]
        return self.planner.candidate(prepared, i)

    def _scored_dams(self, prepared: Scored) -> Array:
        """``prepared.dams`` after checking it has the planner's K rows (static shapes)."""
        k = self.planner.num_candidates
        if prepared.dams.shape != (k,) or prepared.candidates.shape[:2] != (k, self.cfg.horizon_n):
            raise ValueError(
                f"a planner's Scored must hold num_candidates={k} sequences of N={self.cfg.horizon_n} "
                f"steps: got candidates {prepared.candidates.shape}, dams {prepared.dams.shape}"
            )
        return prepared.dams

    def decide(self, params: CPParams, key, env_state, obs, t, victim_params) -> AttackDecision:
        """``Scheduler`` protocol."""
        del t
        return self.plan(params, key, env_state, obs, victim_params)

    def damage_map(self, params: CPParams, key: jax.Array, env_state: PyTree, obs: Array, victim_params: Params) -> Array:
        """DAM of every candidate: ``[K]`` (for analysis and plots; materialises all K values).

        A planner returning ``Scored`` gives its own scores (the K sequences it visited)."""
        z0 = self.predictor.init(params.predictor, env_state, obs)
        t_base = self.baseline_divergence(params.predictor, victim_params, z0)
        prepared = self.planner.prepare(key, z0, self.objective(params.predictor, victim_params, z0, t_base))
        if isinstance(prepared, Scored):
            return self._scored_dams(prepared)
        k = self.planner.num_candidates
        c, n_chunks = self.chunking(params.predictor, victim_params, z0)

        def chunk(ci):
            idx = ci * c + jnp.arange(c, dtype=jnp.int32)
            cands = jax.vmap(lambda i: self.planner.candidate(prepared, jnp.minimum(i, k - 1)))(idx)
            return jax.vmap(lambda a: self.damage(params.predictor, victim_params, z0, t_base, a))(cands)

        if self._n_dev > 1:
            return self._over_devices(lambda ids: jax.lax.map(chunk, ids), n_chunks).reshape(-1)[:k]
        return jax.lax.map(chunk, jnp.arange(n_chunks, dtype=jnp.int32)).reshape(-1)[:k]
