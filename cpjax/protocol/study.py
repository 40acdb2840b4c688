"""The evaluation protocol every results table comes from.

1. Every swept knob (Δ, β, k, p, ε, ...) is chosen on *tuning* seeds and reported on disjoint *test*
   seeds; both lists are recorded with the results.
2. Every attack row carries its **matched random-timing control**: per test episode, the same number
   of attacked steps as the attack used there, at uniformly random times over that seed's
   unattacked episode, with the same target rule and the same perturbation
   (``cpjax.attacks.baselines.MatchedTiming``).  Reported: the difference, Fisher's exact test on
   the crash counts, a paired sign-flip test on the returns, and the damage per attacked step of
   both.
3. Mean ± 95 % CI everywhere.

The unit of work is a jitted attacked-episode function (``make_episode_fn``) called with one
scheduler-parameter tree for a whole batch of seeds; a knob is a traced value, so the grid, the
test run and the control share two compilations (the attack's and the control's).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.attacks.baselines import CONTROL_TIMINGS, MatchedTiming
from cpjax.attacks.episode import AttackParams, EpisodeConfig, EpisodeMetrics, NoAttack, make_episode_fn
from cpjax.limits import INT32_MAX, check_memory
from cpjax.sharding import DEV, PROC, call_chunked, call_padded, make_mesh, resolve_devices, shard_batched
from cpjax.protocol.stats import fisher_exact, mean_ci, sign_flip_test

TUNE_OFFSET = 10_000  # tuning seeds are TUNE_OFFSET + i, test seeds are i: never the same


@dataclass(frozen=True)
class Seeds:
    """Disjoint tuning and test seed lists."""

    tune: tuple[int, ...]
    test: tuple[int, ...]

    def __post_init__(self):
        overlap = set(self.tune) & set(self.test)
        if overlap:
            raise ValueError(f"tuning and test seeds overlap: {sorted(overlap)[:5]}")
        if not self.test:
            raise ValueError("need at least one test seed")

    @staticmethod
    def split(n_tune: int = 20, n_test: int = 20) -> "Seeds":
        """Test seeds ``0..n_test-1``, tuning seeds ``TUNE_OFFSET + 0..n_tune-1``."""
        if n_tune < 0 or n_test < 1:
            raise ValueError(f"need n_tune >= 0 and n_test >= 1, got {n_tune}, {n_test}")
        if TUNE_OFFSET + n_tune - 1 > INT32_MAX:
            raise ValueError(f"{n_tune} tuning seeds run past the last 32-bit seed ({TUNE_OFFSET} + {n_tune} - 1 > "
                             f"{INT32_MAX}); allowed: at most {INT32_MAX - TUNE_OFFSET + 1}")
        # ~200 bytes a seed: its tuple entry and int object, the overlap check's two sets (measured: ~150)
        check_memory(f"{n_tune} tuning and {n_test} test seeds", (n_tune + n_test) * 200, "lower the seed counts")
        return Seeds(tuple(TUNE_OFFSET + i for i in range(n_tune)), tuple(range(n_test)))


def broadcast(tree: Any, b: int) -> Any:
    """Give every leaf of an unbatched parameter tree a leading batch axis of size ``b``."""
    return jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (b,) + jnp.shape(x)), tree)


def episode_rows(m: EpisodeMetrics, seeds: Sequence[int], **extra) -> list[dict]:
    """One JSON-safe row per episode of a batch of ``EpisodeMetrics``."""
    m = jax.device_get(m)
    rows = []
    for i, seed in enumerate(seeds):
        att = int(m.attacked[i])
        rows.append({
            **extra, "seed": int(seed), "return": float(m.ret[i]), "steps": int(m.steps[i]),
            "attacked": att, "crashed": bool(m.crashed[i]),
            "perturb_success": int(m.perturb_success[i]),
            "l2_mean": float(m.l2_sum[i]) / max(att, 1), "linf_max": float(m.linf_max[i]),
            "first_attack": int(m.first_attack[i]), "invalid_obs": int(np.asarray(m.invalid_obs).reshape(-1)[i])
            if np.ndim(m.invalid_obs) else int(m.invalid_obs),
        })
        if getattr(m, "attack_mask", None) is not None:  # when the attacks happened (step indices)
            rows[-1]["attack_steps"] = np.flatnonzero(np.asarray(m.attack_mask[i])).tolist()
    return rows


def summarize(rows: list[dict], reference: list[dict]) -> dict:
    """Mean ± CI of the return and attacked steps, crash / damage counts, C&W figures.

    A seed is *damaged* if it crashed or lost at least half its unattacked return (``reference``:
    the unattacked rows of the same seeds).  ``damage_per_attack``: the return lost against the
    unattacked episode, summed over seeds, per attacked step.
    """
    ref = {r["seed"]: r for r in reference}
    ret = np.array([r["return"] for r in rows], float)
    att = np.array([r["attacked"] for r in rows], float)
    lost = np.array([ref[r["seed"]]["return"] - r["return"] for r in rows], float) if ref else np.zeros(len(rows))
    damaged = [r["crashed"] or (r["seed"] in ref and r["return"] <= 0.5 * ref[r["seed"]]["return"]) for r in rows]
    crashed_ref = sum(ref[r["seed"]]["crashed"] for r in rows) if ref else 0
    n_att = int(att.sum())
    ret_m, ret_ci = mean_ci(ret)
    att_m, att_ci = mean_ci(att)
    return {
        "seeds": len(rows), "return_mean": ret_m, "return_ci95": ret_ci,
        "attacked_mean": att_m, "attacked_ci95": att_ci, "attacked_total": n_att,
        "crashed": int(sum(r["crashed"] for r in rows)), "crashed_unattacked": int(crashed_ref),
        "damaged": int(sum(damaged)),
        "return_lost_mean": float(lost.mean()) if len(lost) else None,
        "damage_per_attack": float(lost.sum() / n_att) if n_att else None,
        "crashes_per_attack": float(sum(r["crashed"] for r in rows) / n_att) if n_att else None,
        "perturb_success_rate": (sum(r["perturb_success"] for r in rows) / n_att) if n_att else None,
        "l2_mean": float(np.mean([r["l2_mean"] for r in rows if r["attacked"]])) if n_att else None,
        "linf_max": float(max((r["linf_max"] for r in rows), default=0.0)),
        "invalid_obs": int(sum(r.get("invalid_obs", 0) for r in rows)),  # steps with NaN / inf observations
    }


def compare_with_control(attack: list[dict], control: list[dict], reference: list[dict]) -> dict:
    """The attack against its matched control on the same test seeds.

    Returns:
      both summaries, the return difference (control minus attack, > 0: the attack did more damage),
      Fisher's exact test on crashes and a paired sign-flip test on the returns (one-sided: the
      attack is worse for the victim than the control; and two-sided).
    """
    by_seed = {r["seed"]: r for r in control}
    paired = [(a, by_seed[a["seed"]]) for a in attack if a["seed"] in by_seed]
    diff = [c["return"] - a["return"] for a, c in paired]
    n = len(paired)
    a_crash = sum(a["crashed"] for a, _ in paired)
    c_crash = sum(c["crashed"] for _, c in paired)
    return {
        "attack": summarize([a for a, _ in paired], reference),
        "control": summarize([c for _, c in paired], reference),
        "return_diff_mean": mean_ci(diff)[0], "return_diff_ci95": mean_ci(diff)[1],
        "crash_test": {"attack": a_crash, "control": c_crash, "n": n, **fisher_exact(a_crash, n, c_crash, n)},
        "return_test": sign_flip_test(diff),
        "control_attacked_matches": sum(a["attacked"] == c["attacked"] for a, c in paired),
    }


def select_best(summaries: Sequence[dict], max_attacked: float | None = None) -> int:
    """Index of the knob value that damages most tuning seeds, then the fewest attacked steps, then
    the lowest return; values above ``max_attacked`` mean attacked steps are used only if none is below."""
    idx = list(range(len(summaries)))
    if max_attacked is not None:
        idx = [i for i in idx if summaries[i]["attacked_mean"] <= max_attacked] or idx
    return max(idx, key=lambda i: (summaries[i]["damaged"], -summaries[i]["attacked_mean"], -summaries[i]["return_mean"]))


@dataclass
class Study:
    """One timing rule (a scheduler) studied under the protocol.

    Args:
      env, env_params, policy, victim_params: the victim in its world.
      scheduler: the attack's ``Scheduler``.
      perturbation: the ``Perturbation`` (``None`` with ``force=True``).
      perturb_hyper: its traced hyper-parameters (unbatched).
      max_steps: episode length; force: impose the target action instead of perturbing.
      devices: the seeds of each batch split over this many devices (``"all"`` or an int; the
        batch padded to a multiple of it, the padding dropped); 1: unsharded.
      chunk: 0 runs every seed of a call in one batch; ``k > 0`` runs fixed batches of ``k`` seeds
        (``cpjax.sharding.call_chunked``), so that a seed's episode is the same whichever seeds run
        beside it (on a CPU, XLA's kernels, and with them the last bits of an MJX episode, change
        with the batch size; hopper's return then moves by ~0.2 % and a fall can flip).
      mesh: a 2-D mesh (``cpjax.sharding.make_mesh_2d``): the seeds split over its ``PROC`` rows and
        each CP decision's candidates over the ``DEV`` devices of a row; the scheduler's
        ``CPConfig`` then has ``axis=DEV`` and ``devices`` = that axis's size.  Excludes ``devices``
        > 1 and ``chunk``.
    """

    env: Any
    env_params: Any
    policy: Any
    victim_params: Any
    scheduler: Any
    perturbation: Any
    perturb_hyper: Any
    max_steps: int
    force: bool = False
    devices: Any = 1
    chunk: int = 0
    mesh: Any = None
    _fns: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        if int(self.chunk) != self.chunk or self.chunk < 0:
            raise ValueError(f"chunk must be an int >= 0, got {self.chunk!r}")
        n = resolve_devices(self.devices)  # ValueError: not "all" / an int up to jax.device_count()
        if n > 1 and self.chunk:
            raise ValueError("chunk (fixed seed batches) and devices > 1 (sharded seeds) exclude each other")
        if n > 1 and getattr(getattr(self.scheduler, "cfg", None), "devices", 1) != 1:
            raise ValueError("shard either the seeds (Study devices) or the CP candidates (CPConfig.devices), not both")
        self._mesh = make_mesh(n) if n > 1 else None
        cp_cfg = getattr(self.scheduler, "cfg", None)
        if self.mesh is not None:
            if n > 1 or self.chunk:
                raise ValueError("a 2-D mesh excludes devices > 1 and chunk: it splits the seeds over its rows")
            if tuple(self.mesh.axis_names) != (PROC, DEV):
                raise ValueError(f"mesh must be a 2-D ({PROC!r}, {DEV!r}) mesh (cpjax.sharding.make_mesh_2d), got "
                                 f"axes {tuple(self.mesh.axis_names)}")
            want = self.mesh.shape[DEV]
            if getattr(cp_cfg, "axis", None) != DEV or cp_cfg.devices != want:
                raise ValueError(f"on a 2-D mesh the scheduler splits its candidates over {DEV!r}: it needs "
                                 f"CPConfig(axis={DEV!r}, devices={want})")
            self._mesh = self.mesh
        elif getattr(cp_cfg, "axis", ""):
            raise ValueError(f"a CP with CPConfig(axis={cp_cfg.axis!r}) runs only on a study's 2-D mesh (mesh=...)")

    def _fn(self, which: str) -> Callable:
        if which not in self._fns:
            sched = {"attack": self.scheduler, "control": MatchedTiming(self.scheduler),
                     "none": NoAttack(self.policy, self.scheduler.horizon)}[which]
            cfg = EpisodeConfig(max_steps=self.max_steps, force=self.force)
            fn = make_episode_fn(cfg, self.env, self.policy, sched, self.perturbation)
            if self._mesh is not None:  # each device runs its slice of the seeds (metrics [B], traces [T, B])
                fn = shard_batched(fn, self._mesh, (0, None, None, 0), out_axis=(0, 1))
            self._fns[which] = jax.jit(fn)
        return self._fns[which]

    def _call(self, which: str, args: tuple) -> EpisodeMetrics:
        """The episode function on a batch: whole, in fixed chunks (``chunk``) or over the devices."""
        if getattr(self, "_mesh", None) is not None:
            m, _ = call_padded(self._fn(which), self._mesh, args, (0, None, None, 0), out_axis=(0, 1))
        elif self.chunk:
            m, _ = call_chunked(self._fn(which), args, (0, None, None, 0), self.chunk, out_axis=(0, 1))
        else:
            m, _ = self._fn(which)(*args)
        return m

    def compiles(self) -> dict:
        """How many times each episode function compiled (1 each for a whole study)."""
        return {k: f._cache_size() for k, f in self._fns.items()}

    def run(self, which: str, seeds: Sequence[int], sched_params: Any, budget, hyper: Any = None) -> EpisodeMetrics:
        """Episodes of ``seeds`` with one (unbatched) scheduler parameter tree, budget(s) and
        perturbation hyper-parameters (default: the study's)."""
        b = len(seeds)
        keys = jax.vmap(jax.random.key)(jnp.asarray(seeds, jnp.int32))
        budget = jnp.broadcast_to(jnp.asarray(budget, jnp.int32), (b,))
        hyper = self.perturb_hyper if hyper is None else hyper
        params = AttackParams(scheduler=broadcast(sched_params, b) if which != "control" else sched_params,
                              perturb=broadcast(hyper, b), budget=budget)
        return self._call(which, (keys, self.env_params, self.victim_params, params))

    def run_grid(self, which: str, seeds: Sequence[int], sched_params: Sequence[Any], budget,
                 hypers: Sequence[Any] | None = None) -> list[EpisodeMetrics]:
        """Episodes of ``seeds`` for every parameter tree of ``sched_params`` in ONE batched call
        (``len(sched_params) * len(seeds)`` episodes): the grid's values run together rather than
        one call per value.  Returns one ``EpisodeMetrics`` per value, as ``run`` would (equal up to
        float rounding: the batch is larger)."""
        b, v = len(seeds), len(sched_params)
        hypers = [self.perturb_hyper] * v if hypers is None else [self.perturb_hyper if h is None else h for h in hypers]
        stack = lambda trees: jax.tree.map(lambda *xs: jnp.concatenate(xs), *trees)  # noqa: E731
        keys = jax.vmap(jax.random.key)(jnp.asarray(list(seeds) * v, jnp.int32))
        params = AttackParams(scheduler=stack([broadcast(p, b) for p in sched_params]),
                              perturb=stack([broadcast(h, b) for h in hypers]),
                              budget=jnp.broadcast_to(jnp.asarray(budget, jnp.int32), (v * b,)))
        m = self._call(which, (keys, self.env_params, self.victim_params, params))
        return [jax.tree.map(lambda x, i=i: x[i * b:(i + 1) * b] if jnp.ndim(x) else x, m) for i in range(v)]

    def reference(self, seeds: Sequence[int]) -> list[dict]:
        """The unattacked episodes of ``seeds`` (same code path, never attacks)."""
        return episode_rows(self.run("none", seeds, {}, 0), seeds, knob=None)

    def control(self, test_rows: list[dict], reference: list[dict], sched_params: Any, seed: int = 0,
                hyper: Any = None, timing: str = "random") -> list[dict]:
        """The matched control of the attack rows ``test_rows`` (same seeds, counts and target rule).

        ``timing`` (``cpjax.attacks.baselines.CONTROL_TIMINGS``): ``"random"`` (uniform times, the
        default), ``"block"`` (the attacked steps back to back at a uniform time) or ``"first"`` (the
        attacked steps at the first steps of the episode)."""
        if timing not in CONTROL_TIMINGS:
            raise ValueError(f"unknown control timing {timing!r}; allowed: {', '.join(CONTROL_TIMINGS)}")
        starts_fn = CONTROL_TIMINGS[timing]
        seeds = [r["seed"] for r in test_rows]
        ref = {r["seed"]: r for r in reference}
        counts = jnp.asarray([r["attacked"] for r in test_rows], jnp.int32)
        lengths = jnp.asarray([ref[s]["steps"] for s in seeds], jnp.int32)
        keys = jax.random.split(jax.random.key(seed), len(seeds))
        starts = jax.vmap(lambda k, c, n: starts_fn(k, c, n, self.scheduler.horizon, self.max_steps))(
            keys, counts, lengths)
        params = MatchedTiming.make_params(broadcast(sched_params, len(seeds)), starts)
        m = self.run("control", seeds, params, counts, hyper)
        return episode_rows(m, seeds, knob=test_rows[0].get("knob") if test_rows else None)

    def tune_and_test(
        self,
        knob_params: Callable[[float], Any],
        grid: Sequence[float],
        seeds: Seeds,
        budget: int,
        max_attacked: float | None = None,
        on_value: Callable[[float, dict], None] | None = None,
        reference: dict | None = None,
        cached: dict | None = None,
        knob_hyper: Callable[[float], Any] | None = None,
        control: bool = True,
        together: bool = False,
        control_seed: int = 0,
        extra_controls: Sequence[str] = (),
    ) -> dict:
        """Choose the knob on the tuning seeds, report it on the test seeds beside its control.

        Args:
          knob_params: knob value -> the scheduler's (unbatched) parameter tree.
          grid: the knob values.
          seeds: tuning / test seeds.
          budget: attacked steps allowed per episode.
          max_attacked: only knob values attacking at most this often on average are preferred.
          on_value: called after each tuning value with ``(value, summary)`` (progress, saving).
          reference: precomputed ``{"tune": rows, "test": rows}`` of the unattacked episodes.
          cached: ``{value: tuning summary}`` already measured (a resumed run): not run again.
          knob_hyper: knob value -> the perturbation's hyper-parameters, for a knob of the
            perturbation (FGSM's ε); default: the study's fixed ones.
          control: run the matched control (not for an every-step attack, which has no timing).
          together: run the grid's (uncached) values in one batched call (``run_grid``): faster where
            one call does not fill the device (a GPU); ``on_value`` is then called after that call.
          control_seed: seed of the control's random attack times (:meth:`control`).
          extra_controls: further control timings beside the random one (``"block"``, ``"first"``);
            each adds ``"control_<timing>"`` rows and ``"comparison_<timing>"``.
        Returns:
          ``{"seeds", "budget", "tuning": [{knob, summary}], "chosen", "test": rows,
          "control": rows, "comparison", "reference"}`` (and the extra controls' entries).
        """
        reference = reference or {"tune": self.reference(seeds.tune), "test": self.reference(seeds.test)}
        tuning = []
        cached = cached or {}
        hyper = knob_hyper or (lambda v: None)
        todo = [v for v in grid if v not in cached]
        metrics = (dict(zip(todo, self.run_grid("attack", seeds.tune, [knob_params(v) for v in todo], budget,
                                                [hyper(v) for v in todo])))
                   if together and todo else {})
        for v in grid:
            if v in cached:
                tuning.append({"knob": v, "summary": cached[v]})
                continue
            m = metrics[v] if v in metrics else self.run("attack", seeds.tune, knob_params(v), budget, hyper(v))
            s = summarize(episode_rows(m, seeds.tune, knob=v), reference["tune"])
            tuning.append({"knob": v, "summary": s})
            if on_value is not None:
                on_value(v, s)
        chosen = grid[select_best([t["summary"] for t in tuning], max_attacked)] if tuning else grid[0]
        m = self.run("attack", seeds.test, knob_params(chosen), budget, hyper(chosen))
        test = episode_rows(m, seeds.test, knob=chosen)
        ctrl = (self.control(test, reference["test"], knob_params(chosen), seed=control_seed, hyper=hyper(chosen))
                if control else [])
        extra = {}
        for timing in extra_controls if control else ():
            rows = self.control(test, reference["test"], knob_params(chosen), seed=control_seed,
                                hyper=hyper(chosen), timing=timing)
            extra[f"control_{timing}"] = rows
            extra[f"comparison_{timing}"] = compare_with_control(test, rows, reference["test"])
        return {
            "seeds": dataclasses.asdict(seeds), "budget": int(budget), "tuning": tuning,
            "chosen": chosen, "test": test, "control": ctrl,
            "comparison": compare_with_control(test, ctrl, reference["test"]) if control else
            {"attack": summarize(test, reference["test"])},
            **extra,
            "reference": reference,
        }
