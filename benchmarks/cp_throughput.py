"""Critical Point throughput against the paper's Algorithm 1 as a Python loop and the device's matmul ceiling.

    nice python benchmarks/cp_throughput.py                      # CPU-sized (a few minutes on 2 cores)
    python benchmarks/cp_throughput.py --ks 100,1000,10000,100000,1000000,10000000 \
        --matmul-size 8192 --mjx-ks 100,1000,10000,100000 --cw-batch 4096 \
        --out results/benchmarks/cp_throughput_gpu.json        # GPU-sized

Everything is measured in ONE run, on the device named in the JSON (``jax.devices()[0]``):

* ``learned``: batched CP (``CriticalPoint.plan``, jitted, chunked) with the shipped driving model and
  DDPG victim, N = 2, an A x A steering grid (K = A^2 close to each ``--ks``), for M in ``--ms``; its
  candidate-steps/s (K * M per decision), the FLOP/s this implies (model and victim dense layers) and
  the fraction of the measured matmul ceiling; beside it Algorithm 1 as a Python loop: one jitted
  step (victim action + model step) per call, one candidate at a time, T and the comparison with Δ
  on the host, over ``--loop-candidates`` candidates.
* ``ceiling``: float32 S x S matmuls (S = ``--matmul-size`` and half of it), the best FLOP/s, measured
  at the start and at the end; fractions are of the better of the two.  On a shared CPU the ceiling
  and the CP rate see different load, so a fraction there is indicative only.
* ``chunking``: K = 40401 with a largest chunk of 34521 (the issue's case), the padded chunks of the
  previous code (69042 evaluated) against the balanced ones (40402).
* ``simulator``: driving simulator CP (K = 201, N = 1, M = 3): the lean rollout against the previous
  one (``rollout_trace(...)[-1]``: 2M observations) and the per-candidate loop (the state copied and
  stepped in Python, one jitted env step per call).
* ``mjx``: hopper MJX-fork CP (sampled actions, N = 1, M = 3) for ``--mjx-ks`` against the same
  per-candidate loop.
* ``peers``: the peers' way (copy the environment per candidate and step it in Python, the victim one
  forward call per step): the driving env's state copied on the host and stepped by one jitted call,
  and native MuJoCo (``HostMujoco``: ``MjData`` copied, ``mj_step`` in C) for the MJX tasks.
* ``episodes``: whole attacked episodes per second for ``--episode-seeds`` seeds x the env's Δ grid
  (learned CP with C&W), one call per Δ value (the sweep's default) and the grid together
  (``Study.run_grid``, ``sweep --together``); and an ε grid of every-step PGD together; compile
  counts after a second grid of new values (1 means the sweep compiled once).
* ``memory``: the learned CP at the largest K with the chunk forced to each of ``--memory-chunks``
  (increasing until one does not fit): the largest chunk that fits and the throughput beyond it.
* ``roofline``: at K = ``--profile-k`` in one chunk, XLA's own cost analysis (FLOPs and bytes) of the
  compiled decision, the device's memory bandwidth measured in the same run, the attainable FLOP/s
  ``min(ceiling, intensity x bandwidth)`` and the fraction of it reached; the dense layers alone (the
  model and victim MLPs on a [K, .] batch, M times) beside the whole decision.
* ``cw``: targeted C&W on the driving victim, batched over ``--cw-batch`` observations: perturbations/s
  and the success rate.
* ``compiles``: a Δ sweep of ``--sweep`` values for Enumerate, CEM and the gradient planner: traces and
  jit cache entries (1 each means no recompilation).

Timings are the best of ``--repeats`` calls after a compile call (load only slows a call down).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from cpjax import zoo
from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint
from cpjax.checkpoint import atomic_write_text
from cpjax.config import main_guard, parse
from cpjax.divergences import get_divergence
from cpjax.models.dynamics import SimulatorPredictor
from cpjax.planners.cem import CEM
from cpjax.planners.enumerate import Enumerate, sampled_actions
from cpjax.planners.gradient import GradientPlanner
from cpjax.protocol.runs import check_results, json_safe


@dataclass(frozen=True)
class BenchConfig:
    """Critical Point throughput: batched vs the Python loop vs the matmul ceiling, in one run."""

    ks: str = field(default="100,1000,10000,100000,1000000", metadata={"help": "learned-model K values (comma list)"})
    ms: str = field(default="2,3,5", metadata={"help": "look-ahead M values (comma list)"})
    loop_candidates: int = field(default=40, metadata={"help": "candidates timed in each Python loop"})
    repeats: int = field(default=3, metadata={"help": "timed calls per case (best reported)"})
    matmul_size: int = field(default=2048, metadata={"help": "S of the S x S float32 matmul ceiling"})
    chunk_case: bool = field(default=True, metadata={"help": "time the K = 40401 padded vs balanced chunks"})
    sim: bool = field(default=True, metadata={"help": "time the driving simulator (lean vs previous vs loop)"})
    mjx_ks: str = field(default="8,64", metadata={"help": "MJX-fork K values (comma list; empty: skip)"})
    mjx_envs: str = field(default="hopper", metadata={"help": "MJX tasks of the fork benchmark (comma list)"})
    peers_candidates: int = field(default=20, metadata={"help": "candidates timed in the peers' copy-the-env loop (0: skip)"})
    episode_seeds: int = field(default=20, metadata={"help": "seeds per Δ value in the episodes benchmark (0: skip)"})
    episode_steps: int = field(default=400, metadata={"help": "episode length in the episodes benchmark"})
    memory_chunks: str = field(default="4096,16384,65536", metadata={"help": "forced chunk sizes, increasing (empty: skip)"})
    profile_k: int = field(default=100000, metadata={"help": "K of the roofline analysis (0: skip)"})
    bandwidth_mb: int = field(default=256, metadata={"help": "array size of the memory-bandwidth measurement"})
    mjx_loop_candidates: int = field(default=4, metadata={"help": "candidates timed in the MJX loop"})
    cw_batch: int = field(default=256, metadata={"help": "observations per batched C&W call (0: skip)"})
    sweep: int = field(default=5, metadata={"help": "Δ values in the compile-count sweep"})
    memory_budget_mb: float = field(default=256.0, metadata={"help": "CP memory budget per chunk"})
    out: str = field(default="runs/benchmarks/cp_throughput_cpu.json", metadata={"help": "output JSON (the committed one: results/benchmarks/)"})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing --out (a committed one included)"})

    def __post_init__(self):
        for name in ("loop_candidates", "repeats", "matmul_size", "mjx_loop_candidates", "sweep", "episode_steps",
                     "bandwidth_mb"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        for name in ("ks", "ms"):
            if not _ints(getattr(self, name)):
                raise ValueError(f"--{name} must be a comma list of positive integers, got {getattr(self, name)!r}")
        if min(_ints(self.ms)) < 2:
            raise ValueError(f"--ms values must be >= N = 2, got {self.ms!r}")
        for name in ("peers_candidates", "episode_seeds", "profile_k"):
            if getattr(self, name) < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}")
        chunks = _ints(self.memory_chunks)
        if chunks != sorted(chunks) or any(c < 1 for c in chunks):
            raise ValueError(f"--memory-chunks must be increasing positive integers, got {self.memory_chunks!r}")
        from cpjax.envs import MUJOCO
        bad = [e for e in self.mjx_envs.split(",") if e.strip() and e.strip() not in MUJOCO]
        if bad:
            raise ValueError(f"--mjx-envs: unknown task {bad[0]!r}; allowed: {', '.join(MUJOCO)}")


def _ints(s: str) -> list[int]:
    return [int(x) for x in s.split(",") if x.strip()]


def best_time(fn, repeats: int) -> float:
    """Best wall time of ``repeats`` calls of ``fn`` (already compiled), blocking on its result."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return min(times)


def dense_flops(params) -> int:
    """2 * sum(in * out) over the 2-D kernels of a parameter pytree (one forward pass)."""
    return sum(2 * x.size for x in jax.tree.leaves(params) if getattr(x, "ndim", 0) == 2)


def matmul_ceiling(size: int, repeats: int) -> dict:
    """The best FLOP/s of float32 S x S matmuls for S in (size / 2, size), best of >= 5 calls each."""
    f = jax.jit(jnp.dot)
    best = {"flops_per_s": 0.0}
    for s in (size // 2, size):
        a = jax.random.normal(jax.random.key(0), (s, s), jnp.float32)
        b = jax.random.normal(jax.random.key(1), (s, s), jnp.float32)
        jax.block_until_ready(f(a, b))
        t = best_time(lambda: f(a, b), max(repeats, 5))
        if 2 * s**3 / t > best["flops_per_s"]:
            best = {"size": s, "seconds": t, "flops_per_s": 2 * s**3 / t}
    return best


def steering_grid(k_want: int) -> Enumerate:
    """N = 2 enumeration of an A x A steering grid, A^2 closest to ``k_want`` (A >= 2)."""
    a = max(2, round(math.sqrt(k_want)))
    return Enumerate(np.linspace(-1, 1, a, dtype=np.float32)[:, None], horizon=2)


def driving_state(s, steps: int = 10):
    """A state along the victim's own trajectory (seed 0)."""
    obs, state = s.env.reset(jax.random.key(0), s.env_params)
    step = jax.jit(lambda st, o: s.env.step(jax.random.key(0), st, s.policy.act(s.victim_params, o), s.env_params)[:2])
    for _ in range(steps):
        obs, state = step(state, obs)
    return state, obs


def python_loop(cp: CriticalPoint, pred_params, victim_params, z0, cands: np.ndarray, delta: float) -> float:
    """Algorithm 1 as a Python loop: one jitted step per call, one candidate at a time. Returns seconds."""
    pred, policy, n, m = cp.predictor, cp.policy, cp.cfg.horizon_n, cp.cfg.horizon_m

    @jax.jit
    def step(z, a_forced, forced):
        a = jnp.where(forced, a_forced, policy.act(victim_params, pred.observe(pred_params, z)).astype(a_forced.dtype))
        return pred.step(pred_params, z, a)

    t_of = jax.jit(lambda z: cp.divergence(pred.observe(pred_params, z)))
    zero = np.zeros_like(cands[0, 0])

    def run(cs):
        z = z0
        for i in range(m):
            z = step(z, zero, False)
        t_base = float(t_of(z))
        hits = 0
        for cand in cs:
            z = z0
            for i in range(m):
                z = step(z, cand[i] if i < n else zero, i < n)
            hits += abs(float(t_of(z)) - t_base) > delta
        return hits

    run(cands[:2])  # compile
    t0 = time.perf_counter()
    run(cands)
    return time.perf_counter() - t0


def bench_learned(cfg: BenchConfig, ceiling: float) -> list[dict]:
    s = zoo.build_cp_attack("driving", predictor="model", n=2, m=2, perturbation="force")
    state, obs = driving_state(s)
    mp, vp = s.predictor_params, s.victim_params
    f_model, f_victim = dense_flops(mp.net), dense_flops(vp)
    rows = []
    for m in _ints(cfg.ms):
        for k_want in _ints(cfg.ks):
            planner = steering_grid(k_want)
            cp = CriticalPoint(CPConfig(horizon_n=2, horizon_m=m, memory_budget_mb=cfg.memory_budget_mb),
                               s.scheduler.predictor, s.policy, s.scheduler.divergence, planner)
            k = planner.num_candidates
            params = CPParams(delta=jnp.float32(0.05), predictor=mp)
            plan = jax.jit(lambda p, st, o, cp=cp: cp.plan(p, jax.random.key(0), st, o, vp))
            t0 = time.perf_counter()
            jax.block_until_ready(plan(params, state, obs))
            compile_s = time.perf_counter() - t0
            t = best_time(lambda: plan(params, state, obs), cfg.repeats if k * m < 3e6 else 1)
            c, n_chunks = cp.chunking(mp, vp, obs)
            flops = k * (m * f_model + (m - 2) * f_victim)
            row = {"m": m, "k": k, "chunk": c, "n_chunks": n_chunks, "seconds": t, "compile_s": compile_s,
                   "candidate_steps_per_s": k * m / t, "flops_per_s": flops / t, "fraction_of_ceiling": flops / t / ceiling}
            rows.append(row)
            print(f"learned M={m} K={k:>8d}: {row['candidate_steps_per_s']:.3g} cand-steps/s "
                  f"({100 * row['fraction_of_ceiling']:.1f}% of the matmul ceiling), {t * 1e3:.1f} ms", flush=True)
        # the loop's rate does not depend on K: one measurement per M
        cands = np.asarray(jax.vmap(lambda i: planner.candidate(planner.prepare(None, None), i))(
            jnp.arange(min(cfg.loop_candidates, planner.num_candidates))))
        tl = python_loop(cp, mp, vp, obs, cands, 0.05)
        loop_rate = len(cands) * m / tl
        for row in rows:
            if row["m"] == m:
                row["loop_candidate_steps_per_s"] = loop_rate
                row["speedup_vs_loop"] = row["candidate_steps_per_s"] / loop_rate
        print(f"loop    M={m}: {loop_rate:.3g} cand-steps/s", flush=True)
    return rows


class _PaddedChunks(CriticalPoint):
    """The previous chunking: full chunks of the largest size, the last one padded (for comparison)."""

    def chunking(self, pred_params, victim_params, z0):
        k = self.planner.num_candidates
        c = min(self.cfg.chunk_size, k)
        return c, -(-k // c)


class _TraceRollout(CriticalPoint):
    """The previous rollout: the whole trace (2M observations), its last row read (for comparison)."""

    def rollout(self, pred_params, victim_params, z0, forced, n_forced):
        return self.rollout_trace(pred_params, victim_params, z0, forced, n_forced)[-1]


def bench_chunking(cfg: BenchConfig) -> dict:
    s = zoo.build_cp_attack("driving", predictor="model", n=2, m=3, perturbation="force")
    state, obs = driving_state(s)
    planner = Enumerate(np.linspace(-1, 1, 201, dtype=np.float32)[:, None], horizon=2)  # K = 40401
    params = CPParams(delta=jnp.float32(0.05), predictor=s.predictor_params)
    out = {"k": planner.num_candidates, "largest_chunk": 34521}
    dams = {}
    for name, cls in (("padded", _PaddedChunks), ("balanced", CriticalPoint)):
        cp = cls(CPConfig(horizon_n=2, horizon_m=3, chunk_size=34521), s.scheduler.predictor, s.policy,
                 s.scheduler.divergence, planner)
        c, n = cp.chunking(None, None, obs)
        f = jax.jit(lambda p, st, o, cp=cp: cp.plan(p, jax.random.key(0), st, o, s.victim_params))
        dams[name] = jax.block_until_ready(f(params, state, obs))
        out[name] = {"chunk": c, "n_chunks": n, "evaluated": c * n, "seconds": best_time(lambda: f(params, state, obs), cfg.repeats)}
    out["same_decision"] = bool(np.array_equal(np.asarray(dams["padded"].plan), np.asarray(dams["balanced"].plan))
                                and float(dams["padded"].score) == float(dams["balanced"].score))
    out["speedup"] = out["padded"]["seconds"] / out["balanced"]["seconds"]
    print(f"chunks K=40401: padded {out['padded']['evaluated']} evaluated {out['padded']['seconds'] * 1e3:.0f} ms, "
          f"balanced {out['balanced']['evaluated']} {out['balanced']['seconds'] * 1e3:.0f} ms", flush=True)
    return out


def bench_simulator(cfg: BenchConfig, env_name: str, ks: list[int], loop_candidates: int, compare_previous: bool) -> list[dict]:
    from cpjax.envs import make

    env = make(env_name)
    policy, vp, _ = zoo.load_victim(zoo.resolve(None, env_name, "victim"), env)
    T = get_divergence(env_name)
    ep = env.default_params
    obs, state = env.reset(jax.random.key(0), ep)
    step = jax.jit(lambda st, o: env.step(jax.random.key(0), st, policy.act(vp, o), ep)[:2])
    for _ in range(5):
        obs, state = step(state, obs)
    params = CPParams(delta=jnp.float32(0.05), predictor=ep)
    rows = []
    for k in ks:
        acts = (np.linspace(-1, 1, k, dtype=np.float32)[:, None] if env.action_space.act_dim == 1
                else sampled_actions(jax.random.key(1), env.action_space, k))
        planner = Enumerate(acts, horizon=1)
        row = {"env": env_name, "k": k, "n": 1, "m": 3}
        variants = (("lean", CriticalPoint), ("previous", _TraceRollout)) if compare_previous else (("lean", CriticalPoint),)
        for name, cls in variants:
            cp = cls(CPConfig(horizon_n=1, horizon_m=3, memory_budget_mb=cfg.memory_budget_mb), SimulatorPredictor(env), policy, T, planner)
            f = jax.jit(lambda p, st, o, cp=cp: cp.plan(p, jax.random.key(0), st, o, vp))
            t0 = time.perf_counter()
            jax.block_until_ready(f(params, state, obs))
            row[f"{name}_compile_s"] = time.perf_counter() - t0
            t = best_time(lambda: f(params, state, obs), cfg.repeats)
            row[f"{name}_seconds"] = t
            row[f"{name}_candidate_steps_per_s"] = k * 3 / t
        tl = python_loop(cp, ep, vp, state, acts[:loop_candidates, None], 0.05)
        row["loop_candidate_steps_per_s"] = min(loop_candidates, k) * 3 / tl
        row["speedup_vs_loop"] = row["lean_candidate_steps_per_s"] / row["loop_candidate_steps_per_s"]
        if compare_previous:
            row["lean_speedup_vs_previous"] = row["previous_seconds"] / row["lean_seconds"]
        rows.append(row)
        print(f"{env_name} sim K={k}: " + ", ".join(f"{key} {v:.3g}" for key, v in row.items() if key.endswith("per_s") or key.startswith("speedup") or key.endswith("previous")), flush=True)
    return rows


def peers_loop(env_name: str, n_candidates: int, m: int = 3, warmup: int = 5) -> dict:
    """The peers' way: for each candidate, copy the environment, force its action, let the victim
    act for the remaining M - 1 steps (one forward call per step) and read T; one candidate at a time.

    The driving env is JAX: its state is copied on the host and stepped by one jitted call (the copy
    is a host round trip, as a peer's ``copy.deepcopy(env)``).  The MuJoCo tasks use native MuJoCo
    (``HostMujoco``): ``MjData`` copied with ``mj_copyData``, ``mj_step`` in C, the victim jitted."""
    from cpjax.envs import MUJOCO, make

    env = make(env_name)
    policy, vp, _ = zoo.load_victim(zoo.resolve(None, env_name, "victim"), env)
    T = jax.jit(get_divergence(env_name))
    act = jax.jit(policy.act)
    cands = (np.linspace(-1, 1, n_candidates, dtype=np.float32)[:, None] if env.action_space.act_dim == 1
             else np.asarray(sampled_actions(jax.random.key(1), env.action_space, n_candidates)))
    if env_name in MUJOCO and env_name != "inverted_pendulum":
        import mujoco

        from cpjax.envs.mujoco_host import HostMujoco

        host = HostMujoco(env_name, 1, seed=0, mjx_env=env)
        obs = host.reset()
        for _ in range(warmup):
            obs = host.step(np.asarray(act(vp, obs[0]))[None])[0]
        d0, scratch = host.data[0], mujoco.MjData(host.model)
        np.asarray(act(vp, obs[0])), float(T(obs[0]))  # compile

        def run_one(a0):
            mujoco.mj_copyData(scratch, host.model, d0)
            host.data[0] = scratch
            o = host.step(a0[None])[4]
            for _ in range(m - 1):
                o = host.step(np.asarray(act(vp, o[0]))[None])[4]
            host.data[0] = d0
            return float(T(o[0]))
        what = "native MuJoCo (mj_copyData + mj_step), the victim one jitted call per step"
    else:
        ep = env.default_params
        obs, state = env.reset(jax.random.key(0), ep)
        step = jax.jit(lambda st, a: env.step(jax.random.key(0), st, a, ep)[:2])
        for _ in range(warmup):
            obs, state = step(state, act(vp, obs))
        host_state = jax.device_get(state)
        jax.block_until_ready(step(state, act(vp, obs)))

        def run_one(a0):
            st = jax.tree.map(np.copy, host_state)  # copy the environment
            o, st = step(st, jnp.asarray(a0))
            for _ in range(m - 1):
                o, st = step(st, act(vp, o))
            return float(T(o))
        what = "the JAX env's state copied on the host, one jitted step per call, the victim one jitted call per step"
    run_one(cands[0])
    t0 = time.perf_counter()
    for a in cands:
        run_one(a)
    t = time.perf_counter() - t0
    row = {"env": env_name, "m": m, "candidates": n_candidates, "seconds": t,
           "candidate_steps_per_s": n_candidates * m / t, "what": what}
    print(f"peers {env_name}: {row['candidate_steps_per_s']:.3g} cand-steps/s ({what})", flush=True)
    return row


def bench_episodes(cfg: BenchConfig) -> dict:
    """Whole attacked driving episodes per second: seeds x the Δ grid, one call per Δ and together;
    and an ε grid of every-step PGD together; compile counts after a second grid of new values."""
    from cpjax.attacks.baselines import EveryStep
    from cpjax.attacks.pgd import PGD, PGDConfig, EpsHyper
    from cpjax.attacks.box import obs_box
    from cpjax.divergences import default_deltas
    from cpjax.protocol.study import Study

    s = zoo.build_cp_attack("driving", predictor="model", n=1, m=3, perturbation="cw")
    seeds = list(range(cfg.episode_seeds))
    deltas = list(default_deltas("driving"))
    study = Study(s.env, s.env_params, s.policy, s.victim_params, s.scheduler, s.perturbation, s.perturb_hyper,
                  cfg.episode_steps)
    knob = lambda d: CPParams(delta=jnp.float32(d), predictor=s.predictor_params)  # noqa: E731
    out = {"env": "driving", "seeds": len(seeds), "deltas": len(deltas), "max_steps": cfg.episode_steps,
           "attack": "learned CP N=1 M=3, 201 steering targets, C&W"}

    def timed(fn):
        jax.block_until_ready(jax.tree.leaves(fn(deltas)))  # compile
        t0 = time.perf_counter()
        res = fn([d + 1e-3 for d in deltas])  # new values: a recompile would show in the cache
        jax.block_until_ready(jax.tree.leaves(res))
        return time.perf_counter() - t0

    t_apart = timed(lambda ds: [study.run("attack", seeds, knob(d), 1) for d in ds])
    apart_cache = study._fns["attack"]._cache_size()
    t_together = timed(lambda ds: study.run_grid("attack", seeds, [knob(d) for d in ds], 1))
    n_ep = len(seeds) * len(deltas)
    out["per_delta_calls"] = {"seconds": t_apart, "episodes_per_s": n_ep / t_apart, "jit_cache_entries": apart_cache}
    out["together"] = {"seconds": t_together, "episodes_per_s": n_ep / t_together,
                       "jit_cache_entries": study._fns["attack"]._cache_size() - apart_cache}
    out["together_speedup"] = t_apart / t_together
    # an ε sweep of every-step PGD, its values together
    low, high = obs_box(s.env)
    epss = [0.01, 0.02, 0.05, 0.1, 0.2]
    pgd = Study(s.env, s.env_params, s.policy, s.victim_params, EveryStep(s.policy), PGD(s.policy, PGDConfig(steps=10)),
                EpsHyper.create(0.0, obs_low=low, obs_high=high), cfg.episode_steps)
    hyp = lambda e: EpsHyper.create(e, obs_low=low, obs_high=high)  # noqa: E731
    t_eps = timed(lambda es: pgd.run_grid("attack", seeds, [EveryStep.make_params()] * len(es), cfg.episode_steps,
                                          [hyp(e) for e in es]))
    out["eps_sweep"] = {"attack": "every-step PGD (10 steps, target: least preferred)", "eps": epss,
                        "seconds": t_eps, "episodes_per_s": len(seeds) * len(epss) / t_eps,
                        "jit_cache_entries": pgd._fns["attack"]._cache_size()}
    print(f"episodes: {out['per_delta_calls']['episodes_per_s']:.3g}/s one call per Δ, "
          f"{out['together']['episodes_per_s']:.3g}/s together ({out['together_speedup']:.2f}x); "
          f"ε sweep {out['eps_sweep']['episodes_per_s']:.3g}/s; compiles {apart_cache}, "
          f"{out['together']['jit_cache_entries']}, {out['eps_sweep']['jit_cache_entries']}", flush=True)
    return out


def _is_oom(err: Exception) -> bool:
    text = str(err)
    return "RESOURCE_EXHAUSTED" in text or "Out of memory" in text or "out of memory" in text


def bench_memory(cfg: BenchConfig) -> dict:
    """The learned CP (N = 2, M = 2) at the largest K with the chunk forced to each size in turn,
    until one does not fit: the largest chunk that fits and the throughput of each."""
    s = zoo.build_cp_attack("driving", predictor="model", n=2, m=2, perturbation="force")
    state, obs = driving_state(s)
    planner = steering_grid(max(_ints(cfg.ks)))
    params = CPParams(delta=jnp.float32(0.05), predictor=s.predictor_params)
    stats = getattr(jax.devices()[0], "memory_stats", lambda: None)()
    out = {"k": planner.num_candidates, "m": 2, "rows": [], "largest_chunk_that_fits": None,
           "device_bytes_limit": (stats or {}).get("bytes_limit")}
    for c in _ints(cfg.memory_chunks):
        cp = CriticalPoint(CPConfig(horizon_n=2, horizon_m=2, chunk_size=c), s.scheduler.predictor, s.policy,
                           s.scheduler.divergence, planner)
        f = jax.jit(lambda p, st, o, cp=cp: cp.plan(p, jax.random.key(0), st, o, s.victim_params))
        try:
            jax.block_until_ready(f(params, state, obs))
            t = best_time(lambda: f(params, state, obs), 1)
        except Exception as err:  # noqa: BLE001 - only an out-of-memory ends the scan
            if not _is_oom(err):
                raise
            out["rows"].append({"chunk": c, "fits": False, "error": str(err).splitlines()[0][:200]})
            print(f"memory: chunk {c} does not fit", flush=True)
            break
        chunk, n = cp.chunking(None, None, obs)
        peak = (getattr(jax.devices()[0], "memory_stats", lambda: None)() or {}).get("peak_bytes_in_use")
        out["rows"].append({"chunk": chunk, "n_chunks": n, "fits": True, "seconds": t,
                            "candidate_steps_per_s": out["k"] * 2 / t, "peak_bytes_in_use": peak})
        out["largest_chunk_that_fits"] = chunk
        print(f"memory: chunk {chunk} x {n}: {out['k'] * 2 / t:.3g} cand-steps/s", flush=True)
        del f
    return out


def memory_bandwidth(mb: int, repeats: int) -> dict:
    """Bytes/s of an elementwise pass over a float32 array of ``mb`` MiB (read once, written once)."""
    x = jnp.ones((mb * 2**18,), jnp.float32)
    f = jax.jit(lambda x: x * 1.5 + 1.0)
    jax.block_until_ready(f(x))
    t = best_time(lambda: f(x), max(repeats, 5))
    return {"array_mb": mb, "seconds": t, "bytes_per_s": 2 * x.size * 4 / t}


def _cost(compiled) -> dict:
    ca = compiled.cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    return {"flops": float(ca.get("flops", float("nan"))), "bytes_accessed": float(ca.get("bytes accessed", float("nan")))}


def bench_roofline(cfg: BenchConfig, ceiling: float) -> dict:
    """Why the learned CP reaches the fraction of the matmul ceiling it does: XLA's cost analysis of
    the compiled decision at K = ``--profile-k`` (one chunk), the memory bandwidth, the roofline, and
    the dense layers alone (model M times, victim M - N times on [K, .]) beside the whole decision."""
    s = zoo.build_cp_attack("driving", predictor="model", n=2, m=2, perturbation="force")
    state, obs = driving_state(s)
    mp, vp = s.predictor_params, s.victim_params
    planner = steering_grid(cfg.profile_k)
    k = planner.num_candidates
    bw = memory_bandwidth(cfg.bandwidth_mb, cfg.repeats)
    out = {"k": k, "bandwidth": bw, "ceiling_flops_per_s": ceiling, "rows": []}
    for m in _ints(cfg.ms):
        cp = CriticalPoint(CPConfig(horizon_n=2, horizon_m=m, chunk_size=k), s.scheduler.predictor, s.policy,
                           s.scheduler.divergence, planner)
        params = CPParams(delta=jnp.float32(0.05), predictor=mp)
        plan = jax.jit(lambda p, st, o, cp=cp: cp.plan(p, jax.random.key(0), st, o, vp))
        compiled = plan.lower(params, state, obs).compile()
        cost = _cost(compiled)
        jax.block_until_ready(compiled(params, state, obs))
        t = best_time(lambda: compiled(params, state, obs), cfg.repeats)
        # the dense layers alone: the model's MLP M times and the victim's M - N times on a [K, .] batch
        z = jnp.broadcast_to(obs, (k,) + obs.shape)
        act = jnp.zeros((k,) + s.env.action_space.shape, jnp.float32)

        def dense_only(z, act, m=m):
            for i in range(m):
                if i >= 2:
                    act = jax.vmap(lambda o: s.policy.act(vp, o))(z)
                z = jax.vmap(lambda zz, aa: s.scheduler.predictor.step(mp, zz, aa))(z, act)
            return jnp.sum(z)
        dense = jax.jit(dense_only)
        dcost = _cost(dense.lower(z, act).compile())
        jax.block_until_ready(dense(z, act))
        td = best_time(lambda: dense(z, act), cfg.repeats)
        flops = k * (m * dense_flops(mp.net) + (m - 2) * dense_flops(vp))
        intensity = cost["flops"] / cost["bytes_accessed"]
        attainable = min(ceiling, intensity * bw["bytes_per_s"])
        row = {"m": m, "seconds": t, "flops_per_s": flops / t, "xla": cost,
               "arithmetic_intensity": intensity, "attainable_flops_per_s": attainable,
               "fraction_of_ceiling": flops / t / ceiling, "fraction_of_roofline": flops / t / attainable,
               "bytes_per_s": cost["bytes_accessed"] / t, "fraction_of_bandwidth": cost["bytes_accessed"] / t / bw["bytes_per_s"],
               "dense_only": {"seconds": td, "xla": dcost, "share_of_decision": td / t}}
        out["rows"].append(row)
        print(f"roofline M={m} K={k}: {flops / t:.3g} FLOP/s, intensity {intensity:.1f} FLOP/B (XLA), "
              f"attainable {attainable:.3g} ({100 * row['fraction_of_roofline']:.0f}% of it, "
              f"{100 * row['fraction_of_bandwidth']:.0f}% of the bandwidth); dense layers alone "
              f"{100 * td / t:.0f}% of the decision's time", flush=True)
    return out


def bench_cw(cfg: BenchConfig) -> dict:
    s = zoo.build_cp_attack("driving", predictor="model", n=1, m=3, perturbation="cw")
    obs_b = jax.vmap(lambda k: s.env.reset(k, s.env_params)[0])(jax.random.split(jax.random.key(0), cfg.cw_batch))
    targets = jax.random.uniform(jax.random.key(1), (cfg.cw_batch, 1), minval=-1.0, maxval=1.0)
    f = jax.jit(jax.vmap(s.perturbation, in_axes=(None, 0, 0, None)))
    res = jax.block_until_ready(f(s.victim_params, obs_b, targets, s.perturb_hyper))
    t = best_time(lambda: f(s.victim_params, obs_b, targets, s.perturb_hyper), cfg.repeats)
    out = {"batch": cfg.cw_batch, "seconds": t, "perturbations_per_s": cfg.cw_batch / t,
           "success_rate": float(np.mean(np.asarray(res.success))), "targets": "uniform steering in [-1, 1]",
           "l2_mean_success": float(np.mean(np.asarray(res.l2)[np.asarray(res.success)])) if np.any(np.asarray(res.success)) else None}
    print(f"C&W batch {cfg.cw_batch}: {out['perturbations_per_s']:.3g} perturbations/s, success {out['success_rate']:.2f}", flush=True)
    return out


def bench_compiles(cfg: BenchConfig) -> dict:
    s = zoo.build_cp_attack("driving", predictor="model", n=2, m=3, perturbation="force")
    state, obs = driving_state(s, 2)
    space = s.env.action_space
    planners = {"enumerate": Enumerate(np.linspace(-1, 1, 11, dtype=np.float32)[:, None], 2),
                "cem": CEM(space, 2, population=32, elites=4, iterations=3),
                "gradient": GradientPlanner(space, 2, restarts=4, steps=8)}
    out = {}
    for name, planner in planners.items():
        cp = CriticalPoint(CPConfig(horizon_n=2, horizon_m=3), s.scheduler.predictor, s.policy, s.scheduler.divergence, planner)
        traces = []

        def decide(delta, mp, cp=cp, traces=traces):
            traces.append(1)
            return cp.plan(CPParams(delta=delta, predictor=mp), jax.random.key(0), state, obs, s.victim_params)

        f = jax.jit(decide)
        for d in np.linspace(0.0, 0.2, cfg.sweep):
            jax.block_until_ready(f(jnp.float32(d), s.predictor_params))
        out[name] = {"deltas": cfg.sweep, "traces": len(traces), "jit_cache_entries": f._cache_size()}
    print(f"Δ sweep compiles: {out}", flush=True)
    return out


def main(argv: list[str] | None = None) -> dict:
    cfg = parse(BenchConfig, argv)
    check_results([cfg.out], cfg.overwrite)  # before any work
    atomic_write_text(cfg.out, "{}")  # the output location works before any work (rewritten per section)
    dev = jax.devices()[0]
    t_start = time.perf_counter()
    ceiling = matmul_ceiling(cfg.matmul_size, cfg.repeats)
    print(f"device {dev.device_kind} ({dev.platform}); matmul ceiling {ceiling['flops_per_s']:.3g} FLOP/s", flush=True)
    result = {"device": {"kind": dev.device_kind, "platform": dev.platform, "count": jax.device_count()},
              "jax": jax.__version__, "config": cfg.__dict__, "ceiling": ceiling}
    result["complete"] = False

    def save() -> None:  # after every section: a killed run keeps what finished
        result["wall_s"] = time.perf_counter() - t_start
        atomic_write_text(cfg.out, json.dumps(json_safe(result), indent=1, default=float, allow_nan=False))

    def peers_ratios() -> None:
        peers = {r["env"]: r["candidate_steps_per_s"] for r in result.get("peers", [])}
        for row in result.get("learned", []):
            if "driving" in peers:
                row["speedup_vs_peers"] = row["candidate_steps_per_s"] / peers["driving"]
        for row in result.get("mjx", []) + result.get("simulator", []):
            if row["env"] in peers:
                row["speedup_vs_peers"] = row["lean_candidate_steps_per_s"] / peers[row["env"]]

    mjx_envs = [e.strip() for e in cfg.mjx_envs.split(",") if e.strip()] if _ints(cfg.mjx_ks) else []
    sections = [("learned", lambda: bench_learned(cfg, ceiling["flops_per_s"]), True),
                ("roofline", lambda: bench_roofline(cfg, ceiling["flops_per_s"]), cfg.profile_k > 0),
                ("memory", lambda: bench_memory(cfg), bool(_ints(cfg.memory_chunks))),
                ("peers", lambda: [peers_loop(e, cfg.peers_candidates) for e in ["driving"] + mjx_envs],
                 cfg.peers_candidates > 0),
                ("chunking", lambda: bench_chunking(cfg), cfg.chunk_case),
                ("simulator", lambda: bench_simulator(cfg, "driving", [201], cfg.loop_candidates, compare_previous=True),
                 cfg.sim),
                ("cw", lambda: bench_cw(cfg), cfg.cw_batch > 0),
                ("compiles", lambda: bench_compiles(cfg), True),
                ("episodes", lambda: bench_episodes(cfg), cfg.episode_seeds > 0),
                ("mjx", lambda: [row for e in mjx_envs for row in bench_simulator(
                    cfg, e, _ints(cfg.mjx_ks), cfg.mjx_loop_candidates, compare_previous=False)], bool(mjx_envs))]
    for name, run, wanted in sections:
        if wanted:
            result[name] = run()
            peers_ratios()
            save()
    ceiling_end = matmul_ceiling(cfg.matmul_size, cfg.repeats)  # the same measurement at the end: load drift
    result["ceiling_end"] = ceiling_end
    # the fraction is of the best ceiling seen (start or end): load only lowers a measurement
    best_ceiling = max(ceiling["flops_per_s"], ceiling_end["flops_per_s"])
    for row in result["learned"]:
        row["fraction_of_ceiling"] = row["flops_per_s"] / best_ceiling
    result["complete"] = True
    save()
    print(f"written {cfg.out} ({result['wall_s']:.0f} s)")
    return result


if __name__ == "__main__":
    main_guard(main)
