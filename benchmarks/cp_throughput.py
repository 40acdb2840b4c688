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
from cpjax.cli import main_guard, parse
from cpjax.divergences import get_divergence
from cpjax.models.dynamics import SimulatorPredictor
from cpjax.planners.cem import CEM
from cpjax.planners.enumerate import Enumerate, sampled_actions
from cpjax.planners.gradient import GradientPlanner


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
    mjx_ks: str = field(default="8,64", metadata={"help": "hopper MJX-fork K values (comma list; empty: skip)"})
    mjx_loop_candidates: int = field(default=4, metadata={"help": "candidates timed in the MJX loop"})
    cw_batch: int = field(default=256, metadata={"help": "observations per batched C&W call (0: skip)"})
    sweep: int = field(default=5, metadata={"help": "Δ values in the compile-count sweep"})
    memory_budget_mb: float = field(default=256.0, metadata={"help": "CP memory budget per chunk"})
    out: str = field(default="results/benchmarks/cp_throughput_cpu.json", metadata={"help": "output JSON"})

    def __post_init__(self):
        for name in ("loop_candidates", "repeats", "matmul_size", "mjx_loop_candidates", "sweep"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        for name in ("ks", "ms"):
            if not _ints(getattr(self, name)):
                raise ValueError(f"--{name} must be a comma list of positive integers, got {getattr(self, name)!r}")
        if min(_ints(self.ms)) < 2:
            raise ValueError(f"--ms values must be >= N = 2, got {self.ms!r}")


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
            a = max(2, round(math.sqrt(k_want)))
            planner = Enumerate(np.linspace(-1, 1, a, dtype=np.float32)[:, None], horizon=2)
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
    dev = jax.devices()[0]
    t_start = time.perf_counter()
    ceiling = matmul_ceiling(cfg.matmul_size, cfg.repeats)
    print(f"device {dev.device_kind} ({dev.platform}); matmul ceiling {ceiling['flops_per_s']:.3g} FLOP/s", flush=True)
    result = {"device": {"kind": dev.device_kind, "platform": dev.platform, "count": jax.device_count()},
              "jax": jax.__version__, "config": cfg.__dict__, "ceiling": ceiling}
    result["learned"] = bench_learned(cfg, ceiling["flops_per_s"])
    if cfg.chunk_case:
        result["chunking"] = bench_chunking(cfg)
    if cfg.sim:
        result["simulator"] = bench_simulator(cfg, "driving", [201], cfg.loop_candidates, compare_previous=True)
    if _ints(cfg.mjx_ks):
        result["mjx"] = bench_simulator(cfg, "hopper", _ints(cfg.mjx_ks), cfg.mjx_loop_candidates, compare_previous=False)
    if cfg.cw_batch:
        result["cw"] = bench_cw(cfg)
    result["compiles"] = bench_compiles(cfg)
    ceiling_end = matmul_ceiling(cfg.matmul_size, cfg.repeats)  # the same measurement at the end: load drift
    result["ceiling_end"] = ceiling_end
    # the fraction is of the best ceiling seen (start or end): load only lowers a measurement
    best_ceiling = max(ceiling["flops_per_s"], ceiling_end["flops_per_s"])
    for row in result["learned"]:
        row["fraction_of_ceiling"] = row["flops_per_s"] / best_ceiling
    result["wall_s"] = time.perf_counter() - t_start
    atomic_write_text(cfg.out, json.dumps(result, indent=1, default=float))
    print(f"written {cfg.out} ({result['wall_s']:.0f} s)")
    return result


if __name__ == "__main__":
    main_guard(main)
