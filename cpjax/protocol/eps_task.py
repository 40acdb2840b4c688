"""One task of the ε table (``cpjax eps-table``, :mod:`cpjax.studies.eps_table`): the every-step attacks,
the critic attack, the ε-bounded CP and its matched controls on one MuJoCo task, each batch of
episodes one jitted call, cached per chunk of seeds so an interrupted run resumes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from cpjax import zoo
from cpjax.attacks.baselines import EveryStep, MatchedTiming, matched_starts
from cpjax.attacks.box import obs_box
from cpjax.attacks.critical_point import CPParams
from cpjax.attacks.episode import AttackParams, EpisodeConfig, EpisodeMetrics, make_episode_fn
from cpjax.attacks.eps_cp import EpsCPParams, EpsCriticalPoint
from cpjax.attacks.pgd import PGD, ChoiceHyper, Choice, EpsHyper, PGDConfig, UniformNoise, victim_obs_scale
from cpjax.checkpoint import atomic_write_text
from cpjax.protocol.study import Seeds, compare_with_control, episode_rows, select_best, summarize
from cpjax.sharding import call_padded, make_mesh, resolve_devices, shard_batched
from cpjax.protocol.runs import json_safe, read_json

EVERY_STEP = ("random", "fgsm", "pgd", "mad")  # the literature's every-step attacks
CALL_OVERHEAD = 10  # episodes' worth of time one extra jitted call costs (for choosing the batch size)


# ------------------------------------------------------------------------------------ one task
class ChunkCache:
    """Finished batches of episodes, kept in a JSON file under the run's identity (another identity
    starts it empty): ``get(key)`` / ``put(key, metrics)``, each put written atomically."""

    def __init__(self, path: Path, identity: dict):
        self.path, self.identity, self.chunks = Path(path), identity, {}
        if self.path.exists():
            prev = read_json(self.path, "partial", fields={"identity": dict, "chunks": dict})
            if prev.get("identity") == identity:
                self.chunks = prev["chunks"]

    def get(self, key: str) -> EpisodeMetrics | None:
        c = self.chunks.get(key)
        return None if c is None else EpisodeMetrics(**{k: np.asarray(v, dtype=c["dtypes"][k]) for k, v in c["values"].items()})

    def put(self, key: str, m: EpisodeMetrics) -> None:
        fields = {f.name: np.asarray(getattr(m, f.name)) for f in dataclasses.fields(m)}
        self.chunks[key] = {"values": {k: v.tolist() for k, v in fields.items()},
                            "dtypes": {k: str(v.dtype) for k, v in fields.items()}}
        atomic_write_text(self.path, json.dumps(json_safe({"identity": self.identity, "chunks": self.chunks}), allow_nan=False) + "\n")

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


def chunk_key(desc: str, seeds: Sequence[int], params: Any) -> str:
    """A batch's digest: its label, its episodes' seeds and every leaf of its stacked knobs."""
    h = hashlib.sha256(f"{desc}|{list(seeds)}".encode())
    for leaf in jax.tree.leaves(params):
        a = np.asarray(leaf)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:24]


@dataclass
class _Batched:
    """A jitted episode function called on fixed-size batches of episodes (one compile); with a
    ``cache``, a batch run before (same seeds and knobs, same run) is read back, not run."""

    fn: Callable
    size: int
    env_params: Any
    victim_params: Any
    desc: str
    progress: bool
    calls: int = 0
    cache: ChunkCache | None = None
    mesh: Any = None  # a mesh: fn is shard_batched over it, size a multiple of its devices

    def __call__(self, seeds: Sequence[int], params: Sequence[AttackParams]) -> list:
        """Episodes of ``seeds[i]`` with the unbatched ``params[i]``; returns their ``EpisodeMetrics``
        one per episode (host numpy)."""
        out = []
        starts = range(0, len(seeds), self.size)
        for lo in tqdm(starts, desc=self.desc, unit="batch", disable=not self.progress, leave=False):
            chunk = list(range(lo, min(lo + self.size, len(seeds))))
            pad = chunk + [chunk[-1]] * (self.size - len(chunk))
            keys = jax.vmap(jax.random.key)(jnp.asarray([seeds[i] for i in pad], jnp.int32))
            p = jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *[params[i] for i in pad])
            key = chunk_key(self.desc, [seeds[i] for i in pad], p) if self.cache is not None else None
            m = self.cache.get(key) if key else None
            if m is None:
                args = (keys, self.env_params, self.victim_params, p)
                m = (self.fn(*args) if self.mesh is None else
                     call_padded(self.fn, self.mesh, args, (0, None, None, 0), out_axis=(0, 1)))[0]
                m = jax.device_get(m)
                self.calls += 1
                if key:
                    self.cache.put(key, m)
            out.extend(jax.tree.map(lambda x, j=j: x[j], m) for j in range(len(chunk)))
        return out


def batch_size(sizes: Sequence[int], cap: int) -> int:
    """One batch size (one compile) for calls of ``sizes`` episodes: the fewest padded episodes plus
    ``CALL_OVERHEAD`` per call, at most ``cap``."""
    def cost(b):
        return sum(-(-n // b) * (b + CALL_OVERHEAD) for n in sizes)
    return min(range(1, min(cap, max(sizes)) + 1), key=lambda b: (cost(b), -b))


def _rows(metrics: list, seeds: Sequence[int], **extra) -> list[dict]:
    stacked = jax.tree.map(lambda *xs: np.stack(xs), *metrics)
    return episode_rows(stacked, seeds, **extra)


def _victim_summary(manifest: dict) -> dict:
    """The manifest without its training history (which trainer, how many steps, its natural return)."""
    return {k: v for k, v in manifest.items() if not k.startswith("history")}


@dataclass
class _Task:
    """One task's victim in its world, shared by the three stages of ``run_task``."""

    cfg: Any
    name: str
    setup: Any  # zoo.AttackSetup: env, victim, CP with the learned model or native forks
    env_params: Any
    scale: np.ndarray  # [obs_dim] the victim's observation std (the unit of ε)
    seeds: Seeds
    cache: ChunkCache | None = None
    mesh: Any = None  # the episodes of each batch split over its devices (``--devices``)

    def hyper(self, eps: float, step: float, seed: int) -> EpsHyper:
        low, high = obs_box(self.setup.env)
        return EpsHyper.create(eps, self.scale, step=step, obs_low=low, obs_high=high, seed=seed)

    def batched(self, scheduler, perturbation, sizes: Sequence[int], what: str) -> _Batched:
        s, cfg = self.setup, self.cfg
        fn = make_episode_fn(EpisodeConfig(max_steps=cfg.max_steps), s.env, s.policy, scheduler, perturbation)
        size = batch_size(sizes, cfg.batch_episodes)
        if self.mesh is not None:  # each device runs its slice of a batch (metrics [B], traces [T, B])
            fn = shard_batched(fn, self.mesh, (0, None, None, 0), out_axis=(0, 1))
            size += -size % self.mesh.devices.size
        return _Batched(jax.jit(fn), size, self.env_params, s.victim_params, f"{self.name}: {what}", cfg.progress,
                        cache=self.cache, mesh=self.mesh)


def _every_step(task: _Task, epss: Sequence[float]) -> tuple[dict, dict, _Batched]:
    """The unattacked reference (tuning and test seeds) and the every-step attacks, in one compiled
    function; returns ``(reference, {(attack, ε): test rows}, the runner)``."""
    cfg, policy, seeds = task.cfg, task.setup.policy, task.seeds
    every = Choice((UniformNoise(policy, norm=cfg.norm), PGD.fgsm(policy, norm=cfg.norm),
                    PGD(policy, PGDConfig(steps=cfg.pgd_steps, objective="target", random_start=True, norm=cfg.norm)),
                    PGD.mad(policy, cfg.pgd_steps, norm=cfg.norm)))
    steps_of = (cfg.pgd_step, 1.0, cfg.pgd_step, cfg.pgd_step)  # FGSM: one full step

    def params(attack: str, eps: float | None, seed: int) -> AttackParams:
        options = tuple(task.hyper(eps or 0.0, s, seed) for s in steps_of)
        index = EVERY_STEP.index(attack) if attack in EVERY_STEP else 0
        return AttackParams(scheduler=EveryStep.make_params(), budget=jnp.int32(0 if eps is None else cfg.max_steps),
                            perturb=ChoiceHyper(index=jnp.int32(index), options=options))

    cells = [("unattacked", None, s) for s in seeds.tune + seeds.test]
    cells += [(a, e, s) for e in epss for a in EVERY_STEP for s in seeds.test]
    run = task.batched(EveryStep(policy, target=cfg.target), every, [len(cells)], "every-step")
    metrics = run([s for _, _, s in cells], [params(*c) for c in cells])

    def rows(attack, eps, ss):
        return _rows([m for (a, e, s), m in zip(cells, metrics) if a == attack and e == eps and s in ss], ss, knob=eps)

    reference = {"tune": rows("unattacked", None, seeds.tune), "test": rows("unattacked", None, seeds.test)}
    return reference, {(a, e): rows(a, e, seeds.test) for e in epss for a in EVERY_STEP}, run


def _critic_attack(task: _Task, epss: Sequence[float], critic_path: str) -> tuple[dict, _Batched]:
    """The every-step critic attack (PGD minimising the fitted ``Q(s, pi(s + δ))``, same steps, step
    size and random start as PGD) on the test seeds, in its own compiled function; returns
    ``({ε: test rows}, the runner)``."""
    cfg, policy, seeds = task.cfg, task.setup.policy, task.seeds
    critic, cparams, _ = zoo.load_critic(critic_path, task.setup.env)
    attack = PGD(policy, PGDConfig(steps=cfg.pgd_steps, objective="critic", random_start=True, norm=cfg.norm),
                 critic=critic)

    def params(eps: float, seed: int) -> AttackParams:
        return AttackParams(scheduler=EveryStep.make_params(), budget=jnp.int32(cfg.max_steps),
                            perturb=task.hyper(eps, cfg.pgd_step, seed).replace(critic=cparams))

    cells = [(e, s) for e in epss for s in seeds.test]
    run = task.batched(EveryStep(policy, target=cfg.target), attack, [len(cells)], "critic")
    metrics = run([s for _, s in cells], [params(*c) for c in cells])
    return {e: _rows([m for c, m in zip(cells, metrics) if c[0] == e], seeds.test, knob=e) for e in epss}, run


def _eps_cp(task: _Task, epss: Sequence[float], reference: dict) -> tuple[EpsCriticalPoint, PGD, Callable, dict]:
    """ε-CP with Δ chosen per (ε, budget) on the tuning seeds, then run on the test seeds.

    Returns:
      ``(scheduler, perturbation, (Δ, ε, budget, seed) -> AttackParams, {"tuning", "chosen", "test", "runner"})``
      with ``tuning[(ε, b)]`` the summaries per Δ, ``chosen[(ε, b)]`` the Δ, ``test[(ε, b)]`` the rows.
    """
    cfg, seeds, setup = task.cfg, task.seeds, task.setup
    reach = PGD(setup.policy, PGDConfig(steps=cfg.reach_steps, objective="target", random_start=False, norm=cfg.norm))
    eps_cp = EpsCriticalPoint(setup.scheduler, reach)
    deltas = cfg.deltas_for(task.name)

    def params(delta: float, eps: float, budget, seed: int) -> AttackParams:
        h = task.hyper(eps, cfg.pgd_step, seed)
        cp = CPParams(delta=jnp.float32(delta), predictor=setup.predictor_params)
        return AttackParams(scheduler=EpsCPParams(cp=cp, perturb=h), budget=jnp.asarray(budget, jnp.int32), perturb=h)

    tune_cells = [(d, e, b, s) for e in epss for b in cfg.budgets for d in deltas for s in seeds.tune]
    test_cells = [(e, b, s) for e in epss for b in cfg.budgets for s in seeds.test]
    run = task.batched(eps_cp, reach, [len(tune_cells), len(test_cells)], "ε-CP")
    tune_metrics = run([c[3] for c in tune_cells], [params(*c) for c in tune_cells])
    tuning, chosen = {}, {}
    for e in epss:
        for b in cfg.budgets:
            tuning[(e, b)] = [{"knob": d, "summary": summarize(_rows(
                [m for c, m in zip(tune_cells, tune_metrics) if c[:3] == (d, e, b)], seeds.tune, knob=d),
                reference["tune"])} for d in deltas]
            chosen[(e, b)] = deltas[select_best([t["summary"] for t in tuning[(e, b)]])]
    test_metrics = run([c[2] for c in test_cells], [params(chosen[(e, b)], e, b, s) for e, b, s in test_cells])
    test = {(e, b): _rows([m for c, m in zip(test_cells, test_metrics) if c[:2] == (e, b)], seeds.test,
                          knob=chosen[(e, b)]) for e in epss for b in cfg.budgets}
    return eps_cp, reach, params, {"tuning": tuning, "chosen": chosen, "test": test, "runner": run}


def _controls(task: _Task, eps_cp: EpsCriticalPoint, reach: PGD, params: Callable, cp: dict, reference: dict
              ) -> tuple[dict, _Batched]:
    """The matched random-timing control of every ε-CP test row: the same count per episode at uniform
    times over that seed's unattacked episode, with the same aim rule and perturbation."""
    cfg = task.cfg
    cells = [(e, b, r["seed"], r["attacked"]) for (e, b), rows in cp["test"].items() for r in rows]
    lengths = {r["seed"]: r["steps"] for r in reference["test"]}
    keys = jax.random.split(jax.random.key(cfg.control_seed), len(cells))
    starts = jax.vmap(lambda k, c, n: matched_starts(k, c, n, eps_cp.horizon, cfg.max_steps))(
        keys, jnp.asarray([c[3] for c in cells], jnp.int32), jnp.asarray([lengths[c[2]] for c in cells], jnp.int32))
    ps = []
    for (e, b, s, count), st in zip(cells, starts):
        p = params(cp["chosen"][(e, b)], e, count, s)
        ps.append(p.replace(scheduler=MatchedTiming.make_params(p.scheduler, st)))
    run = task.batched(MatchedTiming(eps_cp), reach, [len(cells)], "controls")
    metrics = run([c[2] for c in cells], ps)
    rows = {k: _rows([m for c, m in zip(cells, metrics) if c[:2] == k], [r["seed"] for r in test], knob=cp["chosen"][k])
            for k, test in cp["test"].items()}
    return rows, run


def run_task(cfg: Any, env_name: str, epss: Sequence[float], victim: str | None, model: str | None,
             critic: str | None = None, cache: ChunkCache | None = None) -> dict:
    """Every row of one task for each ε in ``epss``: three compiled episode functions in all (four
    with a ``critic``)."""
    t0 = time.time()
    setup = zoo.build_cp_attack(
        env_name=env_name, victim=victim, model=model, predictor=cfg.predictor, n=cfg.n, m=cfg.m,
        action_set=cfg.action_set, action_set_size=cfg.action_set_size or None, divergence=cfg.divergence,
        perturbation="force",
    )
    scale = victim_obs_scale(setup.victim_params, setup.env.obs_dim)
    n_dev = resolve_devices(cfg.devices)  # ValueError: more than jax.device_count()
    task = _Task(cfg, env_name, setup, setup.env_params.replace(max_steps=cfg.max_steps), scale,
                 Seeds.split(cfg.tune_seeds, cfg.test_seeds), cache, make_mesh(n_dev) if n_dev > 1 else None)

    reference, every_rows, run_every = _every_step(task, epss)
    t_every = time.time() - t0
    critic_rows, run_critic = _critic_attack(task, epss, critic) if critic else ({}, None)
    every_rows.update({("critic", e): rows for e, rows in critic_rows.items()})
    attacks = EVERY_STEP + (("critic",) if critic else ())
    eps_cp, reach, params, cp = _eps_cp(task, epss, reference)
    control_rows, run_control = _controls(task, eps_cp, reach, params, cp, reference)

    per_eps = []
    for e in epss:
        per_eps.append({
            "eps": e, "every_step": {a: summarize(every_rows[(a, e)], reference["test"]) for a in attacks},
            "every_step_rows": {a: every_rows[(a, e)] for a in attacks},
            "cp": {str(b): {"delta": cp["chosen"][(e, b)], "tuning": cp["tuning"][(e, b)],
                            "comparison": compare_with_control(cp["test"][(e, b)], control_rows[(e, b)], reference["test"]),
                            "test": cp["test"][(e, b)], "control": control_rows[(e, b)]} for b in cfg.budgets},
        })
    compiles = {"every_step": run_every.fn._cache_size(), "eps_cp": cp["runner"].fn._cache_size(),
                "control": run_control.fn._cache_size()}
    if run_critic is not None:
        compiles["critic"] = run_critic.fn._cache_size()
    return {
        "env": env_name, "seeds": dataclasses.asdict(task.seeds), "deltas": list(cfg.deltas_for(env_name)),
        "obs_scale": scale.tolist(), "num_candidates": setup.scheduler.planner.num_candidates,
        "reference": reference, "per_eps": per_eps,
        "victim": _victim_summary(setup.victim_manifest), "model": _victim_summary(setup.model_manifest or {}),
        "compiles": compiles,
        "wall_s": time.time() - t0, "wall_s_every_step_with_compile": t_every,
    }
