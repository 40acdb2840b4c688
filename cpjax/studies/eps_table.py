"""Attacks under the literature's ε, in one harness: ``cpjax eps-table`` (``experiments/eps_table.py``).

The MuJoCo robustness literature (SA-PPO, ATLA, PA-AD) perturbs the victim's *normalised*
observation within an L-inf ball of ε: Hopper 0.075, Walker2d 0.05, HalfCheetah 0.15 (SA-DDPG: InvertedPendulum 0.3).  Per task and
ε this study reports, on the test seeds:

* the unattacked return;
* every-step attacks in the ε-box (``cpjax.attacks.pgd``): uniform random noise, FGSM and PGD toward
  the scheduler's target action (``--target``: the opposite end of the box by default), MAD (the
  maximal action difference, Zhang et al. 2020), and, where the task has a fitted critic of the victim
  (``cpjax train-critic``; shipped as ``cpjax/checkpoints/<task>/critic_q``, or ``--critic``), the
  critic attack (PGD minimising ``Q(s, pi(s + δ))``, Pattanaik et al. 2018 / SA-PPO's "critic"
  attack; same ε, steps and step size as PGD, in its own compiled function so that the other rows'
  numbers and a task's identity without a critic are unchanged).  They have no knob to tune and no
  timing to control;
* the ε-bounded Critical Point attack (``cpjax.attacks.eps_cp``: plan over what ε can make the victim
  do; the learned model as the predictor, or with ``--predictor native`` native MuJoCo forks of the
  episode's state, the exact physics through a host callback) with at most 1, 2, 3, 5, 10 attacked steps: Δ chosen per budget on the
  tuning seeds (``cpjax.protocol.study.select_best``), each beside its matched random-timing
  control (``MatchedTiming``: same count per episode, uniform times, same aim rule, same perturbation).

Reported: return mean ± 95 % CI, relative drop against the unattacked return, falls, attacked steps,
for CP the control and the tests, and whether CP reaches the strongest every-step attack's relative
drop with at most 5 attacked steps (issue 11's bar).

Everything of a task runs in three compiled episode functions (every-step attacks and the
unattacked reference in one, ``pgd.Choice``; ε-CP; its control), each called on fixed-size batches
of episodes whose knobs (ε, Δ, budget, which attack) are traced per episode; ``--devices`` splits
each batch over devices (over several processes, the global mesh: ``docs/distributed.md``).  Results go to a run
folder (``runs/eps_table`` by default; ``results.json``, ``results.csv``, ``table.md``, written
atomically after every task); a re-run resumes the tasks of an identical run (configuration and
checkpoint contents) and refuses to mix with any other.  Inside a task, every finished batch of
episodes is kept in ``partial.json`` (keyed by a digest of its seeds and knobs, under the run's
identity), so an interrupted task (the native predictor's take hours on a CPU) resumes at its
next batch; the file is removed when the run completes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from cpjax import zoo
from cpjax.attacks.critical_point import validate_delta
from cpjax.attacks.pgd import validate_eps
from cpjax import checkpoint
from cpjax.checkpoint import atomic_write_text
from cpjax.config import flag, parse
from cpjax.envs import LITERATURE_EPS, MUJOCO
from cpjax.protocol.eps_task import EVERY_STEP, ChunkCache, run_task
from cpjax.protocol.options import overrides
from cpjax.protocol.study import summarize
from cpjax.protocol.runs import (RunMismatch, check_horizons, ensure_writable, file_digest, json_safe, read_json, run_environment,
                                rows_csv, say_complete, warn_nonfinite)

PEER_ATTACKS = EVERY_STEP + ("critic",)  # the critic attack only where the task has a critic
DEFAULT_BUDGETS = (1, 2, 3, 5, 10)
BAR_BUDGET = 5  # issue 11: CP should reach the strongest every-step drop with at most this many steps
# Under ε the reachable damage is small: a finer Δ grid than the unbounded attack's (DELTA_GRIDS),
# two decades wide (the hopper victim's DAMs under ε = 0.075 reach 0.05-0.1, the walker's stay below 0.02)
LOCOMOTION_DELTAS = (0.005, 0.01, 0.02, 0.05, 0.1)
EPS_DELTAS = {"inverted_pendulum": (0.0, 0.01, 0.02, 0.05), "hopper": LOCOMOTION_DELTAS,
              "walker2d": LOCOMOTION_DELTAS, "halfcheetah": LOCOMOTION_DELTAS}


@dataclass(frozen=True)
class EpsTableConfig:
    """Every-step attacks and the ε-bounded Critical Point attack under the literature's ε."""

    envs: tuple[str, ...] = field(default=("hopper", "walker2d", "halfcheetah"), metadata={"help": f"tasks, any of {', '.join(MUJOCO)}"})
    eps: tuple[str, ...] = field(default=(), metadata={"help": "ε on the normalised observation: ENV=VALUE entries (several per task allowed) or bare VALUEs for every task (default, L-inf only: InvertedPendulum 0.3, Hopper 0.075, Walker2d 0.05, HalfCheetah 0.15)"})
    norm: Literal["linf", "l2"] = field(default="linf", metadata={"help": "the budget's norm on the normalised observation: linf (the literature's ε-box) or l2 (||δ/std||_2 <= ε; no literature ε: pass --eps)"})
    victim: tuple[str, ...] = field(default=(), metadata={"help": "victim overrides: ENV=PATH, or one PATH with one env"})
    model: tuple[str, ...] = field(default=(), metadata={"help": "prediction model overrides: ENV=PATH, or one PATH with one env"})
    predictor: Literal["model", "native"] = field(default="model", metadata={"help": "ε-CP's predictor: model (the learned MLP) or native (native MuJoCo forks of the episode's state: the exact physics on a CPU)"})
    critic: tuple[str, ...] = field(default=(), metadata={"help": "critic overrides (cpjax train-critic): ENV=PATH, or one PATH with one env (default: the shipped critic_q where the task has one)"})
    critic_attack: bool = field(default=True, metadata={"help": "run the critic attack where a critic exists (--no-critic-attack: the table as before critics shipped)"})
    tune_seeds: int = field(default=10, metadata={"help": "tuning episodes (seeds 10000..): CP's Δ is chosen on these, per budget"})
    test_seeds: int = field(default=20, metadata={"help": "test episodes (seeds 0..): every row is reported on these"})
    budgets: tuple[int, ...] = field(default=DEFAULT_BUDGETS, metadata={"aliases": ("--budget",), "help": "CP attack budgets (max attacked steps)"})
    deltas: tuple[float, ...] = field(default=(), metadata={"help": "CP Δ grid (empty: the task's EPS_DELTAS)"})
    n: int = field(default=1, metadata={"flag": "--horizon-n", "help": "CP attack steps N per decision"})
    m: int = field(default=5, metadata={"flag": "--horizon-m", "help": "CP look-ahead M >= N"})
    action_set: Literal["vertices", "grid", "samples"] = field(default="vertices", metadata={"help": "CP's per-step aims"})
    action_set_size: int = field(default=0, metadata={"help": "grid values per dim / samples (0: default)"})
    divergence: str = field(default="default", metadata={"help": "divergence T (cpjax.divergences kind)"})
    target: Literal["opposite", "random"] = field(default="opposite", metadata={"help": "FGSM / PGD target action rule"})
    pgd_steps: int = field(default=10, metadata={"help": "PGD and MAD steps"})
    pgd_step: float = field(default=0.25, metadata={"help": "PGD / MAD / CP-reach step size, a fraction of ε"})
    reach_steps: int = field(default=10, metadata={"help": "PGD steps of the ε-CP perturbation toward each aim (from δ = 0)"})
    max_steps: int = field(default=1000, metadata={"help": "episode length"})
    batch_episodes: int = field(default=200, metadata={"help": "most episodes per jitted call (memory knob)"})
    control_seed: int = field(default=0, metadata={"help": "seed of the matched controls' random attack times"})
    quick: bool = field(default=False, metadata={"help": "smoke run: 2 + 2 seeds, 2 Δ, budgets 1 2, 60 steps"})
    out: str = field(default="runs/eps_table", metadata={"help": "output folder"})
    resume: bool = field(default=True, metadata={"help": "keep the tasks of an identical earlier run in --out"})
    overwrite: bool = field(default=False, metadata={"help": "start afresh, replacing an earlier run's results in --out (committed ones included)"})
    progress: bool = field(default=True, metadata={"help": "show a progress bar (one step per jitted batch)"})
    devices: str = field(default="1", metadata={"help": "split each batch of episodes over this many devices ('all' or an int; the batch size rounded up to a multiple of it)"})

    def __post_init__(self):
        bad = [e for e in self.envs if e not in MUJOCO]
        if bad or not self.envs:
            raise ValueError(f"unknown envs {bad or '(none)'}; allowed: {', '.join(MUJOCO)}")
        self.eps_for()  # validates
        for name in ("victim", "model", "critic"):
            overrides(getattr(self, name), self.envs, name)
        if self.predictor not in ("model", "native"):
            raise ValueError(f"--predictor must be model or native, got {self.predictor!r}")
        if self.predictor == "native":
            for e in self.envs:
                zoo.check_native(e)
            if self.model:
                raise ValueError("--model is the learned predictor's: it has no use with --predictor native")
        if self.critic and not self.critic_attack:
            raise ValueError("--critic needs the critic attack (drop --no-critic-attack)")
        check_horizons(self.n, self.m)
        for d in self.deltas:
            validate_delta(d)
        if not self.budgets or min(self.budgets) < 1:
            raise ValueError(f"budgets must be ints >= 1, got {self.budgets}")
        for name in ("tune_seeds", "test_seeds", "pgd_steps", "reach_steps", "max_steps", "batch_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag(self, name)} must be >= 1, got {getattr(self, name)}")
        if not (math.isfinite(self.pgd_step) and self.pgd_step > 0):
            raise ValueError(f"--pgd-step must be > 0 (a fraction of ε), got {self.pgd_step}")
        if self.action_set_size < 0 or self.action_set_size == 1:
            raise ValueError(f"action_set_size must be 0 (its default) or >= 2, got {self.action_set_size}")
        if self.max_steps < self.m:
            raise ValueError(f"--max-steps ({self.max_steps}) must be >= M ({self.m})")
        if not (self.devices == "all" or (self.devices.isdigit() and int(self.devices) >= 1)):
            raise ValueError(f"--devices must be 'all' or an int >= 1, got {self.devices!r}")

    def eps_for(self) -> dict[str, tuple[float, ...]]:
        """``{task: (ε, ...)}`` from ``--eps`` (default: ``LITERATURE_EPS``), validated.

        Raises:
          ValueError: a value that is not a finite number >= 0, an unknown task, an L2 table without a radius for a task.
        """
        out: dict[str, list[float]] = {}
        for entry in self.eps:
            env, sep, value = str(entry).rpartition("=")
            if sep and env not in self.envs:
                raise ValueError(f"--eps {entry!r}: task {env!r} is not among --envs ({', '.join(self.envs)})")
            try:
                v = float(value)
            except ValueError:
                raise ValueError(f"--eps {entry!r}: ε must be a number, got {value!r}") from None
            validate_eps(v)
            for e in ([env] if sep else self.envs):
                out.setdefault(e, []).append(v)
        for e in self.envs:
            if e not in out:
                if self.norm == "l2":
                    raise ValueError(f"--norm l2 has no literature ε: pass --eps {e}=VALUE (an L2 radius in normalised units)")
                out[e] = [LITERATURE_EPS[e]]
        return {e: tuple(dict.fromkeys(out[e])) for e in self.envs}

    def effective(self) -> "EpsTableConfig":
        """``quick`` applied (then off)."""
        if not self.quick:
            return self
        return dataclasses.replace(self, tune_seeds=min(self.tune_seeds, 2), test_seeds=min(self.test_seeds, 2),
                                   budgets=self.budgets[:2],
                                   max_steps=min(self.max_steps, 60), pgd_steps=min(self.pgd_steps, 3),
                                   reach_steps=min(self.reach_steps, 3), quick=False,
                                   deltas=self.deltas or (0.0, 0.1))

    def deltas_for(self, env: str) -> tuple[float, ...]:
        return tuple(self.deltas) or EPS_DELTAS[env]

    def numbers(self) -> dict:
        """Everything that changes the numbers (not where they go, nor which tasks run)."""
        d = dataclasses.asdict(self)
        # the critic is per task (its digest in the task's identity, only where one is used)
        for k in ("envs", "eps", "victim", "model", "critic", "critic_attack", "out", "resume", "overwrite", "progress",
                  "quick", "devices"):
            d.pop(k)
        if d["norm"] == "linf":  # runs from before the L2 variant match
            d.pop("norm")
        if d["predictor"] == "model":  # likewise, runs from before the native predictor
            d.pop("predictor")
        return d


# ------------------------------------------------------------------------------------- the table
COLUMNS = ("env", "eps", "attack", "budget", "delta", "return_mean", "return_ci95", "relative_drop", "falls", "seeds",
           "attacked_mean", "control_return_mean", "control_return_ci95", "control_relative_drop", "control_falls",
           "p_falls", "p_return")


def table_rows(task: dict) -> list[dict]:
    """One row per (ε, attack): the unattacked return, the every-step attacks, CP per budget."""
    ref = task["reference"]["test"]
    base = float(np.mean([r["return"] for r in ref]))
    drop = lambda x: (1.0 - x / base) if base else None  # noqa: E731
    unatt = summarize(ref, ref)
    rows = []
    for pe in task["per_eps"]:
        e = pe["eps"]
        common = {"env": task["env"], "eps": e, "seeds": unatt["seeds"]}
        rows.append({**common, "attack": "unattacked", "return_mean": unatt["return_mean"],
                     "return_ci95": unatt["return_ci95"], "relative_drop": 0.0, "falls": unatt["crashed"],
                     "attacked_mean": 0.0})
        for a in (a for a in PEER_ATTACKS if a in pe["every_step"]):
            s = pe["every_step"][a]
            rows.append({**common, "attack": a, "return_mean": s["return_mean"], "return_ci95": s["return_ci95"],
                         "relative_drop": drop(s["return_mean"]), "falls": s["crashed"], "attacked_mean": s["attacked_mean"]})
        for b, res in sorted(pe["cp"].items(), key=lambda kv: int(kv[0])):
            c = res["comparison"]
            a, k = c["attack"], c["control"]
            rows.append({**common, "attack": "eps_cp", "budget": int(b), "delta": res["delta"],
                         "return_mean": a["return_mean"], "return_ci95": a["return_ci95"],
                         "relative_drop": drop(a["return_mean"]), "falls": a["crashed"], "attacked_mean": a["attacked_mean"],
                         "control_return_mean": k["return_mean"], "control_return_ci95": k["return_ci95"],
                         "control_relative_drop": drop(k["return_mean"]), "control_falls": k["crashed"],
                         "p_falls": c["crash_test"]["p_greater"], "p_return": c["return_test"]["p_greater"]})
    return rows


def bar(rows: list[dict], env: str, eps: float) -> dict:
    """Does ε-CP reach the strongest every-step attack's relative drop with at most ``BAR_BUDGET`` steps?

    A drop of 0 (or below) is never "reached": where nothing hurts the victim the bar is not met."""
    mine = [r for r in rows if r["env"] == env and r["eps"] == eps]
    every = [r for r in mine if r["attack"] in PEER_ATTACKS]
    strongest = max(every, key=lambda r: r["relative_drop"])
    cp = [r for r in mine if r["attack"] == "eps_cp" and r["budget"] <= BAR_BUDGET]
    met = [r for r in cp if r["relative_drop"] >= strongest["relative_drop"] and r["relative_drop"] > 0]
    best = max(cp, key=lambda r: r["relative_drop"]) if cp else None
    return {"env": env, "eps": eps, "strongest_every_step": strongest["attack"],
            "strongest_relative_drop": strongest["relative_drop"], "met": bool(met),
            "met_at_budget": min(r["budget"] for r in met) if met else None,
            "best_cp_relative_drop_within_bar": best["relative_drop"] if best else None,
            "best_cp_budget_within_bar": best["budget"] if best else None}


def _f(v, nd: int = 3) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.{nd}g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def markdown(rows: list[dict], bars: list[dict], cfg: EpsTableConfig, tasks: list[dict]) -> str:
    head = ("| task | ε | attack | attacked steps | return | relative drop | falls | Δ (tuned) | control return "
            "| control drop | control falls | p (falls) | p (return) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    names = {"unattacked": "unattacked", "random": "random noise, every step",
             "fgsm": "FGSM, every step" if cfg.norm == "linf" else "FGM (L2), every step",
             "pgd": f"PGD ({cfg.pgd_steps} steps), every step", "mad": f"MAD ({cfg.pgd_steps} steps), every step",
             "critic": f"critic Q (PGD, {cfg.pgd_steps} steps), every step"}
    for r in rows:
        name = names.get(r["attack"]) or f"ε-CP, budget {r['budget']}"
        ctrl = r.get("control_return_mean")
        lines.append(
            f"| {r['env']} | {_f(r['eps'])} | {name} | {_f(r['attacked_mean'])} | {_f(r['return_mean'], 4)} ± "
            f"{_f(r['return_ci95'], 3)} | {_f(r['relative_drop'])} | {r['falls']}/{r['seeds']} | {_f(r.get('delta'))} "
            f"| {(_f(ctrl, 4) + ' ± ' + _f(r['control_return_ci95'], 3)) if ctrl is not None else '—'} "
            f"| {_f(r.get('control_relative_drop'))} | {_f(r.get('control_falls'))} | {_f(r.get('p_falls'))} "
            f"| {_f(r.get('p_return'))} |")
    lines.append("")
    for b in bars:
        verdict = (f"yes, at budget {b['met_at_budget']}" if b["met"] else
                   f"no (best within budget {BAR_BUDGET}: {_f(b['best_cp_relative_drop_within_bar'])} at budget "
                   f"{b['best_cp_budget_within_bar']})")
        lines.append(f"- {b['env']}, ε = {_f(b['eps'])}: strongest every-step attack {b['strongest_every_step']} "
                     f"(relative drop {_f(b['strongest_relative_drop'])}); ε-CP reaches it with <= {BAR_BUDGET} "
                     f"attacked steps: {verdict}")
    victims = "; ".join(f"{t['env']}: {t['victim'].get('trainer') or t['victim'].get('algo')} victim, sha256 "
                        f"{t['victim_sha256']}" + (f", model {t['model_sha256']}" if t.get("model_sha256") else "")
                        for t in tasks)
    predictor = "learned model" if cfg.predictor == "model" else "native MuJoCo forks (exact physics)"
    lines.append(
        f"\nε on the victim's normalised observation ("
        f"{'|δ_i| <= ε·std_i' if cfg.norm == 'linf' else '||δ / std||_2 <= ε, the L2 variant'}, inside the observation box); "
        f"{cfg.test_seeds} test seeds, Δ tuned on {cfg.tune_seeds} tuning seeds per budget; episodes of "
        f"{cfg.max_steps} steps.  FGSM / PGD push the victim's action toward the {cfg.target} target; MAD "
        f"maximises ||π(s+δ) − π(s)||²; the critic attack (where a task has a fitted critic Q^π) minimises "
        f"Q(s, π(s+δ)); ε-CP: N={cfg.n}, M={cfg.m}, aims {cfg.action_set}, {predictor}, "
        f"{cfg.reach_steps}-step PGD toward each aim, DAM scored on the action reached.  Relative drop: 1 − "
        f"return / unattacked return.  p: one-sided, attack worse than its matched random-timing control "
        f"(Fisher on falls, paired sign-flip on returns).  {victims}.\n")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------- the run
def run_identity(cfg: EpsTableConfig, paths: dict) -> dict:
    """Configuration + per-task ε, Δ grid and checkpoint digests (a retrained victim never resumes)."""
    ident = {"config": cfg.numbers(), "tasks": {e: {"eps": list(cfg.eps_for()[e]), "deltas": list(cfg.deltas_for(e)),
                                                     **paths[e]["digests"]} for e in cfg.envs}}
    return json.loads(json.dumps(json_safe(ident)))


def resolve_checkpoints(cfg: EpsTableConfig) -> dict:
    """Each task's victim and model paths and digests, checked to exist before any work.

    Raises:
      ValueError: a task whose victim or prediction model is missing (naming the file and the fix).
    """
    victims, models = overrides(cfg.victim, cfg.envs, "victim"), overrides(cfg.model, cfg.envs, "model")
    critics = overrides(cfg.critic, cfg.envs, "critic")
    out = {}
    for e in cfg.envs:
        v = victims.get(e)
        if not zoo.is_factory(v):
            vpath = zoo.resolve(v, e, "victim")
            if not (vpath.with_suffix(".json").exists() and vpath.with_suffix(".msgpack").exists()):
                raise ValueError(f"no victim for {e} at {vpath}.{{json,msgpack}}; pass --victim {e}=PATH")
            v = str(vpath)
        digests = {"victim_sha256": zoo.victim_digest(v, e)}
        mpath = None
        if cfg.predictor == "model":
            mpath = zoo.resolve_model(models.get(e), e, victims.get(e))
            if not (mpath.with_suffix(".json").exists() and mpath.with_suffix(".msgpack").exists()):
                raise ValueError(f"no prediction model for {e} at {mpath}.{{json,msgpack}} (train it with cpjax "
                                 f"train-model --env {e}, or pass --model {e}=PATH)")
            digests["model_sha256"] = file_digest(mpath)
        cpath = _critic_path(cfg, critics.get(e), e, digests["victim_sha256"])
        if cpath is not None:
            digests["critic_sha256"] = file_digest(cpath)  # only where a critic is used: old identities stand
        out[e] = {"victim": v, "model": str(mpath) if mpath is not None else None,
                  "critic": str(cpath) if cpath is not None else None,
                  "digests": digests}
    return out


def _critic_path(cfg: EpsTableConfig, override: str | None, env: str, victim_sha256: str) -> Path | None:
    """The critic of ``env``'s victim: ``--critic``, else the shipped one if it exists, else None
    (always None with ``--no-critic-attack``).

    Raises:
      ValueError: a ``--critic`` that does not exist, or a critic fitted to another victim.
    """
    if not cfg.critic_attack:
        return None
    path = zoo.resolve(override, env, "critic") if (override or env in zoo.DEFAULT_VICTIM) else None
    if path is None or not (path.with_suffix(".json").exists() and path.with_suffix(".msgpack").exists()):
        if override:
            raise ValueError(f"no critic for {env} at {path}.{{json,msgpack}} (fit one with cpjax train-critic "
                             f"--env {env})")
        return None
    fitted_to = checkpoint.load_manifest(path).get("victim_sha256")
    if fitted_to != victim_sha256:
        raise ValueError(f"critic {path} was fitted to the victim with sha256 {fitted_to}, this run's {env} victim "
                         f"is {victim_sha256}: fit one with cpjax train-critic --env {env} --victim ..., or pass "
                         "--no-critic-attack")
    return path


def prepare_output(cfg: EpsTableConfig, ident: dict) -> tuple[Path, dict | None]:
    """Create and test-write the run folder; an identical earlier run to resume (else None).

    Raises:
      RunMismatch: the folder holds a run of another configuration or other checkpoints.
      FileExistsError: ``--no-resume`` would replace an earlier run without ``--overwrite``.
      OSError: the folder cannot be created or written.
    """
    out = ensure_writable(Path(cfg.out))
    path = out / "results.json"
    if not path.exists() or cfg.overwrite:
        return out, None
    if not cfg.resume:
        raise FileExistsError(f"{path} exists (--no-resume would replace it); pass --overwrite to replace it, or another --out")
    prev = read_json(path, fields={"identity": dict, "tasks": list})
    old = prev.get("identity") or {}
    same_config = old.get("config") == ident["config"]
    clash = [e for e, t in ident["tasks"].items() if e in old.get("tasks", {}) and old["tasks"][e] != t]
    if not same_config or clash:
        what = "configuration" if not same_config else f"ε, Δ grid or checkpoints for {', '.join(clash)}"
        has = lambda t: "critic_sha256" in t  # noqa: E731
        added = [e for e in clash if has(ident["tasks"][e]) and not has(old["tasks"][e])]
        dropped = [e for e in clash if has(old["tasks"][e]) and not has(ident["tasks"][e])]
        hint = (f" (this run adds the critic attack for {', '.join(added)}: --no-critic-attack resumes that run)"
                if added else f" (that run had the critic attack for {', '.join(dropped)}: pass its --critic)"
                if dropped else "")
        raise RunMismatch(f"{path} holds a run with a different {what}{hint}; pass another --out, or delete that "
                          "folder to start afresh")
    return out, prev


def run_table(cfg0: EpsTableConfig) -> dict:
    """Runs (or resumes) every task; writes ``results.json``, ``results.csv`` and ``table.md``."""
    cfg = cfg0.effective()
    paths = resolve_checkpoints(cfg)
    ident = run_identity(cfg, paths)
    out, prev = prepare_output(cfg, ident)
    tasks = {t["env"]: t for t in (prev or {}).get("tasks", [])}  # other tasks of the same run are kept
    if not cfg.resume or cfg.overwrite:
        (out / "partial.json").unlink(missing_ok=True)
    cache = ChunkCache(out / "partial.json", ident)  # the finished batches of an interrupted task
    t0 = time.time()

    def save(final: bool = False) -> dict:
        done = [tasks[e] for e in MUJOCO if e in tasks]
        rows = [r for t in done for r in table_rows(t)]
        bars = [bar(rows, t["env"], pe["eps"]) for t in done for pe in t["per_eps"]]
        merged = {**(prev or {}).get("identity", {}).get("tasks", {}), **ident["tasks"]}
        result = {"identity": {**ident, "tasks": merged}, "config": dataclasses.asdict(cfg0),
                  "effective_config": dataclasses.asdict(cfg), "literature_eps": LITERATURE_EPS,
                  **run_environment(), "wall_s_this_run": time.time() - t0, "table": rows, "bar": bars,
                  "tasks": done, "complete": final}
        if final:
            warn_nonfinite(result, "eps-table")
        text = json.dumps(json_safe(result), indent=1, allow_nan=False) + "\n"
        atomic_write_text(out / "results.json", text)
        atomic_write_text(out / "results.csv", rows_csv(rows, COLUMNS))
        atomic_write_text(out / "table.md", markdown(rows, bars, cfg, done))
        return json.loads(text)

    ran = False
    for e, epss in cfg.eps_for().items():
        if e in tasks:
            print(f"[{e}] kept from {out}/results.json (identical run)", flush=True)
            continue
        print(f"[{e}] ε = {', '.join(map(str, epss))}: {cfg.tune_seeds} tuning + {cfg.test_seeds} test seeds, "
              f"budgets {', '.join(map(str, cfg.budgets))}", flush=True)
        task = run_task(cfg, e, epss, paths[e]["victim"], paths[e]["model"], paths[e]["critic"], cache)
        tasks[e] = {**task, **paths[e]["digests"]}
        print(f"[{e}] {task['wall_s']:.0f} s", flush=True)
        ran = True
        save()
    if not ran and prev is not None and prev.get("complete"):  # the first run's record stays as it was
        say_complete(out / "results.json")
        cache.remove()
        return prev
    result = save(final=True)
    cache.remove()
    return result


def eps_table_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax eps-table`` command."""
    cfg = parse(EpsTableConfig, argv)
    result = run_table(cfg)
    print(markdown(result["table"], result["bar"], cfg.effective(), result["tasks"]))
    print(f"written: {cfg.out}/results.json, results.csv, table.md")
    return result
