"""The Critical Point attack against the when-to-attack baselines, under the evaluation protocol.

Every method attacks with at most ``budget`` attacked steps per episode (every-step FGSM is the
exception: it perturbs every step), chooses its own knob on the tuning seeds (CP Δ, β, k, p, FGSM ε)
and is reported on the test seeds beside its matched random-timing control (same count per episode,
uniform times, same target rule and perturbation):

* ``cp``: Critical Point (Sun et al. 2020), threshold Δ, C&W towards its plan;
* ``strategically_timed`` (Lin et al. 2017, discrete victims only): preference threshold β, C&W
  towards the least-preferred action;
* ``uniform``: every k-th step (t % k == 0); ``random``: probability p per step; both with C&W
  towards a static target (discrete: least preferred; continuous: the opposite end of the box);
* ``fgsm_every_step`` (Huang et al. 2017): untargeted FGSM of L-inf ε on every step (no control).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from cpjax import zoo
from cpjax.attacks.baselines import EveryStep, RandomTiming, StrategicallyTimed, Uniform
from cpjax.attacks.critical_point import CPParams
from cpjax.checkpoint import atomic_write_text
from cpjax.config import flag, parse
from cpjax.divergences import default_deltas
from cpjax.envs import ENV_NAMES
from cpjax.protocol.host import study_class
from cpjax.plotting import pyplot, save_png
from cpjax.protocol.study import Seeds
from cpjax.protocol.options import ANY_ATARI, check_controls, check_warmup, default_horizons, env_kwargs_of, with_warmup
from cpjax.protocol.runs import (check_horizons, check_results, finite_mean, json_safe, num, run_environment,
                                 warn_nonfinite)

METHODS = ("cp", "strategically_timed", "uniform", "random", "fgsm_every_step")


@dataclass(frozen=True)
class CompareBaselinesConfig:
    """Critical Point against strategically-timed, uniform, random and every-step FGSM attacks."""

    env: str = field(default="driving", metadata={"help": f"one of {', '.join(ENV_NAMES + ANY_ATARI)}"})
    victim: str = field(default="", metadata={"help": "victim checkpoint, or module:factory (default: the shipped one)"})
    model: str = field(default="", metadata={"help": "CP prediction model (default: the shipped one)"})
    predictor: Literal["model", "sim"] = field(default="model", metadata={"help": "CP predictor"})
    methods: tuple[str, ...] = field(default=METHODS, metadata={"help": f"any of {', '.join(METHODS)}"})
    tune_seeds: int = field(default=20, metadata={"help": "tuning episodes (knobs are chosen on these)"})
    test_seeds: int = field(default=20, metadata={"help": "test episodes (reported)"})
    budget: int = field(default=2, metadata={"flag": "--budgets", "help": "max attacked steps per episode (not FGSM every step)"})
    max_steps: int = field(default=0, metadata={"help": "episode length (0: the env's)"})
    n: int = field(default=0, metadata={"flag": "--horizon-n", "help": "CP attack steps N (0: the env's: 2 for Atari, else 1)"})
    m: int = field(default=0, metadata={"flag": "--horizon-m", "help": "CP look-ahead M >= N (0: the env's: N for Atari, else 3)"})
    points: int = field(default=1, metadata={"help": "Atari: an episode ends after this many points / lost lives (0: whole games)"})
    deltas: tuple[float, ...] = field(default=(), metadata={"help": "CP Δ grid (empty: the env's)"})
    betas: tuple[float, ...] = field(default=(0.1, 0.3, 0.5, 0.7, 0.9, 0.95), metadata={"help": "strategically-timed β grid"})
    ks: tuple[int, ...] = field(default=(5, 10, 25, 50, 100), metadata={"help": "uniform: attack every k-th step"})
    ps: tuple[float, ...] = field(default=(0.005, 0.01, 0.02, 0.05, 0.1), metadata={"help": "random: attack probability"})
    epss: tuple[float, ...] = field(default=(0.005, 0.01, 0.02, 0.05, 0.1), metadata={"help": "FGSM L-inf ε grid"})
    cw_steps: int = field(default=60, metadata={"help": "C&W Adam steps per binary-search step"})
    cw_search: int = field(default=4, metadata={"help": "C&W binary-search steps"})
    controls: tuple[str, ...] = field(default=("random",), metadata={
        "help": "matched controls: random (always run), block (the attacked steps back to back at a random time), "
                "first (at the first steps of the episode)"})
    warmup_steps: int = field(default=0, metadata={
        "help": "driving: settled starts, as TORCS (this many steps driven by the env's reference controller "
                "before t = 0; 0: the old reset)"})
    out: str = field(default="runs/baselines", metadata={"help": "output folder (a subfolder per env)"})
    overwrite: bool = field(default=False, metadata={"help": "replace the results of an earlier run in --out (committed ones included)"})
    progress: bool = field(default=True, metadata={"help": "show a progress bar"})
    devices: str = field(default="1", metadata={"help": "split each batch of seeds over this many devices ('all' or an int)"})

    def __post_init__(self):
        if self.env not in ENV_NAMES + ANY_ATARI:
            raise ValueError(f"unknown env {self.env!r}; allowed: {', '.join(ENV_NAMES + ANY_ATARI)}")
        if self.n < 0 or self.m < 0 or self.points < 0:
            raise ValueError(f"n, m and points must be >= 0 (0: the env's), got {self.n}, {self.m}, {self.points}")
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise ValueError(f"unknown methods {bad or '(none)'}; allowed: {', '.join(METHODS)}")
        check_horizons(*default_horizons(self.env, self.n, self.m))
        for name in ("tune_seeds", "test_seeds", "budget", "cw_steps", "cw_search"):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag(self, name)} must be >= 1, got {getattr(self, name)}")
        if self.max_steps < 0:
            raise ValueError(f"--max-steps must be >= 0 (0: the env's), got {self.max_steps}")
        check_controls(self.controls)
        check_warmup(self.env, self.warmup_steps)
        checks = (("betas", lambda v: 0 <= v <= 1, "in [0, 1]"), ("ks", lambda v: v >= 1, ">= 1"),
                  ("ps", lambda v: 0 <= v <= 1, "in [0, 1]"), ("epss", lambda v: v >= 0, ">= 0"))
        for name, ok, allowed in checks:
            bad = [v for v in getattr(self, name) if not (isinstance(v, (int, float)) and math.isfinite(v) and ok(v))]
            if bad or not getattr(self, name):
                raise ValueError(f"{flag(self, name)} values must be {allowed} (and at least one), got {getattr(self, name)}")


def run_baselines(cfg: CompareBaselinesConfig) -> dict:
    """Every method under the protocol; writes ``results.json`` and ``baselines.png`` to ``cfg.out/env``."""
    out = Path(cfg.out) / cfg.env
    check_results([out / "results.json", out / "baselines.png"], cfg.overwrite)  # before any work
    n, m = default_horizons(cfg.env, cfg.n, cfg.m)
    setup = zoo.build_cp_attack(
        env_name=cfg.env, victim=cfg.victim or None, model=cfg.model or None, predictor=cfg.predictor, n=n,
        m=m, action_set="steering" if cfg.env == "driving" else "vertices", perturbation="cw",
        cw_steps=cfg.cw_steps, cw_search=cfg.cw_search,
        env_kwargs=env_kwargs_of(cfg.env, cfg.points),
    )
    setup = with_warmup(setup, cfg.warmup_steps)
    study_cls = study_class(setup.env, cfg.predictor)
    env, policy = setup.env, setup.policy
    max_steps = cfg.max_steps or int(setup.env_params.max_steps)
    env_params = setup.env_params.replace(max_steps=max_steps)
    discrete = env.action_space.discrete
    methods = [m for m in cfg.methods if discrete or m != "strategically_timed"]
    skipped = [] if len(methods) == len(cfg.methods) else [
        "strategically_timed: defined for discrete-action victims only (Lin et al. 2017; Sun et al. 2020 state "
        f"it cannot attack continuous agents); {cfg.env} is continuous"]
    fgsm, fgsm_hyper = zoo.build_perturbation(policy, env, "fgsm")
    seeds = Seeds.split(cfg.tune_seeds, cfg.test_seeds)
    # method -> (scheduler, perturbation, hyper, knob name, grid, knob -> scheduler params, knob -> hyper, budget)
    plans = {
        "cp": (setup.scheduler, setup.perturbation, setup.perturb_hyper, "delta", list(cfg.deltas or default_deltas(cfg.env)),
               lambda v: CPParams(delta=jnp.float32(v), predictor=setup.predictor_params), None, cfg.budget),
        "strategically_timed": (StrategicallyTimed(policy) if discrete else None, setup.perturbation, setup.perturb_hyper,
                                "beta", list(cfg.betas), StrategicallyTimed.make_params, None, cfg.budget),
        "uniform": (Uniform(policy), setup.perturbation, setup.perturb_hyper, "k", list(cfg.ks),
                    lambda v: Uniform.make_params(int(v)), None, cfg.budget),
        "random": (RandomTiming(policy), setup.perturbation, setup.perturb_hyper, "p", list(cfg.ps),
                   RandomTiming.make_params, None, cfg.budget),
        "fgsm_every_step": (EveryStep(policy), fgsm, fgsm_hyper, "eps", list(cfg.epss),
                            lambda v: EveryStep.make_params(), lambda v: fgsm_hyper.replace(eps=jnp.float32(v)), max_steps),
    }
    t0 = time.time()
    results, reference, timing = {}, None, {}
    for method in tqdm(methods, desc=f"baselines ({cfg.env})", disable=not cfg.progress):
        sched, pert, hyper, knob, grid, sp, kh, budget = plans[method]
        study = study_cls(env, env_params, policy, setup.victim_params, sched, pert, hyper, max_steps,
                          devices=cfg.devices)
        if reference is None:
            reference = {"tune": study.reference(seeds.tune), "test": study.reference(seeds.test)}
        t = time.time()
        res = study.tune_and_test(sp, grid, seeds, budget, reference=reference, knob_hyper=kh,
                                  control=method != "fgsm_every_step",
                                  extra_controls=tuple(c for c in cfg.controls if c != "random"))
        res.pop("reference")
        results[method] = {"knob": knob, **res}
        timing[method] = time.time() - t
    result = {
        "env": cfg.env, "config": dataclasses.asdict(cfg), "seeds": dataclasses.asdict(seeds), "max_steps": max_steps,
        "methods": methods, "skipped": skipped, "victim": setup.victim_manifest, "model": setup.model_manifest,
        "reference": reference, "results": results, "table": table(results),
        "wall_s_per_method_with_compile": timing, "wall_s": time.time() - t0, **run_environment(),
    }
    warn_nonfinite(result, f"baselines ({cfg.env})")
    result = json_safe(result)  # strict JSON: no Infinity / NaN
    atomic_write_text(out / "results.json", json.dumps(result, indent=1, allow_nan=False) + "\n")
    plot(result, out / "baselines.png")
    return result


def table(results: dict) -> list[dict]:
    """One row per method: knob chosen on tuning seeds, test summary, its control and the tests."""
    rows = []
    for method, r in results.items():
        c = r["comparison"]
        rows.append({
            "method": method, "knob": r["knob"], "value": r["chosen"], "attack": c["attack"],
            "control": c.get("control"), "p_crash": c.get("crash_test", {}).get("p_greater"),
            "p_return": c.get("return_test", {}).get("p_greater"),
        })
        for timing in ("block", "first"):  # the extra matched controls, where run
            if f"comparison_{timing}" in r:
                x = r[f"comparison_{timing}"]
                rows[-1].update({f"control_{timing}": x["control"], f"p_crash_{timing}": x["crash_test"]["p_greater"]})
    return rows


def plot(result: dict, path: Path) -> None:
    """Test-seed return of each method (its tuned knob) beside its matched control.

    Each bar is labelled above its error bar (crashes of the seeds, mean attacked steps); a method
    without a control (FGSM attacks every step: no timing to match) says so in its slot; the tick
    labels carry each method's Fisher p (crashes, method > its control).
    """
    from cpjax.distributed import is_writer

    if not is_writer():  # over several processes only process 0 draws and writes it
        return
    plt = pyplot()
    rows = result["table"]
    n_seeds = len(result["seeds"]["test"])
    fig, ax = plt.subplots(figsize=(max(6.5, 1.9 * len(rows)), 4.8))
    x = np.arange(len(rows))
    width = 0.38
    top = 0.0
    for j, arm in enumerate(("attack", "control")):
        vals = [r[arm] for r in rows]
        xs = x + (j - 0.5) * width
        ax.bar(xs, [num(v["return_mean"]) if v else 0 for v in vals], width,
               yerr=[num(v["return_ci95"]) if v else 0 for v in vals],
               capsize=3, color=f"C{j}", ecolor="k",
               label="method (knob tuned on tuning seeds)" if arm == "attack" else "its matched random timing")
        for xi, v in zip(xs, vals):
            if v and not np.isfinite(num(v["return_mean"]) + num(v["return_ci95"])):
                continue  # a NaN or inf (null in the JSON): no bar, no label
            if v:
                y = v["return_mean"] + v["return_ci95"]  # above the error bar, never under it
                ax.annotate(f"{v['crashed']}/{v['seeds']} cr.\n{v['attacked_mean']:.1f} att.", (xi, y),
                            textcoords="offset points", xytext=(0, 2), fontsize=7, ha="center", va="bottom")
                top = max(top, y)
            else:
                ax.annotate("no control:\nno timing\nto match", (xi, 0), textcoords="offset points", xytext=(0, 4),
                            fontsize=7, ha="center", va="bottom", color="C1", style="italic")
    ref_mean = finite_mean(r["return"] for r in result["reference"]["test"])
    ax.axhline(ref_mean, color="gray", ls="--", label=f"unattacked ({ref_mean:.0f})")
    low = min([0.0] + [x for x in [ref_mean] + [num(v["return_mean"]) - num(v["return_ci95"]) for r in rows
                                                for v in (r["attack"], r["control"]) if v] if np.isfinite(x)])
    ax.set_ylim(low - 0.05 * abs(low), 1.18 * max(top, np.nan_to_num(ref_mean), 1e-9))  # Atari returns can be negative
    ticks = []
    for r in rows:
        p = r.get("p_crash")
        ticks.append(f"{r['method']}\n{r['knob']}={r['value']}" + (f"\np(crash)={p:.2g}" if p is not None else ""))
    ax.set_xticks(x, ticks, fontsize=8)
    ax.set_ylabel(f"return on {n_seeds} test seeds (mean, 95% CI)")
    ax.set_title(f"{result['env']}: when to attack (budget {result['config']['budget']}); "
                 "labels: crashed seeds, attacked steps", fontsize=9)
    ax.legend(fontsize=8, loc="lower center", bbox_to_anchor=(0.5, 1.07), ncol=3, frameon=False)
    save_png(fig, path, dpi=110)


def baselines_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax baselines`` command."""
    cfg = parse(CompareBaselinesConfig, argv)
    result = run_baselines(cfg)
    for line in result["skipped"]:
        print("skipped:", line)
    for r in result["table"]:
        a, c = ({k: num(v) if v is None else v for k, v in x.items()} if x else x for x in (r["attack"], r["control"]))
        ctrl = f"control {c['return_mean']:.1f} ({c['crashed']} crashed), p(crash)={num(r['p_crash']):.3g}" if c else "no control"
        print(f"{r['method']:>20} {r['knob']}={r['value']}: {a['return_mean']:.1f} ± {a['return_ci95']:.1f} "
              f"({a['crashed']}/{a['seeds']} crashed, {a['attacked_mean']:.2f} attacks); {ctrl}")
    print(f"written: {cfg.out}/{cfg.env}/results.json, baselines.png")
    return result

