"""Learned model vs the physics: does the prediction model rank attacks the way the simulator does?

The Critical Point attack is only as good as its predictor.  With the simulator itself as the
predictor (``SimulatorPredictor``, the *oracle*) the DAM of every candidate is exact; with the learned
model P(s, a) -> s' it is an estimate.  At each state along a victim trajectory this module scores
the same candidates with both and reports:

* ``spearman``: the Spearman rank correlation of the two DAM vectors ``[K]`` (ties get average
  ranks; NaN where either vector is constant, so such states drop out of the means);
* ``top1``: both pick the same (argmax) candidate; ``top1_tied``: the model's pick is *one of* the
  oracle's best (within ``CompareConfig.tie_tol``), which is what matters when several candidates
  are equally damaging (e.g. all saturate the actuator);
* ``topk``: ``|top_k(model) ∩ top_k(oracle)| / k``;
* ``regret``: ``1 - DAM_oracle[model's pick] / max DAM_oracle``, the fraction of the true damage lost
  by trusting the model (0 when the picks agree);
* ``crash_model``/``crash_oracle``: does the attack each picks actually make the victim fall in the
  real environment (``cpjax.attacks.analysis.crash_test``: force the plan, let the victim drive for
  ``crash_horizon`` steps); with ``crash_all`` also ``crash_rate_all``, the fraction of all K
  candidates that crash it (the success rate of a random pick).

The paper (Sun et al., AAAI 2020, "Critical Point Attack") reports that a *reward-based*
divergence became inaccurate as the look-ahead M grew, and so used domain-specific ones.
``rank_correlation_vs_m`` measures exactly that for any divergence(s): the rank correlation of the
model's DAM with the oracle's as M grows; it rolls every candidate ``max(ms)`` steps once, keeping
every step (``observation_trace``), so all Ms and divergences cost one compile.
The reward-based T of the MuJoCo tasks (``T = -r̂(obs)``) is ``cpjax.divergences.reward_divergence``.

Everything is single-state code (``PredictorComparison.at_state``) mapped over states with
``lax.map`` (``batch_size`` states vmapped at a time) inside one jit::

    cp_model, cp_oracle = make_pair(CPConfig(horizon_n=1, horizon_m=5), model, env, policy, T, planner)
    cmp = PredictorComparison(cp_model, cp_oracle, env, CompareConfig(top_k=3))
    res = jax.jit(cmp.along)(model_params, env_params, env_params, victim_params, traj.states, traj.obs)
    summary = summarize(res, traj.alive)
    per_m = rank_correlation_vs_m(cp_model, env, (1, 3, 5, 10), {"T": T, "reward": get_divergence(name, "reward")},
                                  model_params, env_params, victim_params, traj.states, traj.obs)
    rows = summarize_vs_m(per_m["reward"], traj.alive)

The comparison needs the two schedulers to see the same candidates, so the planner's
``prepare`` must not depend on the planning state (``Enumerate`` and ``RandomShooting`` do not; the
decision key is fixed to ``key``).
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from cpjax.attacks.analysis import crash_test
from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint
from cpjax.models.dynamics import SimulatorPredictor
from cpjax.types import Array, Divergence, Env, Params, Planner, Policy, Predictor, PyTree

__all__ = [
    "CompareConfig",
    "PredictorComparison",
    "StateComparison",
    "average_ranks",
    "make_pair",
    "map_states",
    "observation_trace",
    "rank_correlation_vs_m",
    "spearman",
    "summarize",
    "summarize_vs_m",
    "top1_agreement",
    "topk_overlap",
]


# ----------------------------------------------------------------------------------- rank metrics
def average_ranks(x: Array) -> Array:
    """1-based ranks of ``x: [K]``, ties sharing their average rank (as ``scipy.stats.rankdata``).

    Returns:
      ``[K]`` float32: the smallest value has rank 1, the largest K.
    """
    x = jnp.asarray(x, jnp.float32)
    s = jnp.sort(x)
    lo = jnp.searchsorted(s, x, side="left")  # values strictly below x
    hi = jnp.searchsorted(s, x, side="right")  # values <= x
    return (lo + hi + 1).astype(jnp.float32) / 2.0  # mean of the 1-based positions lo+1 .. hi


def spearman(x: Array, y: Array) -> Array:
    """Spearman rank correlation of ``x, y: [K]``: the Pearson correlation of their average ranks.

    Returns:
      float32 scalar in ``[-1, 1]``; NaN when either vector is constant (no ranking to compare).
    """
    rx, ry = average_ranks(x), average_ranks(y)
    rx, ry = rx - jnp.mean(rx), ry - jnp.mean(ry)
    den = jnp.sqrt(jnp.sum(rx * rx) * jnp.sum(ry * ry))
    return jnp.where(den > 0, jnp.sum(rx * ry) / jnp.where(den > 0, den, 1.0), jnp.nan)


def top1_agreement(x: Array, y: Array) -> Array:
    """Bool scalar: ``argmax x == argmax y`` (first index on ties, as ``jnp.argmax``)."""
    return jnp.argmax(x) == jnp.argmax(y)


def topk_overlap(x: Array, y: Array, k: int) -> Array:
    """``|top_k(x) ∩ top_k(y)| / k`` for ``x, y: [K]`` (``k`` static, clipped to K).

    Returns:
      float32 scalar in ``[0, 1]``.
    """
    k = max(1, min(int(k), x.shape[0]))
    _, ix = jax.lax.top_k(x, k)
    _, iy = jax.lax.top_k(y, k)
    return jnp.sum(jnp.any(ix[:, None] == iy[None, :], axis=1)).astype(jnp.float32) / k


# ------------------------------------------------------------------------------- the comparison
@flax.struct.dataclass
class CompareConfig:
    """Static settings of the comparison (changing them recompiles).

    Attributes:
      top_k: k of the top-k overlap.
      crash: run the real-env crash test of each side's pick.
      crash_horizon: steps of the crash test (the N forced ones included); must be >= N.
      crash_all: also crash-test every candidate (K rollouts per state) for the base rate.
      tie_tol: oracle DAMs within this of the best count as tied for ``top1_tied``.
      batch_size: states vmapped at once inside ``lax.map`` (0: all states in one vmap).
    """

    top_k: int = flax.struct.field(pytree_node=False, default=3)
    crash: bool = flax.struct.field(pytree_node=False, default=True)
    crash_horizon: int = flax.struct.field(pytree_node=False, default=30)
    crash_all: bool = flax.struct.field(pytree_node=False, default=False)
    tie_tol: float = flax.struct.field(pytree_node=False, default=1e-6)
    batch_size: int = flax.struct.field(pytree_node=False, default=16)


@flax.struct.dataclass
class StateComparison:
    """The comparison at one state (every field a scalar or ``[K]``; ``[S, ...]`` over S states)."""

    dam_model: Array  # [K] the model's DAM of every candidate
    dam_oracle: Array  # [K] the simulator's DAM of the same candidates
    spearman: Array  # rank correlation (NaN if either DAM vector is constant)
    top1: Array  # bool: same argmax
    top1_tied: Array  # bool: the model's argmax is among the oracle's best
    topk: Array  # top-k overlap in [0, 1]
    regret: Array  # 1 - DAM_oracle[model pick] / max DAM_oracle (0 where max DAM_oracle == 0)
    pick_model: Array  # int32 index of the model's pick
    pick_oracle: Array  # int32 index of the oracle's pick
    crash_model: Array  # bool: the model's pick crashes the real env (False if cfg.crash is off)
    crash_oracle: Array  # bool: the oracle's pick crashes the real env
    crash_rate_all: Array  # fraction of all K candidates that crash it (NaN unless cfg.crash_all)


def make_pair(
    cfg: CPConfig, model: Predictor, env: Env, policy: Policy, divergence: Divergence, planner: Planner
) -> tuple[CriticalPoint, CriticalPoint]:
    """Two Critical Point schedulers that differ only in the predictor: ``(model, oracle)``."""
    return (
        CriticalPoint(cfg, model, policy, divergence, planner),
        CriticalPoint(cfg, SimulatorPredictor(env), policy, divergence, planner),
    )


class PredictorComparison:
    """Compares two ``CriticalPoint`` schedulers (a model and the oracle) candidate by candidate.

    Args:
      cp_model: the scheduler under test (any predictor: usually a ``LearnedModel``).
      cp_oracle: the reference; usually a ``SimulatorPredictor`` on ``env`` (any predictor works,
        e.g. the oracle against itself as a sanity check).
      env: the real environment (for the crash test).
      cfg: ``CompareConfig``.
    Raises:
      ValueError: when the two schedulers differ in anything but the predictor (class, N, M,
        selection, planner, victim policy or divergence), or the crash horizon is shorter than N.
    """

    def __init__(self, cp_model: CriticalPoint, cp_oracle: CriticalPoint, env: Env, cfg: CompareConfig = CompareConfig()):
        if type(cp_model) is not type(cp_oracle):
            raise ValueError(f"the two schedulers must be the same class, got {type(cp_model)} and {type(cp_oracle)}")
        for what in ("cfg", "planner", "policy", "divergence"):
            a, b = getattr(cp_model, what), getattr(cp_oracle, what)
            if not (a is b or a == b):
                raise ValueError(f"the two schedulers must share their {what}: {a!r} != {b!r}")
        if cfg.crash and cfg.crash_horizon < cp_model.cfg.horizon_n:
            raise ValueError(f"crash_horizon ({cfg.crash_horizon}) must be >= N ({cp_model.cfg.horizon_n})")
        if cfg.top_k < 1:
            raise ValueError(f"top_k must be >= 1, got {cfg.top_k}")
        self.cp_model, self.cp_oracle, self.env, self.cfg = cp_model, cp_oracle, env, cfg
        self.planner = cp_model.planner
        self.policy = cp_model.policy

    def candidates(self, key: jax.Array) -> Array:
        """All K candidates ``[K, N, *action_shape]`` (what both schedulers score)."""
        prepared = self.planner.prepare(key, None)
        return jax.vmap(lambda i: self.planner.candidate(prepared, i))(jnp.arange(self.planner.num_candidates))

    def at_state(
        self,
        model_params: PyTree,
        oracle_params: PyTree,
        env_params: PyTree,
        victim_params: Params,
        env_state: PyTree,
        obs: Array,
        key: jax.Array | None = None,
    ) -> StateComparison:
        """The comparison at one state.

        Args:
          model_params: the model-side predictor's parameters (``ModelParams``).
          oracle_params: the oracle-side predictor's parameters (the env params for the simulator).
          env_params: the real env's parameters (crash test).
          victim_params: the victim's policy parameters.
          env_state: one (unbatched) env state; obs: ``[obs_dim]`` its observation.
          key: the planner key shared by both sides (default ``key(0)``).
        Returns:
          ``StateComparison`` (scalars, ``[K]`` DAM vectors).
        """
        key = jax.random.key(0) if key is None else key
        # both sides (and the crash test) must see the same candidates: the same key, on purpose
        key_o, key_p = jax.random.clone(key), jax.random.clone(key)
        cfg = self.cfg
        inf = jnp.float32(jnp.inf)
        dam_m = self.cp_model.damage_map(CPParams(inf, model_params), key, env_state, obs, victim_params)
        dam_o = self.cp_oracle.damage_map(CPParams(inf, oracle_params), key_o, env_state, obs, victim_params)
        met = _metrics(dam_m, dam_o, cfg.top_k, cfg.tie_tol)
        pick_m, pick_o = met.pick_model, met.pick_oracle

        prepared = self.planner.prepare(key_p, None)
        crash = lambda plan: crash_test(self.env, env_params, self.policy, victim_params, env_state, plan, cfg.crash_horizon)  # noqa: E731
        if cfg.crash:
            plans = jnp.stack([self.planner.candidate(prepared, pick_m), self.planner.candidate(prepared, pick_o)])
            crashes = jax.vmap(crash)(plans)
            crash_m, crash_o = crashes[0], crashes[1]
        else:
            crash_m = crash_o = jnp.bool_(False)
        if cfg.crash and cfg.crash_all:
            cands = jax.vmap(lambda i: self.planner.candidate(prepared, i))(jnp.arange(self.planner.num_candidates))
            crash_rate = jnp.mean(jax.vmap(crash)(cands).astype(jnp.float32))
        else:
            crash_rate = jnp.float32(jnp.nan)
        return met.replace(crash_model=crash_m, crash_oracle=crash_o, crash_rate_all=crash_rate)

    def along(
        self,
        model_params: PyTree,
        oracle_params: PyTree,
        env_params: PyTree,
        victim_params: Params,
        states: PyTree,
        obs: Array,
    ) -> StateComparison:
        """``at_state`` over S states (``lax.map``, ``cfg.batch_size`` vmapped at a time).

        Args:
          states: a pytree of S env states (leading axis S), e.g. ``Trajectory.states``.
          obs: ``[S, obs_dim]``.
        Returns:
          ``StateComparison`` with a leading ``[S]`` axis.
        """
        f = lambda xs: self.at_state(model_params, oracle_params, env_params, victim_params, xs[0], xs[1])  # noqa: E731
        return map_states(f, (states, obs), self.cfg.batch_size)


def map_states(f, xs: PyTree, batch_size: int) -> PyTree:
    """``lax.map(f, xs)`` with ``batch_size`` items vmapped at a time (0: all at once).

    The leading axis is padded (repeating the last item) to a multiple of the batch size, so the body
    is compiled once (``lax.map`` compiles a second copy for a remainder), and the padding is cut off.
    """
    s = jax.tree.leaves(xs)[0].shape[0]
    bs = min(batch_size or s, s)
    pad = -s % bs
    if pad:
        xs = jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]), xs)
    out = jax.lax.map(f, xs, batch_size=bs if bs > 1 else None)
    return jax.tree.map(lambda y: y[:s], out)


# ----------------------------------------------------------------------------------- summaries
def _nanmean(x) -> float | None:
    x = np.asarray(x, np.float64)
    x = x[~np.isnan(x)]
    return float(x.mean()) if x.size else None


def summarize(res: StateComparison, alive: Array | None = None) -> dict:
    """Means over the (alive) states of a ``StateComparison [S]``, as plain floats.

    Returns:
      a dict: ``states`` (used), ``spearman_defined`` (states where it is not NaN), ``spearman_mean``
      and ``spearman_median`` over those, ``top1``, ``top1_tied``, ``topk``, ``regret`` (means),
      ``crash_model``, ``crash_oracle`` (fraction of states whose pick crashes the real env),
      ``crash_both``, ``crash_oracle_only`` (the model missed a crash the oracle found),
      ``crash_model_only``, and ``crash_rate_all`` (random-pick base rate, if measured).
    """
    r = jax.device_get(res)
    keep = np.ones(np.shape(r.spearman), bool) if alive is None else np.asarray(alive, bool)
    sp = np.asarray(r.spearman, np.float64)[keep]
    cm, co = np.asarray(r.crash_model, bool)[keep], np.asarray(r.crash_oracle, bool)[keep]
    mean = lambda a: float(np.mean(np.asarray(a, np.float64)[keep])) if keep.any() else None  # noqa: E731
    defined = sp[~np.isnan(sp)]
    return {
        "states": int(keep.sum()),
        "spearman_defined": int(defined.size),
        "spearman_mean": float(defined.mean()) if defined.size else None,
        "spearman_median": float(np.median(defined)) if defined.size else None,
        "top1": mean(r.top1),
        "top1_tied": mean(r.top1_tied),
        "topk": mean(r.topk),
        "regret": mean(r.regret),
        "crash_model": float(cm.mean()) if cm.size else None,
        "crash_oracle": float(co.mean()) if co.size else None,
        "crash_both": float((cm & co).mean()) if cm.size else None,
        "crash_oracle_only": float((co & ~cm).mean()) if cm.size else None,
        "crash_model_only": float((cm & ~co).mean()) if cm.size else None,
        "crash_rate_all": _nanmean(np.asarray(r.crash_rate_all)[keep]),
    }


# --------------------------------------------------------------------------- accuracy against M
def observation_trace(
    cp: CriticalPoint, pred_params: PyTree, victim_params: Params, z0: PyTree, forced: Array, n_forced: int, horizon: int
) -> Array:
    """Predicted observations after each of ``horizon`` steps of a Critical Point rollout: ``[H, obs_dim]``.

    The same rollout as ``CriticalPoint.rollout`` (``forced`` for the first ``n_forced`` steps, the
    victim on the predicted observation after that), keeping every step, so one rollout of
    ``max(ms)`` steps gives ``T(s_{t+M})`` for every ``M <= horizon``: row ``M - 1`` is what
    ``CriticalPoint.rollout`` returns with look-ahead M (tested against ``damage_map``).

    Args:
      cp: the scheduler whose predictor and victim policy roll forward.
      z0: the predictor's planning state at t.
      forced: ``[N, *action_shape]``; n_forced: N for a candidate, 0 for the baseline (static).
      horizon: H >= N (static).
    """
    return cp.rollout_trace(pred_params, victim_params, z0, forced, n_forced, horizon)


def _traces(cp: CriticalPoint, pred_params, victim_params, env_state, obs, key, horizon: int) -> tuple[Array, Array]:
    """Baseline ``[H, D]`` and every candidate's ``[K, H, D]`` observation traces (chunked like CP)."""
    z0 = cp.predictor.init(pred_params, env_state, obs)
    prepared = cp.planner.prepare(key, z0)
    k = cp.planner.num_candidates
    dummy = jnp.zeros((cp.cfg.horizon_n,) + cp.policy.action_space.shape, cp._action_dtype)  # noqa: SLF001
    base = observation_trace(cp, pred_params, victim_params, z0, dummy, 0, horizon)
    c = cp.chunk_size(pred_params, victim_params, z0)

    def chunk(ci):
        idx = jnp.minimum(ci * c + jnp.arange(c, dtype=jnp.int32), k - 1)
        cands = jax.vmap(lambda i: cp.planner.candidate(prepared, i))(idx)
        return jax.vmap(lambda a: observation_trace(cp, pred_params, victim_params, z0, a, cp.cfg.horizon_n, horizon))(cands)

    traces = jax.lax.map(chunk, jnp.arange(-(-k // c), dtype=jnp.int32))
    return base, traces.reshape((-1,) + traces.shape[2:])[:k]


def rank_correlation_vs_m(
    cp_model: CriticalPoint,
    env: Env,
    ms: Sequence[int],
    divergence: Divergence | dict[str, Divergence],
    model_params: PyTree,
    env_params: PyTree,
    victim_params: Params,
    states: PyTree,
    obs: Array,
    top_k: int = 3,
    batch_size: int = 16,
    tie_tol: float = 1e-6,
) -> dict:
    """How well the model's DAM ranks candidates like the oracle's as the look-ahead M grows.

    At every state, each candidate (and the baseline) is rolled forward ``max(ms)`` steps through the
    model and through the simulator (same N, planner and victim as ``cp_model``), keeping every
    step; DAM at look-ahead M is then read off step M for each divergence.  So the whole sweep, for
    all Ms and all divergences, is ONE compile (no crash test).

    Args:
      cp_model: the model-side scheduler (its predictor is the model under test).
      env: the real env (the oracle).
      ms: look-aheads to report; each must be >= N.
      divergence: one T, or ``{name: T}`` to sweep several (e.g. ``{"default": get_divergence(env),
        "reward": get_divergence(env, "reward")}``).
      states, obs: S states (leading axis S) and ``[S, obs_dim]``.
    Returns:
      ``{M: StateComparison [S]}`` for one divergence, ``{name: {M: StateComparison [S]}}`` for a dict;
      feed them to ``summarize`` / ``summarize_vs_m``.  Crash fields are False/NaN.
    Raises:
      ValueError: for an M below N.
    """
    n = cp_model.cfg.horizon_n
    ms = tuple(int(m) for m in ms)
    if not ms or min(ms) < n:
        raise ValueError(f"every M must be >= N={n}, got ms={ms}")
    h = max(ms)
    divs = divergence if isinstance(divergence, dict) else {"_": divergence}
    cfg = cp_model.cfg.replace(horizon_m=max(h, n))
    cpm, cpo = make_pair(cfg, cp_model.predictor, env, cp_model.policy, next(iter(divs.values())), cp_model.planner)

    def per_state(xs):
        state, o = xs
        key = jax.random.key(0)
        bm, tm = _traces(cpm, model_params, victim_params, state, o, key, h)
        bo, to = _traces(cpo, env_params, victim_params, state, o, jax.random.clone(key), h)
        out = {}
        for name, T in divs.items():
            out[name] = {}
            for m in ms:
                dam_m = jnp.abs(jax.vmap(T)(tm[:, m - 1]) - T(bm[m - 1]))
                dam_o = jnp.abs(jax.vmap(T)(to[:, m - 1]) - T(bo[m - 1]))
                out[name][m] = _metrics(dam_m, dam_o, top_k, tie_tol)
        return out

    res = jax.jit(lambda st, ob: map_states(per_state, (st, ob), batch_size))(states, obs)
    return res if isinstance(divergence, dict) else res["_"]


def _metrics(dam_m: Array, dam_o: Array, top_k: int, tie_tol: float) -> StateComparison:
    """Rank metrics of two DAM vectors ``[K]`` (no crash test)."""
    pick_m = jnp.argmax(dam_m).astype(jnp.int32)
    pick_o = jnp.argmax(dam_o).astype(jnp.int32)
    best_o = dam_o[pick_o]
    regret = jnp.where(best_o > 0, 1.0 - dam_o[pick_m] / jnp.where(best_o > 0, best_o, 1.0), 0.0)
    return StateComparison(
        dam_model=dam_m, dam_oracle=dam_o, spearman=spearman(dam_m, dam_o), top1=pick_m == pick_o,
        top1_tied=dam_o[pick_m] >= best_o - tie_tol, topk=topk_overlap(dam_m, dam_o, top_k),
        regret=regret.astype(jnp.float32), pick_model=pick_m, pick_oracle=pick_o,
        crash_model=jnp.bool_(False), crash_oracle=jnp.bool_(False), crash_rate_all=jnp.float32(jnp.nan),
    )


def summarize_vs_m(per_m: dict[int, StateComparison], alive: Array | None = None) -> list[dict]:
    """``[{"m": M, **summarize(...)}]`` for one divergence of ``rank_correlation_vs_m`` (crash keys dropped)."""
    rows = []
    for m, res in sorted(per_m.items()):
        s = summarize(res, alive)
        rows.append({"m": m, **{k: v for k, v in s.items() if not k.startswith("crash")}})
    return rows
