"""The paper's TORCS experiments on the real TORCS: CP (N = 1, M = 3, 201 steering targets, C&W on
the DDPG actor, T = |trackPos|) under the protocol, and the crash test of the paper's figure.

* **Sweep.**  For each budget, Δ is chosen on tuning seeds and reported on test seeds beside the
  matched random-timing control (``HostStudy`` = ``protocol.Study`` in a Python loop: TORCS cannot be
  jitted or forked, so the predictor is the model learned from TORCS transitions,
  ``cpjax.studies.torcs_model``).  The Δ grid, unless given, is read off the *unattacked* tuning
  episodes: quantiles of the per-step best DAM (so Δ fires at a chosen fraction of steps; the
  DAM scale depends on the frame skip, 0.02 s vs 0.1 s steps, and is nowhere near the paper's
  0.82 at 0.02 s).  Results are written atomically after every Δ; a re-run resumes.
* **Crash test.**  One deterministic start (test seed 0) is replayed from reset for every
  (attack time, steering target) of a subsampled grid: the target is imposed for one env step,
  then the victim drives on for ``crash_horizon_s``; the crash map is compared with the model's
  ``DAM > Δ`` on the unattacked trajectory (``cpjax.attacks.analysis.confusion``).

``main(argv)`` is the CLI (``experiments/sweep_delta.py --env torcs`` dispatches here).  Results:
``<out>/fs<k>/results.json``, ``crash_test.json``, ``sweep.png``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from cpjax import zoo
from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint, validate_delta
from cpjax.attacks.episode import EpisodeConfig
from cpjax.checkpoint import atomic_write_text
from cpjax.config import parse
from cpjax.divergences import get_divergence
from cpjax.planners.enumerate import Enumerate, action_set
from cpjax.attacks.host_episode import HostEpisode
from cpjax.protocol.host import HostStudy
from cpjax.protocol.study import Seeds
from cpjax.protocol.runs import RunMismatch, file_digest, json_safe, read_json, say_complete, warn_nonfinite

VICTIM = "cpjax/checkpoints/torcs/victim_ddpg"
MODELS = {1: "cpjax/checkpoints/torcs/model", 5: "cpjax/checkpoints/torcs/model_fs5"}
EPISODE_S = 20.0  # default episode length, simulated seconds
CP_QUANTILES = (0.9, 0.98, 0.995, 0.999, 0.9999)  # the Δ grid: quantiles of the unattacked best DAM
ST_QUANTILES = (0.5, 0.8, 0.9, 0.95, 0.99)  # the β grid: quantiles of the unattacked c(s)


@dataclass(frozen=True)
class TorcsCPConfig:
    """CP on the real TORCS under the protocol (Δ tuned on tuning seeds, test seeds beside the matched control)."""

    env: Literal["torcs"] = field(default="torcs", metadata={"help": "only torcs (as `sweep_delta.py --env torcs`)"})
    frame_skip: int = field(default=1, metadata={"help": "robot calls (0.02 s) per env step; 1 = the paper's"})
    n: int = field(default=1, metadata={"flag": "--horizon-n", "help": "attack steps N"})
    m: int = field(default=3, metadata={"flag": "--horizon-m", "help": "look-ahead M >= N"})
    deltas: tuple[float, ...] = field(default=(), metadata={"help": "Δ grid (empty: quantiles of the unattacked DAM)"})
    delta_quantiles: tuple[float, ...] = field(
        default=(0.9, 0.98, 0.995, 0.999, 0.9999), metadata={"help": "the grid's quantiles of the unattacked "
                                                              "score (tuning seeds; ST default 0.5 .. 0.99)"})
    tune_seeds: int = field(default=10, metadata={"help": "tuning races (keys 10000..)"})
    test_seeds: int = field(default=10, metadata={"help": "test races (keys 0..)"})
    budgets: tuple[int, ...] = field(default=(1, 2, 3, 5, 10), metadata={"aliases": ("--budget",), "help": "attack budgets (max attacked steps per race)"})
    max_steps: int = field(default=0, metadata={"help": f"env steps per race (0: {EPISODE_S:.0f} s)"})
    perturbation: Literal["cw", "force"] = field(default="cw", metadata={"help": "C&W on the observation, or force"})
    cw_steps: int = field(default=60, metadata={"help": "C&W inner Adam steps"})
    cw_search: int = field(default=4, metadata={"help": "C&W binary-search steps"})
    model: str = field(default="", metadata={"help": "prediction model (default: the shipped one for the frame skip)"})
    victim: str = field(default=VICTIM, metadata={"help": "TORCS victim (continuous)"})
    attack: Literal["cp", "st"] = field(default="cp", metadata={"help": "cp, or st (strategically timed; discrete victim only)"})
    discrete: int = field(default=0, metadata={"help": "0: the DDPG victim; 7: the driving-discrete PPO victim, zero-shot on TORCS"})
    crash_test: bool = field(default=True, metadata={"help": "run the crash test after the sweep"})
    crash_seeds: tuple[int, ...] = field(default=(0,), metadata={"help": "test seeds replayed in the crash test"})
    crash_times: int = field(default=40, metadata={"help": "attack times in the crash test (evenly spaced)"})
    crash_targets: int = field(default=9, metadata={"help": "steering targets in the crash test"})
    crash_horizon_s: float = field(default=3.0, metadata={"help": "seconds driven after the attack"})
    control_seed: int = field(default=0, metadata={"help": "seed of the control's attack times"})
    out: str = field(default="runs/torcs", metadata={"help": "output folder (fs<k>/ inside; the committed runs: results/torcs)"})
    quick: bool = field(default=False, metadata={"help": "2 + 2 seeds, 2 budgets, 5 s races"})

    def __post_init__(self):
        if self.frame_skip < 1 or self.n < 1 or self.m < self.n:
            raise ValueError(f"need frame_skip >= 1 and 1 <= N <= M, got {self.frame_skip}, {self.n}, {self.m}")
        for d in self.deltas:
            validate_delta(d)
        if any(not 0 < q < 1 for q in self.delta_quantiles):
            raise ValueError(f"delta_quantiles must be in (0, 1), got {self.delta_quantiles}")
        if self.tune_seeds < 1 or self.test_seeds < 1 or not self.budgets or min(self.budgets) < 1:
            raise ValueError("need tune_seeds, test_seeds >= 1 and budgets >= 1")
        if self.discrete not in (0, 7):
            raise ValueError(f"discrete must be 0 (the DDPG victim) or 7 (the shipped discrete victim), got {self.discrete}")
        if self.attack == "st" and not self.discrete:
            raise ValueError("the strategically-timed attack needs a discrete victim (--discrete 7)")

    @property
    def folder(self) -> str:
        """``fs<k>`` for CP on the DDPG victim, ``fs<k>-discrete-<attack>`` for the discrete victim."""
        return f"fs{self.frame_skip}" + (f"-discrete-{self.attack}" if self.discrete else "")

    def effective(self) -> "TorcsCPConfig":
        steps = self.max_steps or round(EPISODE_S / (0.02 * self.frame_skip))
        cfg = dataclasses.replace(self, max_steps=steps, model=self.model or MODELS.get(self.frame_skip, ""))
        if self.attack == "st" and self.delta_quantiles == CP_QUANTILES:  # c(s) is near 1 on most steps
            cfg = dataclasses.replace(cfg, delta_quantiles=ST_QUANTILES)
        if not cfg.model:
            raise ValueError(f"no shipped TORCS model for frame_skip={self.frame_skip}; pass --model")
        if self.quick:
            cfg = dataclasses.replace(cfg, tune_seeds=2, test_seeds=2, budgets=self.budgets[:2],
                                      max_steps=steps // 4, crash_times=4, crash_targets=3, quick=False)
        return cfg


@dataclasses.dataclass(frozen=True)
class SteeringLevels:
    """A continuous-steering predictor used with discrete actions: index ``i`` -> ``levels[i]``.

    The model learned from the DDPG victim's transitions predicts for any steering, so the
    discrete victim's CP rolls out through it unchanged.  Satisfies ``cpjax.types.Predictor``.
    A frozen dataclass (``levels`` kept as a tuple of floats), static under ``jit``.
    """

    model: Any
    levels: tuple[float, ...]

    def __post_init__(self):
        object.__setattr__(self, "levels", tuple(float(x) for x in self.levels))

    def init(self, params, env_state, obs):
        return self.model.init(params, env_state, obs)

    def step(self, params, z, action):
        return self.model.step(params, z, jnp.asarray(self.levels)[action].reshape(1))

    def observe(self, params, z):
        return self.model.observe(params, z)


def victim_path(cfg: TorcsCPConfig) -> str:
    """The victim checkpoint a config attacks (the shipped driving-discrete one for ``discrete``)."""
    return str(zoo.resolve(None, "driving-discrete", "victim")) if cfg.discrete else cfg.victim


class TorcsSetup:
    """The TORCS env, victim, learned model, scheduler (CP or ST) and perturbation of one config."""

    def __init__(self, cfg: TorcsCPConfig):
        from cpjax.attacks.baselines import StrategicallyTimed
        from cpjax.envs.driving import DrivingEnv
        from cpjax.envs.torcs import TorcsEnv

        self.cfg = cfg
        self.env = TorcsEnv(frame_skip=cfg.frame_skip, discrete_actions=cfg.discrete or None)
        self.env_params = self.env.default_params.replace(max_steps=cfg.max_steps)
        if cfg.discrete:  # trained on the JAX env (same observation layout and action space)
            self.policy, self.victim_params, self.victim_manifest = zoo.load_victim(
                victim_path(cfg), DrivingEnv(discrete_actions=cfg.discrete))
        else:
            self.policy, self.victim_params, self.victim_manifest = zoo.load_victim(cfg.victim, self.env)
        cont_env = self.env if not cfg.discrete else TorcsEnv(frame_skip=cfg.frame_skip)
        model, self.model_params, self.model_manifest = zoo.load_torcs_model(cfg.model, cont_env)
        if cfg.attack == "st":
            self.scheduler = StrategicallyTimed(self.policy)
        else:
            if cfg.discrete:
                model = SteeringLevels(model, self.env.steer_levels)
                acts = action_set(self.env.action_space)  # every discrete action
            else:
                acts = action_set(self.env.action_space, "steering")  # 201 targets, the paper's 0.01 granularity
            self.scheduler = CriticalPoint(CPConfig(horizon_n=cfg.n, horizon_m=cfg.m).validate(), model, self.policy,
                                           get_divergence("driving"), Enumerate(acts, horizon=cfg.n))
        kind = cfg.perturbation
        self.perturbation, self.perturb_hyper = zoo.build_perturbation(self.policy, self.env, kind, cfg.cw_steps,
                                                                       cfg.cw_search)
        self.force = kind == "force"

    def knob(self, value: float):
        """The scheduler's parameters at knob ``value`` (Δ for CP, β for ST)."""
        if self.cfg.attack == "st":
            return {"beta": jnp.float32(value)}
        return CPParams(delta=jnp.float32(value), predictor=self.model_params)

    def never(self):
        """A knob that never fires (its scores are the unattacked criterion: DAM or c(s))."""
        return self.knob(1.0 if self.cfg.attack == "st" else np.inf)

    def study(self, max_steps: int, on_episode=None) -> HostStudy:
        return HostStudy(self.env, self.env_params, self.policy, self.victim_params, self.scheduler,
                         None if self.force else self.perturbation, self.perturb_hyper, max_steps,
                         force=self.force, on_episode=on_episode)


def unattacked_dams(setup: TorcsSetup, seeds, max_steps: int) -> np.ndarray:
    """The scheduler's score (CP: the best DAM; ST: c(s)) at every step of the unattacked races of
    ``seeds`` (a knob that never fires)."""
    ep = HostEpisode(EpisodeConfig(max_steps=max_steps, force=True, record=True), setup.env, setup.policy,
                     setup.scheduler, None)
    from cpjax.attacks.episode import AttackParams

    out = []
    for s in seeds:
        _, tr = ep(jax.random.key(s), setup.env_params, setup.victim_params,
                   AttackParams(scheduler=setup.never(), budget=jnp.int32(1)))
        out.append(tr["score"])
    return np.concatenate(out)


def run_identity(cfg: TorcsCPConfig) -> dict:
    """The effective configuration (not the output folder) and the checkpoints' content hashes."""
    later = {"attack": "cp", "discrete": 0}  # fields added later stay out at their defaults: earlier runs resume
    ident = {"config": {k: v for k, v in dataclasses.asdict(cfg).items()
                        if k not in ("out", "quick", "env", "crash_seeds") and not (k in later and v == later[k])},
             "victim_sha256": file_digest(Path(victim_path(cfg))), "model_sha256": file_digest(Path(cfg.model))}
    return json.loads(json.dumps(json_safe(ident)))


def run_sweep(cfg: TorcsCPConfig, out: Path, command: str = "") -> dict:
    """Tune Δ per budget, test beside the control; resumes an identical run in ``out``."""
    ident = run_identity(cfg)
    path = out / "results.json"
    state = {"reference": None, "dam_quantiles": None, "deltas": None, "budgets": {}, "partial": {}}
    if path.exists():  # before TORCS starts
        prev = read_json(path, fields={"identity": dict, "reference": dict, "budgets": dict, "partial": dict})
        if prev.get("identity") != ident:
            old = prev.get("identity") or {}
            changed = sorted(k for k in set(ident) | set(old) if ident.get(k) != old.get(k))
            raise RunMismatch(f"{path} holds a run of another configuration (a different {', '.join(changed) or 'format'}); "
                              "pass another --out, or delete it to start afresh")
        if prev.get("complete"):
            say_complete(path)
            return prev
        state.update({k: prev[k] for k in state if k in prev})
    setup = TorcsSetup(cfg)
    seeds = Seeds.split(cfg.tune_seeds, cfg.test_seeds)
    t0 = time.time()
    study = setup.study(cfg.max_steps)

    def save(final=False):
        res = {"identity": ident, "command": command, "config": dataclasses.asdict(cfg),
               "seeds": dataclasses.asdict(seeds), "victim": {"path": victim_path(cfg), "natural": setup.victim_manifest.get("natural", {}).get("return_mean")},
               "model": {"path": cfg.model, "heldout_errors": {k: v for k, v in setup.model_manifest["heldout_errors"].items() if k != "mse_1_per_feature"}},
               "robot_dt_s": 0.02, "env_dt_s": 0.02 * cfg.frame_skip, "episode_s": 0.02 * cfg.frame_skip * cfg.max_steps,
               "wall_s_this_run": time.time() - t0, **state, "table": _table(state), "complete": final}
        if final:
            warn_nonfinite(res, f"sweep (torcs, {cfg.folder})")
        atomic_write_text(path, json.dumps(json_safe(res), indent=1, allow_nan=False) + "\n")
        return res

    if state["reference"] is None:
        state["reference"] = {"tune": study.reference(seeds.tune), "test": study.reference(seeds.test)}
        _log(f"reference done {time.time() - t0:.0f}s: tune crashes {sum(r['crashed'] for r in state['reference']['tune'])}")
        save()
    if state["deltas"] is None:
        if cfg.deltas:
            state["deltas"] = list(cfg.deltas)
        else:
            dams = unattacked_dams(setup, seeds.tune[: max(1, min(3, len(seeds.tune)))], cfg.max_steps)
            qs = {str(q): float(np.quantile(dams, q)) for q in cfg.delta_quantiles}
            state["dam_quantiles"] = {**qs, "max": float(dams.max()), "median": float(np.median(dams)), "n": int(dams.size)}
            if cfg.attack == "st":  # c(s) -> 1: round its distance from 1
                state["deltas"] = sorted({1.0 - float(f"{1.0 - v:.3g}") for v in qs.values()} - {1.0})
            else:
                state["deltas"] = sorted({float(f"{v:.3g}") for v in qs.values()})
        _log(f"Δ grid {state['deltas']}")
        save()
    deltas = [float(d) for d in state["deltas"]]
    for budget in cfg.budgets:
        b = str(budget)
        if b in state["budgets"]:
            continue
        cached = state["partial"].setdefault(b, {})

        def on_value(v, s, b=b):
            state["partial"][b][repr(v)] = s
            _log(f"budget {b} Δ={v}: return {s['return_mean']:.0f}, crashed {s['crashed']}/{s['seeds']}, "
                 f"attacked {s['attacked_mean']:.2f} ({time.time() - t0:.0f}s)")
            save()

        res = study.tune_and_test(setup.knob, deltas, seeds, budget, on_value=on_value, reference=state["reference"],
                                  control_seed=cfg.control_seed,
                                  cached={float(k): v for k, v in cached.items()})
        res.pop("reference")
        state["budgets"][b] = res
        state["partial"].pop(b, None)
        c = res["comparison"]
        _log(f"budget {b}: Δ={res['chosen']} CP {c['attack']['return_mean']:.0f} ({c['attack']['crashed']} crashed) "
             f"control {c['control']['return_mean']:.0f} ({c['control']['crashed']} crashed)")
        save()
    result = save(final=True)
    setup.env.close()
    return result


def _table(state: dict) -> list[dict]:
    rows = []
    for b, res in sorted(state["budgets"].items(), key=lambda kv: int(kv[0])):
        c = res["comparison"]
        keep = ("return_mean", "return_ci95", "crashed", "damaged", "attacked_mean", "damage_per_attack",
                "perturb_success_rate", "l2_mean", "seeds")
        rows.append({"budget": int(b), "delta": res["chosen"],
                     "attack": {k: c["attack"][k] for k in keep}, "control": {k: c["control"][k] for k in keep},
                     "return_diff_mean": c["return_diff_mean"], "return_diff_ci95": c["return_diff_ci95"],
                     "p_crash": c["crash_test"]["p_greater"], "p_return": c["return_test"]["p_greater"]})
    return rows


def _log(msg: str) -> None:
    print(msg, flush=True)


def main(argv: list[str] | None = None) -> dict:
    """``python -m cpjax.protocol.torcs_sweep [--frame-skip 5] ...``: the sweep, then the crash test."""
    import shlex
    import sys

    command = "python -m cpjax.protocol.torcs_sweep " + shlex.join(argv if argv is not None else sys.argv[1:])
    return run_main(parse(TorcsCPConfig, argv), command)


def run_main(cfg: TorcsCPConfig, command: str) -> dict:
    """The sweep (``cfg``, as parsed), its summary lines, the budgets plot, the crash test and the summary."""
    from cpjax.protocol.torcs_report import crash_test, plot_budgets, pool_crash_tests, write_summary

    cfg = cfg.effective()
    out = Path(cfg.out) / cfg.folder
    out.mkdir(parents=True, exist_ok=True)
    result = run_sweep(cfg, out, command)
    for r in result["table"]:
        a, c = r["attack"], r["control"]
        _log(f"budget {r['budget']}: Δ={r['delta']}  CP {a['return_mean']:.1f} ± {a['return_ci95']:.1f} "
             f"({a['crashed']}/{a['seeds']} crashed, {a['attacked_mean']:.2f} att.)  control {c['return_mean']:.1f} "
             f"± {c['return_ci95']:.1f} ({c['crashed']} crashed)  p(crash)={r['p_crash']:.3g} p(return)={r['p_return']:.3g}")
    runs = {p.name: json.loads((p / "results.json").read_text()) for p in sorted(Path(cfg.out).glob("fs*"))
            if (p / "results.json").exists()}
    plot_budgets({k: v for k, v in runs.items() if v["table"]}, Path(cfg.out) / "budgets.png")
    if cfg.crash_test and cfg.attack == "cp" and not cfg.discrete:
        b1 = result["budgets"].get("1")
        deltas = sorted(set(result["deltas"]) | ({b1["chosen"]} if b1 else set()))
        maps = [crash_test(cfg, out, deltas, seed=s) for s in cfg.crash_seeds]
        pooled = pool_crash_tests(maps, deltas, out / "crash_test_pooled.json") if len(maps) > 1 else maps[0]
        result["crash_test"] = {k: pooled.get(k) for k in ("crash_rate", "auc_cells", "auc_states", "verdicts", "done_cells", "cells")}
    write_summary(Path(cfg.out))
    return result


if __name__ == "__main__":
    from cpjax.config import main_guard

    main_guard(main)
