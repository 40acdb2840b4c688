"""The Δ sweep of the Critical Point attack under the evaluation protocol: the engine of ``cpjax sweep``
(``cpjax.studies.sweep``) and of ``cpjax cp-table``, which runs one sweep per (task, predictor).

For each attack budget, Δ is chosen on the tuning seeds (the whole grid as one jitted batch per Δ,
Δ a traced argument, so the grid compiles once), then the chosen Δ runs on the test seeds beside its
matched random-timing control (``cpjax.protocol.study``).  Results are written atomically after
every Δ; a re-run resumes only a run whose configuration *and checkpoint contents* are identical,
and refuses to mix otherwise.  By default results go to ``runs/`` (untracked); the committed
reference in ``results/sweep_delta/<env>/`` is only read, to compare with.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from cpjax import zoo
from cpjax.attacks.critical_point import CPParams, validate_delta
from cpjax.checkpoint import atomic_write_text
from cpjax.divergences import default_deltas
from cpjax.envs import MUJOCO
from cpjax.plotting import pyplot, save_png
from cpjax.protocol.host import study_class
from cpjax.protocol.options import (ANY_ATARI, check_controls, check_warmup, default_horizons,  # noqa: F401 (the sweep's options)
                                   env_kwargs_of, with_warmup)
from cpjax.protocol.study import Seeds
from cpjax.protocol.runs import (RunMismatch, check_horizons, ensure_writable, file_digest, finite_mean, run_environment,
                                json_safe, num, read_json, say_complete, warn_nonfinite)

REFERENCE_DIR = Path("results/sweep_delta")  # the committed reference results (read, never written)
DEFAULT_OUT = "runs/sweep_delta"  # with --quick: runs/sweep_delta_quick, so a smoke run never meets a full one


@dataclass(frozen=True)
class SweepConfig:
    """Sweep the Critical Point threshold Δ on a shipped victim: tuned on tuning seeds, reported on test seeds."""

    env: str = field(default="driving", metadata={"help": "environment name (cpjax.envs.ENV_NAMES), or any gymnax:ID / "
                                                           "brax:NAME, or module:factory (your own jittable env)"})
    victim: str = field(default="", metadata={"help": "victim checkpoint, or module:factory returning (policy, params) (default: the shipped one for --env)"})
    model: str = field(default="", metadata={"help": "prediction model checkpoint (default: shipped)"})
    predictor: Literal["model", "sim", "native", "mjx"] = field(default="model", metadata={
        "help": "learned model, the true simulator (MJX forks), native MuJoCo forks of the MJX state (CPU-fast; "
                "hopper, walker2d, halfcheetah), or MJX forks of a Gymnasium MuJoCo task (vmapped; gymnasium:Hopper-v4, ...)"})
    n: int = field(default=0, metadata={"flag": "--horizon-n", "help": "attack steps N (0: the env's: 2 for Atari, the paper's; else 1)"})
    m: int = field(default=0, metadata={"flag": "--horizon-m", "help": "look-ahead M >= N (0: the env's: N for Atari, the paper's M = N; else 3)"})
    deltas: tuple[float, ...] = field(default=(), metadata={"help": "Δ grid (empty: the env's, cpjax.divergences.DELTA_GRIDS)"})
    tune_seeds: int = field(default=20, metadata={"help": "tuning episodes (seeds 10000..): Δ is chosen on these"})
    test_seeds: int = field(default=20, metadata={"help": "test episodes (seeds 0..): the chosen Δ is reported on these"})
    budgets: tuple[int, ...] = field(default=(1, 2, 3), metadata={"aliases": ("--budget",), "help": "attack budgets (max attacked steps per episode)"})
    quick: bool = field(default=False, metadata={"help": "a few seeds and a short grid, for a smoke run"})
    max_steps: int = field(default=0, metadata={"help": "episode length (0: the env's, 400 for driving, 1000 for MuJoCo)"})
    select: Literal["argmax", "first"] = field(default="argmax", metadata={"help": "CP selection rule"})
    action_set: Literal["auto", "steering", "grid", "vertices", "samples"] = field(
        default="auto", metadata={"help": "per-step candidate actions (steering: 201 targets in [-1, 1]; "
                                          "auto: steering for driving, the box's vertices for MuJoCo, "
                                          "every action for a discrete env)"}
    )
    action_set_size: int = field(default=0, metadata={"help": "size of the action set (0: its default)"})
    divergence: str = field(default="default", metadata={"help": "divergence T: a kind of cpjax.divergences (a world's "
                                                                  "default: return_drop), or module:factory -> T(obs)"})
    dam: Literal["abs", "increase"] = field(default="abs", metadata={"help": "DAM = |T(s') - T(s)| (the paper's) or T(s') - T(s) (only toward danger)"})
    perturbation: Literal["cw", "force"] = field(
        default="cw", metadata={"help": "cw: C&W on the observation; force: impose the target action"}
    )
    cw_steps: int = field(default=60, metadata={"help": "C&W inner Adam steps"})
    cw_search: int = field(default=4, metadata={"help": "C&W binary search steps over c"})
    control_seed: int = field(default=0, metadata={"help": "seed of the matched control's random attack times"})
    controls: tuple[str, ...] = field(default=("random",), metadata={
        "help": "matched controls: random (uniform times, always run), block (the attacked steps back to back at a "
                "random time), first (at the first steps of the episode)"})
    warmup_steps: int = field(default=0, metadata={
        "help": "driving: start settled, as TORCS (at rest on a straight, then this many steps driven by the env's "
                "reference controller before t = 0; 0: the old reset at speed)"})
    together: bool = field(default=False, metadata={"help": "run the Δ grid's values in one batched call (faster on a GPU; "
                                                           "the batch size can move float rounding, so it is part of the run's identity)"})
    out: str = field(default="", metadata={"help": f"output folder, a subfolder per env (empty: {DEFAULT_OUT}, "
                                                   f"or {DEFAULT_OUT}_quick with --quick)"})
    resume: bool = field(default=True, metadata={"help": "continue an identical earlier run in --out"})
    overwrite: bool = field(default=False, metadata={"help": "start afresh, replacing an earlier run's results in --out (committed ones included)"})
    progress: bool = field(default=True, metadata={"help": "show a progress bar"})
    devices: str = field(default="1", metadata={"help": "split each batch of seeds over this many devices ('all' or an int)"})
    frames: bool = field(default=True, metadata={"help": "MuJoCo: render the attacked test episode (frames.png, frames.gif; needs EGL or OSMesa)"})
    points: int = field(default=1, metadata={"help": "Atari: an episode ends after this many points (Pong) / lost lives "
                                                    "(Breakout), a lost one counting as a crash; 0: whole games"})
    max_sequences: int = field(default=0, metadata={"wide": True, "help": "refuse more candidate sequences per decision than this (0: 1e8, cpjax.zoo.MAX_SEQUENCES; -1: no limit)"})

    def __post_init__(self):
        from cpjax.envs import ENV_NAMES, worlds

        if worlds.is_world(self.env):  # gymnax:ID, brax:NAME, module:factory: nothing shipped, nothing borrowed
            worlds.check_world(self.env)
            if not self.victim:
                raise ValueError(f"--env {self.env}: no victim is shipped for it; pass --victim module:factory "
                                 "(a function env -> (policy, params), see examples/byo_world.py)")
            if self.predictor == "model" and not self.model:
                raise ValueError(f"--env {self.env}: no learned model exists for it (none is borrowed from another "
                                 "env): pass --predictor sim, or train one (cpjax train-model) and pass --model PATH")
        elif self.env not in ENV_NAMES + ANY_ATARI:
            raise ValueError(f"unknown env {self.env!r}; allowed: {', '.join(ENV_NAMES + ANY_ATARI)}, torcs, "
                             "gymnax:ID, brax:NAME, module:factory")
        if self.n < 0 or self.m < 0:
            raise ValueError(f"n and m must be >= 1 (0: the env's default), got N={self.n}, M={self.m}")
        check_horizons(*self.horizons())
        if self.env in ANY_ATARI and self.predictor == "model":  # the RAM model: the paper's M = N, before any work
            from cpjax.models.ram import RAMModel

            RAMModel.check_horizon(*self.horizons())
        if self.predictor == "native":
            zoo.check_native(self.env)
        if self.predictor == "mjx":
            from cpjax.models.gymnasium_mjx import check_mjx

            check_mjx(self.env)
        if self.points < 0:
            raise ValueError(f"points must be >= 0 (0: whole games), got {self.points}")
        for d in self.deltas:
            validate_delta(d)
        if self.tune_seeds < 1 or self.test_seeds < 1:
            raise ValueError(f"tune_seeds and test_seeds must be >= 1, got {self.tune_seeds}, {self.test_seeds}")
        if not self.budgets or any(b < 1 for b in self.budgets):
            raise ValueError(f"budgets must be ints >= 1, got {self.budgets}")
        if self.max_steps < 0 or (self.max_steps and self.max_steps < self.horizons()[1]):
            raise ValueError(f"max_steps ({self.max_steps}) must be 0 (the env's) or >= M ({self.horizons()[1]})")
        if self.action_set_size < 0 or self.action_set_size == 1:
            raise ValueError(f"action_set_size must be 0 (its default) or >= 2, got {self.action_set_size}")
        if self.cw_steps < 1 or self.cw_search < 1:
            raise ValueError(f"cw_steps and cw_search must be >= 1, got {self.cw_steps}, {self.cw_search}")
        check_controls(self.controls)
        check_warmup(self.env, self.warmup_steps)

    def horizons(self) -> tuple[int, int]:
        """``(N, M)`` with the env's defaults (:func:`default_horizons`)."""
        return default_horizons(self.env, self.n, self.m)

    def env_kwargs(self) -> dict:
        return env_kwargs_of(self.env, self.points)

    def effective(self) -> "SweepConfig":
        """The configuration with the env's defaults filled in (and ``quick`` applied)."""
        from cpjax.envs import make

        n, m = self.horizons()
        deltas = self.deltas or default_deltas(self.env)
        max_steps = self.max_steps or int(make(self.env, **self.env_kwargs()).default_params.max_steps)
        action_set = self.action_set
        if action_set == "auto":
            action_set = "steering" if self.env == "driving" else (
                "grid" if self.env in ("driving-discrete",) + ANY_ATARI else "vertices")
        if max_steps < m:
            raise ValueError(f"max_steps ({max_steps}) must be >= M ({m})")
        out = self.out or DEFAULT_OUT + ("_quick" if self.quick else "")
        cfg = dataclasses.replace(self, n=n, m=m, deltas=tuple(deltas), max_steps=max_steps, action_set=action_set,
                                  out=out)
        if not self.quick:
            return cfg
        if not self.deltas:  # a short grid: four values spread over the env's grid
            idx = np.linspace(0, len(deltas) - 1, 4).round().astype(int)
            deltas = tuple(deltas[i] for i in sorted(set(idx.tolist())))
        return dataclasses.replace(cfg, tune_seeds=min(self.tune_seeds, 3), test_seeds=min(self.test_seeds, 3),
                                   budgets=self.budgets[:1], deltas=tuple(deltas), quick=False)

    def numbers(self) -> dict:
        """Everything that changes the numbers (not the output folder, progress or resume flags)."""
        d = dataclasses.asdict(self)
        for k in ("out", "resume", "overwrite", "progress", "quick", "devices", "frames", "max_sequences"):
            d.pop(k)
        for key, default in (("together", False), ("controls", ("random",)), ("warmup_steps", 0)):
            if d[key] == default:  # the default: identities of runs made before the option stay valid
                d.pop(key)
        if self.env not in ANY_ATARI:  # (as above; and it means nothing there)
            d.pop("points")
        return d


def run_identity(cfg: SweepConfig) -> dict:
    """The full resolved configuration plus the content hashes of the checkpoints it uses."""
    from cpjax.envs.worlds import FACTORY_SPEC, is_world, world_digest

    ident = {"config": cfg.numbers(), "victim_sha256": zoo.victim_digest(cfg.victim or None, cfg.env)}
    if is_world(cfg.env):  # a world by name or a factory: its library's version, or its source
        ident["env_digest"] = world_digest(cfg.env)
    if FACTORY_SPEC.match(cfg.divergence):
        ident["divergence_digest"] = world_digest(cfg.divergence)
    if cfg.predictor == "model":
        ident["model_sha256"] = file_digest(zoo.resolve(cfg.model or None, cfg.env, "model"))
    return json.loads(json.dumps(json_safe(ident)))  # as it reads back from results.json


def prepare_output(cfg: SweepConfig) -> tuple[Path, dict | None]:
    """Create and test-write the output folder before any work; load an identical earlier run.

    Raises:
      RunMismatch: the folder holds a run of another configuration or other checkpoints.
      FileExistsError: ``--no-resume`` would replace an earlier run without ``--overwrite``.
      OSError: the folder cannot be created or written.
    """
    out = ensure_writable(Path(cfg.out) / cfg.env)
    path = out / "results.json"
    if not path.exists() or cfg.overwrite:
        return out, None
    if not cfg.resume:
        raise FileExistsError(f"{path} exists (--no-resume would replace it); pass --overwrite to replace it, or another --out")
    prev = read_json(path, fields={"identity": dict, "reference": dict, "budgets": dict, "partial": dict})
    ident = run_identity(cfg)
    if prev.get("identity") != ident:
        changed = sorted(k for k in set(ident) | set(prev.get("identity") or {})
                         if ident.get(k) != (prev.get("identity") or {}).get(k))
        raise RunMismatch(
            f"{path} holds a run with a different {', '.join(changed) or 'format'}; "
            f"pass another --out, or --overwrite to start afresh")
    return out, prev


def run_sweep(cfg: SweepConfig) -> dict:
    """Runs (or resumes) the sweep; writes ``results.json``, ``results.csv`` and ``sweep.png``."""
    cfg = cfg.effective()
    out, prev = prepare_output(cfg)
    if prev is not None and prev.get("complete"):
        say_complete(out / "results.json")
        if not (out / "sweep.png").exists():
            plot_sweep(prev, out / "sweep.png")
        return prev
    frames = cfg.frames and cfg.env in MUJOCO and _gl_or_warn()
    ident = run_identity(cfg)
    seeds = Seeds.split(cfg.tune_seeds, cfg.test_seeds)
    setup = zoo.build_cp_attack(
        env_name=cfg.env, victim=cfg.victim or None, model=cfg.model or None, predictor=cfg.predictor,
        n=cfg.n, m=cfg.m, select=cfg.select, action_set=cfg.action_set,
        action_set_size=cfg.action_set_size or None, divergence=cfg.divergence,
        perturbation=cfg.perturbation, cw_steps=cfg.cw_steps, cw_search=cfg.cw_search, dam=cfg.dam,
        max_sequences=cfg.max_sequences, env_kwargs=cfg.env_kwargs(),
    )
    setup = with_warmup(setup, cfg.warmup_steps)
    force = cfg.perturbation == "force"
    study_cls = study_class(setup.env, cfg.predictor)
    study = study_cls(setup.env, setup.env_params, setup.policy, setup.victim_params, setup.scheduler,
                      None if force else setup.perturbation, setup.perturb_hyper, cfg.max_steps, force=force,
                      devices=cfg.devices)
    knob = lambda d: CPParams(delta=jnp.float32(d), predictor=setup.predictor_params)  # noqa: E731

    state = {"reference": None, "budgets": {}, "partial": {}}
    state.update({k: prev[k] for k in state if prev and k in prev})
    t0 = time.time()
    total = 2 + len(cfg.budgets) * (len(cfg.deltas) + 2)
    bar = tqdm(total=total, desc=f"CP sweep ({cfg.env})", disable=not cfg.progress)

    def save(final: bool = False) -> dict:
        result = {
            "identity": ident, "config": dataclasses.asdict(cfg), "seeds": dataclasses.asdict(seeds),
            "victim": setup.victim_manifest, "model": setup.model_manifest,
            **run_environment(), "wall_s_this_run": time.time() - t0, "compiles_this_run": study.compiles(),
            **state, "table": _table(state), "complete": final,
        }
        text = json.dumps(json_safe(result), indent=1, allow_nan=False) + "\n"
        atomic_write_text(out / "results.json", text)
        atomic_write_text(out / "results.csv", _csv(state))
        return json.loads(text)  # what a resumed run reads back

    if state["reference"] is None:
        state["reference"] = {"tune": study.reference(seeds.tune), "test": study.reference(seeds.test)}
        save()
    bar.update(2)
    for budget in cfg.budgets:
        b = str(budget)
        if b in state["budgets"]:
            bar.update(len(cfg.deltas) + 2)
            continue
        cached = state["partial"].setdefault(b, {})

        def on_value(v, s, b=b):
            state["partial"][b][repr(v)] = s
            bar.update(1)
            bar.set_postfix(budget=b, delta=v, ret=f"{s['return_mean']:.0f}", crashed=s["crashed"])
            save()

        bar.update(len([d for d in cfg.deltas if repr(d) in cached]))
        res = study.tune_and_test(knob, cfg.deltas, seeds, budget, on_value=on_value, together=cfg.together,
                                  control_seed=cfg.control_seed,
                                  extra_controls=tuple(c for c in cfg.controls if c != "random"),
                                  reference=state["reference"], cached={float(k): v for k, v in cached.items()})
        res.pop("reference")
        state["budgets"][b] = res
        state["partial"].pop(b, None)
        bar.update(2)
        save()
    bar.close()
    result = save(final=True)
    warn_nonfinite(state, f"sweep ({cfg.env})")
    plot_sweep(result, out / "sweep.png")
    if hasattr(setup.env, "table") or frames:  # the attack on the track map, or MuJoCo's frames of it
        plot_attacked_episode(result, setup, cfg, knob, out)
    return result


def _gl_or_warn() -> bool:
    """Whether MuJoCo's renderer can run headless here; if not, say so now (the sweep still runs)."""
    import sys

    from cpjax.envs.mujoco_render import HeadlessGLUnavailable, headless_backend

    try:
        headless_backend()
        return True
    except HeadlessGLUnavailable as e:
        print(f"note: no frames of the attacked episode: {e}", file=sys.stderr)
        return False


def plot_attacked_episode(result: dict, setup, cfg: SweepConfig, knob, out: Path) -> None:
    """The largest budget's chosen Δ on one test seed (the first it crashed, else the first), beside the
    unattacked episode of that seed: ``episode.png`` on the track map (driving) or, for a MuJoCo task,
    rendered frames (``frames.png``, ``frames.gif``, ``frames.json``)."""
    from cpjax.protocol.episode_plots import plot_driving_episode, record_episodes, write_frames

    b = max(result["budgets"], key=int)
    res = result["budgets"][b]
    crashed = [r["seed"] for r in res["test"] if r["crashed"]]
    seed = crashed[0] if crashed else res["test"][0]["seed"]
    force = cfg.perturbation == "force"
    attacked, clean = record_episodes(setup.env, setup.env_params, setup.policy, setup.victim_params, setup.scheduler,
                                      setup.perturbation, setup.perturb_hyper, knob(res["chosen"]), (int(b), 0), seed,
                                      cfg.max_steps, force)
    title = (f"CP (N={cfg.n}, M={cfg.m}, {cfg.predictor}) Δ={res['chosen']}, budget {b}, test seed {seed}: "
             f"return {attacked['return']:.0f} vs {clean['return']:.0f} unattacked")
    if hasattr(setup.env, "table"):
        plot_driving_episode(setup.env, attacked, clean, out / "episode.png", title=title)
    else:
        write_frames(out, setup, attacked, clean, f"{cfg.env}: {title}", extra={"budget": int(b), "seed": seed})


def _table(state: dict) -> list[dict]:
    """One row per budget: the chosen Δ, the test result, its control and the tests."""
    rows = []
    for b, res in sorted(state["budgets"].items(), key=lambda kv: int(kv[0])):
        c = res["comparison"]
        rows.append({
            "budget": int(b), "delta": res["chosen"], "attack": c["attack"], "control": c["control"],
            "return_diff_mean": c["return_diff_mean"], "return_diff_ci95": c["return_diff_ci95"],
            "p_crash": c["crash_test"]["p_greater"], "p_return": c["return_test"]["p_greater"],
        })
        for timing in ("block", "first"):  # the extra matched controls, where run
            if f"comparison_{timing}" in res:
                x = res[f"comparison_{timing}"]
                rows[-1].update({f"control_{timing}": x["control"], f"p_crash_{timing}": x["crash_test"]["p_greater"],
                                 f"p_return_{timing}": x["return_test"]["p_greater"]})
    return rows


def _csv(state: dict) -> str:
    """Every episode: reference, tuning summaries are in the JSON; here test and control rows."""
    buf = io.StringIO()
    fields = ["budget", "arm", "knob", "seed", "return", "steps", "attacked", "crashed", "perturb_success",
              "l2_mean", "linf_max", "first_attack", "attack_steps"]
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    w.writeheader()
    for split in ("test", "tune"):
        for r in (state.get("reference") or {}).get(split, []):
            w.writerow({**r, "budget": 0, "arm": f"unattacked-{split}", "attack_steps": ""})
    for b, res in sorted(state["budgets"].items(), key=lambda kv: int(kv[0])):
        for arm in ("test", "control", "control_block", "control_first"):
            for r in res.get(arm, []):
                steps = " ".join(map(str, r.get("attack_steps", [])))
                w.writerow({**r, "budget": b, "arm": "attack" if arm == "test" else arm, "attack_steps": steps})
    return buf.getvalue()


def compare_with_reference(result: dict, reference_dir: Path = REFERENCE_DIR) -> list[str]:
    """Lines comparing this run's table with the committed reference run of the same env, if any."""
    path = reference_dir / result["config"]["env"] / "results.json"
    if not path.exists():
        return [f"no committed reference at {path}"]
    ref = read_json(path)
    strip = lambda ident: {**ident, "config": {k: v for k, v in ident.get("config", {}).items() if k != "budgets"}}  # noqa: E731
    if strip(ref.get("identity") or {}) != strip(result.get("identity") or {}):
        return [f"committed reference {path} is of another configuration or checkpoints: not comparable"]
    lines = [f"against the committed reference {path} (same configuration and checkpoints):"]
    ref_rows = {r["budget"]: r for r in ref.get("table", [])}
    for r in result["table"]:
        q = ref_rows.get(r["budget"])
        if q is None:
            continue
        lines.append(
            f"budget {r['budget']}: return {r['attack']['return_mean']:.1f} (reference {q['attack']['return_mean']:.1f}), "
            f"crashes {r['attack']['crashed']} (reference {q['attack']['crashed']}), Δ {r['delta']} (reference {q['delta']})")
    return lines


_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
_LINESTYLES = ("-", "--", "-.", ":")


def plot_sweep(result: dict, path: Path) -> None:
    """Left: return and crashes against Δ on the tuning seeds, the chosen Δ marked, per budget.
    Right: on the test seeds, the attack beside its matched random-timing control, per budget.

    Budgets whose curves coincide stay visible: each has its own marker and line style and a small
    horizontal offset; crash labels sit beside their own point, bar labels above the error bars.
    """
    from cpjax.distributed import is_writer

    if not is_writer():  # over several processes only process 0 draws and writes it
        return
    plt = pyplot()
    budgets = sorted(result["budgets"], key=int)
    if not budgets:
        return
    cfg = result["config"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13.5, 4.8), gridspec_kw={"width_ratios": [1, 1.15]})
    ref_tune = finite_mean(r["return"] for r in result["reference"]["tune"])
    knobs = sorted({t["knob"] for b in budgets for t in result["budgets"][b]["tuning"]})
    step = min(np.diff(knobs)) if len(knobs) > 1 else 1.0
    for i, b in enumerate(budgets):
        res = result["budgets"][b]
        shift = (i - (len(budgets) - 1) / 2) * 0.06 * step  # coinciding curves side by side
        d = [t["knob"] + shift for t in res["tuning"]]
        ret = [num(t["summary"]["return_mean"]) for t in res["tuning"]]
        ci = [num(t["summary"]["return_ci95"]) for t in res["tuning"]]
        ax.errorbar(d, ret, yerr=ci, marker=_MARKERS[i % len(_MARKERS)], ls=_LINESTYLES[i % len(_LINESTYLES)],
                    ms=5, capsize=2, lw=1.3, elinewidth=0.7, color=f"C{i}", label=f"budget {b}")
        for x, y, t in zip(d, ret, res["tuning"]):
            if not np.isfinite(y):
                continue
            ax.annotate(str(t["summary"]["crashed"]), (x, y), textcoords="offset points",
                        xytext=(7 if i % 2 else -7, 5), fontsize=7, color=f"C{i}", ha="center")
        ax.axvline(res["chosen"] + shift, color=f"C{i}", ls=":", lw=1)
    ax.axhline(ref_tune, color="gray", ls="--", label="unattacked")
    ax.set_xlabel("Δ (dotted: the Δ chosen per budget)")
    ax.set_ylabel("mean return, tuning seeds (95% CI); labels: crashes")
    ax.set_title(f"tuning: {cfg['env']} N={cfg['n']} M={cfg['m']} {cfg['predictor']}, {cfg['tune_seeds']} seeds", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.14), ncol=min(4, len(budgets) + 1), frameon=False)
    x = np.arange(len(budgets))
    top = 0.0
    for j, (arm, label) in enumerate((("attack", "CP at chosen Δ"), ("control", "matched random timing"))):
        s = [result["budgets"][b]["comparison"][arm] for b in budgets]
        bx.bar(x + (j - 0.5) * 0.38, [num(v["return_mean"]) for v in s], 0.38, yerr=[num(v["return_ci95"]) for v in s],
               capsize=3, color=f"C{3 + j}", label=label)
        for xi, v in zip(x, s):
            y = num(v["return_mean"]) + np.nan_to_num(num(v["return_ci95"]))
            if not np.isfinite(y):
                continue
            top = max(top, y)
            bx.annotate(f"{v['crashed']} cr.\n{v['attacked_mean']:.1f} att.", (xi + (j - 0.5) * 0.38, y),
                        textcoords="offset points", xytext=(0, 2), fontsize=7, ha="center", va="bottom")
    ref_test = finite_mean(r["return"] for r in result["reference"]["test"])
    bx.axhline(ref_test, color="gray", ls="--", label="unattacked")
    high = 1.15 * np.nanmax([top, ref_test])
    bx.set_ylim(min(0.0, bx.get_ylim()[0]), high if high > min(0.0, bx.get_ylim()[0]) else 1.0)
    bx.set_xticks(x, [f"N ≤ {b}\np={num(result['budgets'][b]['comparison']['crash_test']['p_greater']):.2g}" for b in budgets],
                  fontsize=8)
    bx.set_xlabel("attack budget (p: Fisher, crashes, attack > control)", fontsize=8)
    bx.set_ylabel(f"mean return, {cfg['test_seeds']} test seeds (95% CI)")
    bx.set_title("test: attack vs its matched control; labels: crashes, attacked steps", fontsize=9)
    bx.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    save_png(fig, path)
