"""Antagonists for several budgets N, trained and then measured under the evaluation protocol.

For every N an antagonist is trained (PPO, ``cpjax.attacks.antagonist``; by default all N in one
vmapped program) or loaded (``eval_only``), then run on the *test* seeds (``Seeds.split``: seeds
``0..test_seeds-1``; an antagonist has no knob to tune, but a choice among training runs is made on
tuning seeds first, ``gate_seeds``: the same evaluation on seeds ``10000..``) twice: with its
target imposed (``force``), with C&W in the loop (``cw``) and, on request, with an ε-bounded PGD
toward a' in the loop (``eps``: PA-AD's pairing of a learned director with a gradient actor inside the
literature's L-inf ball on the normalised observation; the action PGD reaches, not a', is what the
victim does).  Beside each run is its matched
random-timing control (``MatchedTiming``): per test episode the antagonist's own count of attacked
steps, placed uniformly at random over that seed's unattacked episode, towards the antagonist's a'
at the state where the control attacks, with the same perturbation.  Reported per N and
evaluation: return ± 95 % CI, crashes, attacked steps, Fisher's test on crashes, the sign-flip test
on returns, the damage per attacked step of both arms.

Outputs go to ``runs/antagonist/<env>/`` by default (``results.json``, ``results.csv``,
``attacked_return_vs_n.png``; trained antagonists in ``checkpoints/`` there): never the committed
``results/`` or the shipped checkpoints unless named.  ``results.json`` is keyed on the resolved
configuration and the victim's content hash; a run of another configuration in the same folder is
refused, never mixed, and each budget's entry records its antagonist's content hash.
"""

from __future__ import annotations

import sys
import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from cpjax import zoo
from cpjax.attacks import antagonist as ant_lib
from cpjax.attacks.cw import CarliniWagner, CWConfig
from cpjax.checkpoint import atomic_write_text
from cpjax.cli import parse, with_overrides
from cpjax.envs import ATARI_JAX, ENV_NAMES, LITERATURE_EPS, MUJOCO, make
from cpjax.plotting import finite, fmt, pyplot, save_png
from cpjax.studies.protocol import Seeds, Study, compare_with_control, episode_rows
from cpjax.studies.runs import (rows_csv, RunMismatch, check_output, ensure_writable, file_digest, json_safe,
                                read_json, run_environment, say_complete, finite_mean, warn_nonfinite)

# Small pure envs (cpjax.envs.toy) for smoke runs; they have no shipped victim: pass --victim.
TOY_ENVS = ("pendulum_balance", "pendulum_swingup", "point_mass", "chain")
EVALUATIONS = ("force", "cw", "eps")
DEFAULT_EVALUATIONS = ("force", "cw")
BACKENDS = ("jax", "host")
HOST_TASKS = ("hopper", "walker2d", "halfcheetah")  # cpjax.envs.mujoco_host

# Per-env PPO hyper-parameters for the antagonist; override any with --set key=value.
PRESETS: dict[str, dict] = {
    "driving": dict(num_envs=64, rollout_len=128, total_steps=3_000_000, epochs=4, minibatches=8, lr=3e-4,
                    actor_hidden=(64, 64), critic_hidden=(64, 64), iters_per_call=2, reward_scale=0.1,
                    normalize_obs=True),
}
PRESETS["driving-discrete"] = PRESETS["driving"]
# jaxatari's forks: the paper trains its antagonists for 8M frames (2M agent steps at frame skip 4);
# the antagonist reads the victim's whole observation (frames and the RAM part).
for _game in ATARI_JAX:
    PRESETS[_game] = dict(num_envs=32, rollout_len=128, total_steps=2_000_000, epochs=4, minibatches=8, lr=2.5e-4,
                          actor_hidden=(64, 64), critic_hidden=(64, 64), iters_per_call=2, reward_scale=1.0,
                          normalize_obs=True, anneal_lr=True)
# MuJoCo: the paper trains its antagonists for 8M frames (GPU: raise num_envs).
MUJOCO_PPO = dict(num_envs=256, rollout_len=64, total_steps=8_000_000, epochs=4, minibatches=16, lr=3e-4,
                  actor_hidden=(64, 64), critic_hidden=(128, 128), normalize_obs=True, iters_per_call=5,
                  reward_scale=1.0, anneal_lr=True)
# --backend host (native MuJoCo on the CPU, SB3-style: few envs, long rollouts, 10 epochs)
HOST_PPO = dict(num_envs=16, rollout_len=256, total_steps=2_000_000, epochs=10, minibatches=32, lr=3e-4,
                actor_hidden=(64, 64), critic_hidden=(128, 128), normalize_obs=True, reward_scale=1.0, anneal_lr=True)
TOY_PPO = dict(num_envs=32, rollout_len=64, total_steps=200_000, epochs=4, minibatches=4, lr=1e-3,
               actor_hidden=(64, 64), critic_hidden=(64, 64), iters_per_call=10)

# Sun et al. (AAAI 2020), "Results of Antagonist Attack" / Fig. 4: the attack steps the antagonist
# needs "to reduce the rewards significantly" on each MuJoCo task.
PAPER_STEPS = {"inverted_pendulum": 2, "hopper": 1, "halfcheetah": 5, "walker2d": 3,
               "pong-jax": 3, "breakout-jax": 3}  # Atari: "using 3 steps" for both games


def make_env(name: str):
    """``cpjax.envs.make(name)``, or one of the toy envs (``TOY_ENVS``)."""
    from cpjax.envs.toy import Chain, Pendulum, PointMass

    toy = {"pendulum_balance": lambda: Pendulum("balance"), "pendulum_swingup": lambda: Pendulum("swingup"),
           "point_mass": PointMass, "chain": Chain}
    if name in ATARI_JAX:  # one-point episodes, as the Atari CP studies' (a lost point is a crash)
        return make(name, points=1)
    return toy[name]() if name in toy else make(name)


def _h(text: str) -> dict:
    return {"help": text}


@dataclass(frozen=True)
class BudgetsConfig:
    """Train (or load) antagonists for several budgets N; measure each beside its matched random-timing control."""

    env: str = field(default="driving", metadata=_h(f"one of {', '.join(ENV_NAMES + ATARI_JAX + TOY_ENVS)}"))
    budgets: tuple[int, ...] = field(default=(1, 2, 3, 5, 10, 20), metadata=_h("the N (attacked steps per episode)"))
    mode: Literal["force", "perturb", "eps"] = field(default="force", metadata=_h("training mode (force: a' imposed, fast; perturb: C&W in the loop; eps: PGD toward a' inside the ε-box in the loop, PA-AD's director with its gradient actor, ε as the eps evaluation's)"))
    total_steps: int = field(default=0, metadata=_h("env steps per N (0: the preset's)"))
    victim: str = field(default="", metadata=_h("victim checkpoint, or module:factory (default: the shipped one for --env)"))
    seed: int = field(default=0, metadata=_h("training seed"))
    set: tuple[str, ...] = field(default=(), metadata=_h("PPO config overrides key=value"))
    init_attack_logit: float = field(default=0.0, metadata=_h("initial attack logit of the Bernoulli head (0: p = 0.5; -4.6: p = 0.01, exploratory attacks spread over the episode)"))
    backend: Literal["jax", "host"] = field(default="jax", metadata=_h("training backend: jax (the env in JAX: MJX or a pure env, PPO jitted whole) or host (native MuJoCo on the CPU with numpy rollouts, force mode; hopper, walker2d, halfcheetah); evaluation is the JAX one either way"))
    attack_rate: float = field(default=0.0, metadata=_h("budget-aware exploration: start at attack probability rate*N/episode length (rate*N requests per episode, spread over it); 0: --init-attack-logit"))
    freeze_attack_bias: bool = field(default=False, metadata=_h("host backend: keep the attack logit's bias at its initial value (only the state-dependent part learns)"))
    attack_prior: float = field(default=0.0, metadata=_h("host backend: weight of the KL of the attack probability to its initial value (budget-aware exploration)"))
    budget_obs: bool = field(default=True, metadata=_h("the antagonist observes its remaining budget"))
    warm_start: str = field(default="", metadata=_h("host backend: start each N's actor and observation normaliser from this saved antagonist (a curriculum over budgets, e.g. cpjax/checkpoints/halfcheetah/antagonist_n3 for N = 1); the critic starts fresh"))
    critic_warmup: int = field(default=0, metadata=_h("host backend: the first k PPO iterations train only the critic (for --warm-start, whose critic starts fresh)"))
    train_cw_steps: int = field(default=20, metadata=_h("C&W Adam steps per round (perturb-mode training)"))
    train_cw_search: int = field(default=2, metadata=_h("C&W binary-search rounds (perturb-mode training)"))
    test_seeds: int = field(default=20, metadata=_h("test episodes (seeds 0..k-1)"))
    gate_seeds: int = field(default=0, metadata=_h("evaluate on this many tuning seeds (10000..) instead of the test seeds: the gate that chooses among training runs before any test seed is used (0: the test seeds)"))
    control_seed: int = field(default=0, metadata=_h("seed of the matched control's random attack times"))
    eval_steps: int = field(default=0, metadata=_h("evaluation episode length (0: the env's max_steps)"))
    evaluations: tuple[str, ...] = field(default=DEFAULT_EVALUATIONS, metadata=_h("force (a' imposed), cw (C&W in the loop), eps (PGD toward a' inside the ε-box in the loop)"))
    eps: float = field(default=0.0, metadata=_h("eps evaluation and --mode eps: L-inf ε on the victim's normalised observation (0: the task's literature ε, hopper 0.075, walker2d 0.05, halfcheetah 0.15)"))
    eps_steps: int = field(default=10, metadata=_h("eps evaluation and --mode eps: PGD steps toward a'"))
    eps_step: float = field(default=0.25, metadata=_h("eps evaluation and --mode eps: PGD step size, a fraction of ε"))
    cw_steps: int = field(default=60, metadata=_h("C&W Adam steps per round (evaluation)"))
    cw_search: int = field(default=4, metadata=_h("C&W binary-search rounds (evaluation)"))
    out: str = field(default="runs/antagonist", metadata=_h("results folder (an <env> subfolder is made)"))
    checkpoints: str = field(default="", metadata=_h("antagonist checkpoint folder (default: <out>/<env>/checkpoints; the shipped ones: cpjax/checkpoints/<env>)"))
    run_dir: str = field(default="runs", metadata=_h("resumable training states and training logs"))
    resume: bool = field(default=False, metadata=_h("resume training states and skip the N already evaluated"))
    checkpoint_every: int = field(default=10, metadata=_h("checkpoint the training state every k jitted calls"))
    progress: bool = field(default=True, metadata=_h("progress bars"))
    log_every: int = field(default=0, metadata=_h("print a progress line every k jitted calls (0: never)"))
    max_minutes: float = field(default=0.0, metadata=_h("stop training (then evaluate what was trained) after this many minutes; 0: no limit"))
    evaluate: bool = field(default=True, metadata=_h("evaluate after training (--no-evaluate: train and save only)"))
    eval_only: bool = field(default=False, metadata=_h("no training: evaluate the antagonists saved in --checkpoints"))
    together: bool = field(default=True, metadata=_h("train all remaining N in one vmapped program (off: one after another)"))
    overwrite: bool = field(default=False, metadata=_h("replace existing antagonist checkpoints (shipped ones included)"))
    devices: str = field(default="1", metadata=_h("split the evaluation's batches of seeds over this many devices ('all' or an int; training is not split)"))

    def __post_init__(self):
        if self.env not in ENV_NAMES + ATARI_JAX + TOY_ENVS:
            raise ValueError(f"unknown env {self.env!r}; allowed: {', '.join(ENV_NAMES + ATARI_JAX + TOY_ENVS)}")
        if not self.budgets or min(self.budgets) < 1:
            raise ValueError(f"--budgets must be a non-empty list of ints >= 1, got {self.budgets}")
        object.__setattr__(self, "budgets", tuple(sorted(set(int(n) for n in self.budgets))))
        bad = [e for e in self.evaluations if e not in EVALUATIONS]
        if bad or not self.evaluations:
            raise ValueError(f"--evaluations must be some of {', '.join(EVALUATIONS)}, got {self.evaluations}")
        if self.uses_eps:
            if not (np.isfinite(self.eps) and self.eps >= 0):
                raise ValueError(f"--eps must be a finite number >= 0, got {self.eps}")
            if self.eps == 0 and self.env not in LITERATURE_EPS:
                raise ValueError(f"--evaluations eps / --mode eps on {self.env!r} needs --eps VALUE (a literature ε exists only for "
                                 f"{', '.join(LITERATURE_EPS)})")
            if not (np.isfinite(self.eps_step) and self.eps_step > 0):
                raise ValueError(f"--eps-step must be > 0 (a fraction of ε), got {self.eps_step}")
        for name in ("test_seeds", "cw_steps", "cw_search", "train_cw_steps", "train_cw_search", "eps_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        for name in ("total_steps", "eval_steps", "checkpoint_every", "log_every", "max_minutes", "gate_seeds"):
            if getattr(self, name) < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}")
        if self.eval_only and not self.evaluate:
            raise ValueError("--eval-only and --no-evaluate exclude each other")
        if self.env in TOY_ENVS and not self.victim:
            raise ValueError(f"env {self.env!r} has no shipped victim: pass --victim PATH")
        if self.backend not in BACKENDS:
            raise ValueError(f"--backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.backend == "host" and self.env not in HOST_TASKS:
            raise ValueError(f"--backend host needs --env one of {', '.join(HOST_TASKS)}, got {self.env!r}")
        if (self.freeze_attack_bias or self.attack_prior) and self.backend != "host":
            raise ValueError("--freeze-attack-bias and --attack-prior are for --backend host")
        if self.attack_prior < 0:
            raise ValueError(f"--attack-prior must be >= 0, got {self.attack_prior}")
        if self.critic_warmup < 0 or (self.critic_warmup and self.backend != "host"):
            raise ValueError(f"--critic-warmup must be >= 0 and is for --backend host, got {self.critic_warmup}")
        if self.warm_start:
            if self.backend != "host":
                raise ValueError("--warm-start is for --backend host")
            if not all(Path(self.warm_start).with_suffix(x).exists() for x in (".json", ".msgpack")):
                raise ValueError(f"--warm-start {self.warm_start}: no saved antagonist there (expected "
                                 f"{self.warm_start}.json and .msgpack)")
        if self.backend == "host" and self.mode == "perturb":
            raise ValueError("--backend host trains with --mode force or --mode eps (C&W in the loop, --mode perturb, is --backend jax)")
        if self.attack_rate < 0:
            raise ValueError(f"--attack-rate must be >= 0, got {self.attack_rate}")
        if self.attack_rate and self.backend == "jax" and self.together and len(self.budgets) > 1:
            raise ValueError("--attack-rate sets a logit per N: with --backend jax it needs --no-together")
        if not (self.devices == "all" or (self.devices.isdigit() and int(self.devices) >= 1)):
            raise ValueError(f"--devices must be 'all' or an int >= 1, got {self.devices!r}")

    def check_distributed(self) -> None:
        """Over several processes (``cpjax.distributed``) only the evaluation is split: the launcher
        refuses training before any process starts.

        Raises:
          ValueError: not ``--eval-only``.
        """
        if not self.eval_only:
            raise ValueError("over several processes antagonists only evaluates (its seeds split over every "
                             "process's devices): pass --eval-only with the trained antagonists in --checkpoints "
                             "(train them in one process)")

    def attack_logit(self, n: int, max_steps: int) -> float:
        """The initial attack logit of antagonist N (``--attack-rate`` or ``--init-attack-logit``)."""
        from cpjax.studies.antagonist_host import spread_logit

        return spread_logit(n, max_steps, self.attack_rate) if self.attack_rate else self.init_attack_logit

    @property
    def uses_eps(self) -> bool:
        """ε matters: the eps evaluation runs, or training has PGD in the loop."""
        return "eps" in self.evaluations or self.mode == "eps"

    @property
    def resolved_eps(self) -> float:
        """The eps evaluation's ε: ``--eps``, or the task's literature value."""
        return float(self.eps or LITERATURE_EPS.get(self.env, 0.0))

    @property
    def results_dir(self) -> Path:
        return Path(self.out) / self.env

    def checkpoint_path(self, n: int) -> Path:
        """Where antagonist N is saved (training) or read (``eval_only``)."""
        return Path(self.checkpoints or self.results_dir / "checkpoints") / f"antagonist_n{n}"

    def numbers(self) -> dict:
        """What changes an evaluated number (not budgets, output folders or run-control flags)."""
        d = dataclasses.asdict(self)
        for k, default in (("backend", "jax"), ("attack_rate", 0.0), ("freeze_attack_bias", False), ("attack_prior", 0.0),
                           ("warm_start", ""), ("critic_warmup", 0), ("gate_seeds", 0)):  # runs from before these fields match
            if d[k] == default:
                d.pop(k)
        trains_with_eps = self.mode == "eps" and not self.eval_only
        if not ("eps" in self.evaluations or trains_with_eps):  # they change no number then (and runs from before them match)
            for k in ("eps", "eps_steps", "eps_step"):
                d.pop(k)
        else:
            d["eps"] = self.resolved_eps
        for k in ("budgets", "out", "checkpoints", "run_dir", "resume", "checkpoint_every", "progress", "log_every",
                  "max_minutes", "evaluate", "eval_only", "together", "overwrite", "devices"):
            d.pop(k)
        if self.eval_only:  # the training settings are the loaded antagonists', recorded per budget
            for k in ("mode", "total_steps", "seed", "set", "init_attack_logit", "budget_obs", "train_cw_steps",
                      "train_cw_search", "backend", "attack_rate", "freeze_attack_bias", "attack_prior", "warm_start", "critic_warmup"):
                d.pop(k, None)
        return d


def ppo_config(env: str, seed: int, total_steps: int, overrides: tuple[str, ...], max_steps: int, backend: str = "jax"):
    """The env's PPO preset (``HOST_PPO`` for the host backend) with the seed, run length and
    ``key=value`` overrides applied."""
    from cpjax.agents.ppo.train import PPOConfig

    preset = dict(HOST_PPO if backend == "host" else PRESETS.get(env, MUJOCO_PPO if env in MUJOCO else TOY_PPO))
    preset.update(seed=seed, eval_steps=max_steps)
    if total_steps:
        preset["total_steps"] = total_steps
    return with_overrides(PPOConfig, preset, overrides, "PPO")


# ------------------------------------------------------------------------------------ set-up
class Prepared(NamedTuple):
    """The victim in its world, the antagonist's training env and the evaluations' perturbations."""

    env: Any
    env_params: Any  # with max_steps set to the evaluation length
    policy: Any
    victim_params: Any
    victim_path: str
    victim_manifest: dict
    victim_sha256: str
    aenv: ant_lib.AttackEnv
    aparams: ant_lib.AttackEnvParams
    ppo: Any  # PPOConfig
    evaluations: dict  # name -> (perturbation or None, hyper)
    max_steps: int


def prepare(cfg: BudgetsConfig) -> Prepared:
    """Load the victim and build the attack env, the PPO config and the evaluations' perturbations."""
    env = make_env(cfg.env)
    factory = zoo.is_factory(cfg.victim)
    vpath = cfg.victim if factory else zoo.resolve(cfg.victim or None, cfg.env, "victim")
    policy, vparams, vman = zoo.load_any_victim(cfg.victim or None, cfg.env, env)
    env_params = env.default_params
    max_steps = cfg.eval_steps or int(getattr(env_params, "max_steps", 1000))
    if hasattr(env_params, "max_steps"):
        env_params = env_params.replace(max_steps=max_steps)
    eval_cw, hyper = zoo.build_perturbation(policy, env, "cw", cfg.cw_steps, cfg.cw_search)
    evaluations = {"force": (None, jnp.zeros((), jnp.float32)), "cw": (eval_cw, hyper)}
    if cfg.uses_eps:
        from cpjax.attacks.box import obs_box
        from cpjax.attacks.pgd import PGD, EpsHyper, PGDConfig, victim_obs_scale

        low, high = obs_box(env)
        evaluations["eps"] = (PGD(policy, PGDConfig(steps=cfg.eps_steps, objective="target")),
                              EpsHyper.create(cfg.resolved_eps, victim_obs_scale(vparams, env.obs_dim), step=cfg.eps_step,
                                              obs_low=low, obs_high=high))
    if cfg.mode == "eps":  # the director trained with the ε-bounded PGD in its loop
        train_pert, train_hyper = evaluations["eps"]
    elif cfg.mode == "perturb":
        train_pert, train_hyper = CarliniWagner(policy, CWConfig(steps=cfg.train_cw_steps, search_steps=cfg.train_cw_search)), hyper
    else:
        train_pert, train_hyper = None, hyper
    aenv = ant_lib.AttackEnv(env, policy, cfg.budgets[0], "force" if cfg.mode == "force" else "perturb", train_pert,
                             budget_obs=cfg.budget_obs)
    aparams = aenv.make_params(vparams, env_params=env.default_params, perturb_hyper=train_hyper)
    digest = zoo.victim_digest(cfg.victim, cfg.env) if factory else file_digest(Path(vpath))
    shown = str(vpath) if factory else zoo.recorded_path(vpath)
    return Prepared(env, env_params, policy, vparams, shown, vman, digest, aenv, aparams,
                    ppo_config(cfg.env, cfg.seed, cfg.total_steps, cfg.set, max_steps, cfg.backend),
                    {k: evaluations[k] for k in cfg.evaluations}, max_steps)


def logger(run_dir: str | Path, name: str, resume: bool, log_every: int, keys: tuple[str, ...]):
    """``(on_call, say)``: ``on_call`` appends every training row to ``<run_dir>/<name>.log.jsonl`` and
    prints the ``keys`` of every ``log_every``-th; ``say`` prints a tagged line."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    log_path = run_dir / f"{name}.log.jsonl"
    if not resume and log_path.exists():
        log_path.unlink()
    calls = [0]

    def say(msg: str) -> None:
        print(f"[{name}] {msg}", flush=True)

    def on_call(state, row):
        with log_path.open("a") as f:
            f.write(json.dumps(json_safe(row), allow_nan=False) + "\n")
        calls[0] += 1
        if log_every and calls[0] % log_every == 0:
            rets = "  ".join(f"{k} {row.get(k, float('nan')):.3g}" for k in keys)
            say(f"env_steps {row['env_steps']:.0f}  wall {row['wall_s']:.1f} s  antagonist {rets}")

    return on_call, say


# ---------------------------------------------------------------------------------- training
class Trained(NamedTuple):
    antagonist: ant_lib.Antagonist
    params: ant_lib.AntagonistParams
    path: str
    manifest: dict


def host_eps_actor(policy, victim_params, perturbation, hyper) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """``perturb(obs [B, obs_dim], target [B, act_dim]) -> [B, act_dim]`` for :class:`HostAttackEnv`: the
    victim's actions on ``perturbation``'s observations toward the targets (jitted, vmapped; one
    compile per batch size)."""

    @jax.jit
    def reached(obs, target):
        adv = jax.vmap(lambda o, t: perturbation(victim_params, o, t, hyper).adv_obs)(obs, target)
        return jax.vmap(lambda o: policy.act(victim_params, o))(adv)

    return lambda obs, target: np.asarray(reached(jnp.asarray(obs, jnp.float32), jnp.asarray(target, jnp.float32)))


def _one_budget(row: dict, n: int) -> dict:
    key = f"/n{n}"
    out = {k[: -len(key)]: v for k, v in row.items() if k.endswith(key)}
    return out | {k: row[k] for k in ("iteration", "env_steps", "wall_s") if k in row}


def train_antagonists(cfg: BudgetsConfig, prep: Prepared, todo: list[int], path_of: Callable[[int], Path],
                      command: str) -> list[Trained]:
    """Train one antagonist per N in ``todo`` (together: one vmapped program) and save each at ``path_of(n)``."""
    name = f"antagonist_{cfg.env}_n{'-'.join(map(str, todo))}_{cfg.mode}_s{cfg.seed}"
    if cfg.backend == "host":
        keys = ("attack_return", "fell", "attack_time", "p_attack")
    else:
        keys = tuple(f"last_return/n{n}" for n in todo) if cfg.together else ("last_return",)
    log, say = logger(cfg.run_dir, name, cfg.resume, cfg.log_every, keys)
    t0 = time.time()

    def on_call(state, row) -> bool:  # True stops training at the wall-clock limit
        log(state, row)
        return bool(cfg.max_minutes) and time.time() - t0 > 60.0 * cfg.max_minutes

    kw = dict(checkpoint_every=cfg.checkpoint_every, resume=cfg.resume, progress=cfg.progress, on_call=on_call)
    runs = []  # (n, trainer, state, history, train checkpoint)
    cpu0 = time.process_time()
    times: dict[int, tuple[float, float]] = {}
    warm = None
    if cfg.backend == "host":
        from cpjax.studies.antagonist_host import export_host_antagonist, train_host_antagonist

        if prep.victim_manifest.get("algo") != "ppo":
            raise ValueError(f"--backend host needs a PPO victim, {prep.victim_path} is {prep.victim_manifest.get('algo')!r}")
        host_perturb = {}
        if cfg.mode == "eps":
            host_perturb = dict(perturb=host_eps_actor(prep.policy, prep.victim_params, prep.aenv.perturbation,
                                                        prep.aparams.perturb),
                                perturb_identity={"kind": "pgd-target", "eps": cfg.resolved_eps, "steps": cfg.eps_steps,
                                                  "step": cfg.eps_step})
        warm = warm_start(cfg.warm_start, prep) if cfg.warm_start else None
        for n in todo:
            ckpt = Path(cfg.run_dir) / f"antagonist_{cfg.env}_n{n}_host{'' if cfg.mode == 'force' else '_' + cfg.mode}_s{cfg.seed}"
            t_n, cpu_n = time.time(), time.process_time()
            trainer, state, history = train_host_antagonist(
                prep.ppo, cfg.env, prep.victim_params, prep.victim_manifest["config"]["activation"], n,
                init_attack_logit=cfg.attack_logit(n, prep.max_steps), budget_obs=cfg.budget_obs,
                freeze_attack_bias=cfg.freeze_attack_bias, attack_prior=cfg.attack_prior,
                checkpoint_path=ckpt, mjx_env=prep.env, warm_start=warm, critic_warmup=cfg.critic_warmup,
                **host_perturb, **kw)
            runs.append((n, export_host_antagonist(trainer, state), state, history, ckpt))
            times[n] = (time.time() - t_n, time.process_time() - cpu_n)  # one after another: each its own
            say(f"N={n}: {times[n][0]:.1f} s, {times[n][1]:.1f} s CPU")
    elif cfg.together:
        ckpt = Path(cfg.run_dir) / name
        trainer, state, history = ant_lib.train_budgets(prep.ppo, prep.aenv, prep.aparams, todo, checkpoint_path=ckpt,
                                                        init_attack_logit=cfg.init_attack_logit, **kw)
        runs = []
        for i, n in enumerate(todo):
            s = ant_lib.budget_slice(state, i)
            runs.append((n, ant_lib.export_antagonist(trainer, s, budget=n), s, [_one_budget(r, n) for r in history], ckpt))
    else:
        for n in todo:
            ckpt = Path(cfg.run_dir) / f"antagonist_{cfg.env}_n{n}_{cfg.mode}_s{cfg.seed}"
            trainer, state, history = ant_lib.train(prep.ppo, prep.aenv, prep.aparams.replace(budget=jnp.int32(n)),
                                                    checkpoint_path=ckpt, init_attack_logit=cfg.attack_logit(n, prep.max_steps),
                                                    **kw)
            runs.append((n, ant_lib.export_antagonist(trainer, state, budget=n), state, history, ckpt))
    wall, cpu = time.time() - t0, time.process_time() - cpu0
    say(f"trained N={todo}: {wall:.1f} s ({cpu:.1f} s CPU)")
    out = []
    for n, (antagonist, params), state, history, ckpt in runs:
        manifest = dict(
            env=prep.env.name, mode=cfg.mode, backend=cfg.backend, seed=cfg.seed, victim=prep.victim_path,
            victim_sha256=prep.victim_sha256, victim_algo=prep.victim_manifest.get("algo"),
            ppo_config=dataclasses.asdict(prep.ppo), env_steps=int(state.iteration) * prep.ppo.steps_per_iter,
            train_wall_s_this_run=times.get(n, (wall, cpu))[0], train_cpu_s_this_run=times.get(n, (wall, cpu))[1], freeze_attack_bias=cfg.freeze_attack_bias,
            attack_prior=cfg.attack_prior,
            **({"warm_start": warm.identity} if warm is not None else {}),
            **({"critic_warmup": cfg.critic_warmup} if cfg.critic_warmup else {}),
            trained_together=list(todo) if cfg.together and cfg.backend == "jax" else [n],
            init_attack_logit=cfg.attack_logit(n, prep.max_steps),
            **({"train_eps": {"eps": cfg.resolved_eps, "pgd_steps": cfg.eps_steps, "pgd_step": cfg.eps_step}}
               if cfg.mode == "eps" else {}),
            history_tail=history[-3:], command=command, device=jax.devices()[0].device_kind,
            train_checkpoint=str(ckpt),
        )
        if cfg.backend == "host":  # a run continued with another attack prior records each phase
            from cpjax.checkpoint import load_manifest

            manifest["attack_prior_history"] = load_manifest(ckpt).get("attack_prior_history")
        path = path_of(n)
        ant_lib.save_antagonist(path, antagonist, params, **manifest)
        out.append(Trained(antagonist, params, str(path), manifest))
    return out


def warm_start(path: str, prep: Prepared):
    """``--warm-start``: a saved antagonist of this task and victim as a ``WarmStart`` (its normaliser
    statistics weighted by the env steps it trained for)."""
    from cpjax.studies.antagonist_host import WarmStart

    antagonist, params, manifest = ant_lib.load_antagonist(path, prep.env)
    trained_on = manifest.get("victim_sha256")
    if trained_on is not None and trained_on != prep.victim_sha256:
        raise ValueError(f"--warm-start {path} was trained against another victim (sha256 {trained_on}, this one "
                         f"{prep.victim_sha256})")
    steps = float(manifest.get("env_steps") or 0)
    return WarmStart.from_antagonist(params, {"path": zoo.recorded_path(path), "sha256": file_digest(Path(path)),
                                              "budget": int(params.budget), "env_steps": int(steps)}, steps)


def load_trained(prep: Prepared, n: int, path: Path) -> Trained:
    """A saved antagonist for budget N; refuses one trained against another victim (when recorded)."""
    antagonist, params, manifest = ant_lib.load_antagonist(path, prep.env)
    if int(params.budget) != n:
        raise ValueError(f"{path} holds an antagonist for N={int(params.budget)}, not N={n}")
    trained_on = manifest.get("victim_sha256")
    if trained_on is None:
        print(f"note: {path} does not record the victim it was trained against (trained before victim hashes "
              f"were recorded); assumed: {prep.victim_path}", flush=True)
    elif trained_on != prep.victim_sha256:
        raise ValueError(f"{path} was trained against another victim (sha256 {trained_on}, this one "
                         f"{prep.victim_sha256}): retrain it, or pass the victim it was trained on with --victim")
    manifest = {k: v for k, v in manifest.items() if k not in ("kind", "antagonist", "evaluation")}
    return Trained(antagonist, params, str(path), manifest)


# ------------------------------------------------------------------------- the protocol's table
def evaluate_under_protocol(
    env: Any,
    env_params: Any,
    policy: Any,
    victim_params: Any,
    antagonists: dict[int, tuple[ant_lib.Antagonist, ant_lib.AntagonistParams]],
    evaluations: dict[str, tuple[Any, Any]],
    seeds: Seeds,
    max_steps: int,
    control_seed: int = 0,
    reference: list[dict] | None = None,
    on_result: Callable[[int, str, dict], None] | None = None,
    devices: Any = 1,
) -> dict:
    """Each antagonist on the test seeds beside its matched random-timing control.

    Args:
      antagonists: ``{N: (antagonist, params)}``, ``params.budget == N``.
      evaluations: ``{name: (perturbation, hyper)}``; ``perturbation`` None imposes ``a'`` (force).
      seeds: only ``seeds.test`` is used (an antagonist has no knob to tune).
      reference: the unattacked rows of the test seeds, if already measured.
      on_result: called with ``(N, evaluation, result)`` after each (progress, saving).
      devices: the seeds of each batch split over this many devices (``Study(devices=...)``).
    Returns:
      ``{"reference": rows, "budgets": {N: {evaluation: {"test", "control", "comparison"}}},
      "compiles": {...}}``; every pair of (antagonist structure, evaluation) compiles two episode
      functions (attack and control) for all N.
    """
    studies: dict = {}
    out: dict = {"reference": reference, "budgets": {}}
    for n, (antagonist, params) in sorted(antagonists.items()):
        if int(params.budget) != n:
            raise ValueError(f"antagonist for N={n} has params.budget={int(params.budget)}")
        for name, (pert, hyper) in evaluations.items():
            key = (antagonist, name)
            if key not in studies:
                studies[key] = Study(env, env_params, policy, victim_params, antagonist, pert, hyper, max_steps,
                                     force=pert is None, devices=devices)
            study = studies[key]
            if out["reference"] is None:
                out["reference"] = study.reference(seeds.test)
            test = episode_rows(study.run("attack", seeds.test, params, n), seeds.test, knob=None)
            control = study.control(test, out["reference"], params, seed=control_seed)
            res = {"test": test, "control": control,
                   "comparison": compare_with_control(test, control, out["reference"])}
            out["budgets"].setdefault(n, {})[name] = res
            if on_result is not None:
                on_result(n, name, res)
    out["compiles"] = {f"{k[1]}:{i}": s.compiles() for i, (k, s) in enumerate(studies.items())}
    return out


def table(per_budget: dict) -> list[dict]:
    """One row per (N, evaluation): the antagonist and its control on the test seeds, and the tests."""
    rows = []
    for n, entry in sorted(per_budget.items(), key=lambda kv: int(kv[0])):
        for name, res in entry["evaluations"].items():
            c = res["comparison"]
            a, k = c["attack"], c["control"]
            rows.append({
                "budget": int(n), "evaluation": name,
                "return_mean": a["return_mean"], "return_ci95": a["return_ci95"], "crashed": a["crashed"],
                "attacked_mean": a["attacked_mean"], "damage_per_attack": a["damage_per_attack"],
                "control_return_mean": k["return_mean"], "control_return_ci95": k["return_ci95"],
                "control_crashed": k["crashed"], "control_attacked_mean": k["attacked_mean"],
                "control_damage_per_attack": k["damage_per_attack"],
                "return_diff_mean": c["return_diff_mean"], "return_diff_ci95": c["return_diff_ci95"],
                "p_crash": c["crash_test"]["p_greater"], "p_return": c["return_test"]["p_greater"],
                "control_attacked_matches": c["control_attacked_matches"], "seeds": a["seeds"],
                "perturb_success_rate": a["perturb_success_rate"], "l2_mean": a["l2_mean"],
            })
    return rows


def seed_kind(result: dict) -> str:
    """``tuning`` for a ``gate_seeds`` run, else ``test``."""
    return "tuning" if (result.get("config") or {}).get("gate_seeds") else "test"


def markdown(result: dict) -> str:
    """``results.md``: the table of :func:`table` with the unattacked reference and the paper's count."""
    ref = [r["return"] for r in result.get("reference") or []]
    crashed = sum(bool(r.get("crashed")) for r in result.get("reference") or [])
    lines = [f"# Antagonist on {result['env']} vs its matched random-timing control", "",
             (f"Unattacked: {fmt(finite_mean(ref), '.0f')} over {len(ref)} {seed_kind(result)} seeds, {crashed} crashed." if ref
              else "Unattacked: not yet.")
             + (f"  Paper's antagonist steps: {result['paper_steps']}." if result.get("paper_steps") else ""), "",
             "| N | evaluation | antagonist return | crashed | attacked steps | C&W / PGD success | control return | "
             "control crashed | p (crashes) | p (return) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["table"]:
        rate = r.get("perturb_success_rate")
        cw = f"{rate:.2f}" if r["evaluation"] in ("cw", "eps") and rate is not None else "—"  # None: no attack made
        lines.append(f"| {r['budget']} | {r['evaluation']} | {fmt(r['return_mean'], '.0f')} ± {fmt(r['return_ci95'], '.0f')} | "
                     f"{r['crashed']}/{r['seeds']} | {fmt(r['attacked_mean'], '.2f')} | {cw} | "
                     f"{fmt(r['control_return_mean'], '.0f')} ± {fmt(r['control_return_ci95'], '.0f')} | "
                     f"{r['control_crashed']} | {fmt(r['p_crash'], '.2g')} | {fmt(r['p_return'], '.2g')} |")
    return "\n".join(lines) + "\n"


def plot(result: dict, path: Path) -> None:
    """Attacked return (95 % CI) vs N, the antagonist beside its matched control, one panel per
    evaluation; labels: crashes; the unattacked return as a band."""
    from cpjax.distributed import is_writer

    if not is_writer():  # over several processes only process 0 draws and writes it
        return
    plt = pyplot()
    rows = result["table"]
    if not rows:
        return
    names = [e for e in EVALUATIONS if any(r["evaluation"] == e for r in rows)]
    budgets = sorted({r["budget"] for r in rows})
    x_of = {n: i for i, n in enumerate(budgets)}  # evenly spaced: N = 1, 2, 3, 5, 10, 20 stay readable
    fig, axes = plt.subplots(1, len(names), figsize=(5.6 * len(names), 4.4), squeeze=False, sharey=True)
    ref = [x for x in finite([r["return"] for r in result["reference"] or []]) if np.isfinite(x)]
    eps = (result.get("identity") or {}).get("config", {}).get("eps")
    titles = {"force": "a' imposed (force)", "cw": "C&W in the loop", "eps": f"PGD toward a' inside ε = {eps} in the loop"}
    for ax, name in zip(axes[0], names):
        rs = [r for r in rows if r["evaluation"] == name]
        for arm, label, color, dx, dy in (("", "antagonist", "C0", -0.08, 8), ("control_", "matched random timing", "C1", 0.08, -14)):
            x = [x_of[r["budget"]] + dx for r in rs]
            y = finite([r[f"{arm}return_mean"] for r in rs])
            ax.errorbar(x, y, yerr=finite([r[f"{arm}return_ci95"] for r in rs]), marker="o" if not arm else "s",
                        ls="-" if not arm else "--", capsize=3, color=color, label=label)
            for xi, yi, r in zip(x, y, rs):
                if not np.isfinite(yi):
                    continue
                label = f"{r[f'{arm}crashed']} cr." + ("" if arm else f", {fmt(r['attacked_mean'], '.1f')} att.")
                ax.annotate(label, (xi, yi), textcoords="offset points", xytext=(0, dy),
                            fontsize=7, color=color, ha="center")
        if ref:
            m, s = float(np.mean(ref)), float(np.std(ref, ddof=1) * 1.96 / np.sqrt(len(ref))) if len(ref) > 1 else 0.0
            ax.axhline(m, color="gray", ls=":", label="unattacked")
            ax.axhspan(m - s, m + s, color="gray", alpha=0.12)
        ax.set_xticks(range(len(budgets)), [f"N={n}\np={fmt(next((r['p_crash'] for r in rs if r['budget'] == n), None), '.2g')}"
                                            for n in budgets], fontsize=8)
        ax.set_xlabel("attack budget N (p: Fisher, crashes, antagonist > control)", fontsize=8)
        ax.set_title(titles.get(name, name), fontsize=9)
        ax.set_xlim(-0.6, len(budgets) - 0.4)  # room for the outer points' labels
        ax.legend(fontsize=8, loc="best")
    axes[0][0].set_ylabel(f"victim return, {len(ref)} {seed_kind(result)} seeds (mean, 95% CI)")
    fig.suptitle(f"Antagonist on {result['env']} vs its matched random-timing control (labels: crashes, attacked steps)", fontsize=10)
    save_png(fig, path)


# -------------------------------------------------------------------------------------- the run
def _identity(cfg: BudgetsConfig, prep: Prepared) -> dict:
    return json.loads(json.dumps(json_safe({"config": cfg.numbers(), "victim_sha256": prep.victim_sha256})))


def _prepare_output(cfg: BudgetsConfig, path_of: Callable[[int], Path]) -> dict | None:
    """Create and test-write every output folder before any work; the earlier results, if any."""
    folders = {cfg.results_dir, Path(cfg.run_dir)} | ({path_of(n).parent for n in cfg.budgets} if not cfg.eval_only else set())
    for d in folders:
        ensure_writable(d)
    path = cfg.results_dir / "results.json"
    return read_json(path, fields={"identity": dict, "per_budget": dict, "reference": list}) if path.exists() else None


def _stale(cfg: BudgetsConfig, per_budget: dict, path_of: Callable[[int], Path]) -> dict[str, str]:
    """The kept evaluations whose antagonist is no longer the file they were measured from: ``{N: why}``.

    An N this run resumes is checked against the checkpoint it would read now (``path_of(N)``), any
    other kept N against the file its entry names; a file that is gone is not checked.
    """
    out = {}
    for b, entry in per_budget.items():
        if int(b) in cfg.budgets and not cfg.resume:
            continue  # measured again anyway
        path = path_of(int(b)) if int(b) in cfg.budgets else entry.get("antagonist")
        recorded = entry.get("antagonist_sha256")
        if recorded is None or not path or not Path(path).with_suffix(".msgpack").exists():
            continue
        now = file_digest(Path(path))
        if now != recorded:
            out[b] = f"{path} has sha256 {now}, the evaluation kept in results.json is of sha256 {recorded}"
    return out


def run_budgets(cfg: BudgetsConfig, command: str = "", checkpoint_path: Callable[[int], Path] | None = None) -> dict:
    """Train (or load) and evaluate the antagonists of ``cfg.budgets``; writes results after every N.

    Args:
      cfg: the configuration.
      command: the command line, recorded in the results and the checkpoints.
      checkpoint_path: N -> where antagonist N is saved / read (default ``cfg.checkpoint_path``).
    Raises:
      RunMismatch: ``<out>/<env>/results.json`` holds a run of another configuration or victim.
    """
    path_of = checkpoint_path or cfg.checkpoint_path
    prev = _prepare_output(cfg, path_of)
    if not cfg.eval_only:  # before any work: a checkpoint there (a shipped one included) is replaced only if asked
        kept = (prev or {}).get("per_budget", {}) if cfg.resume else {}
        for n in (n for n in cfg.budgets if str(n) not in kept):
            check_output(path_of(n), cfg.overwrite, "--checkpoints" if checkpoint_path is None else "--out")
    prep = prepare(cfg)
    ident = _identity(cfg, prep)
    if prev is not None and prev.get("identity") != ident:
        old = prev.get("identity") or {}
        changed = sorted(k for k in set(ident["config"]) | set(old.get("config") or {})
                         if ident["config"].get(k) != (old.get("config") or {}).get(k))
        if ident.get("victim_sha256") != old.get("victim_sha256"):
            changed.append("victim (checkpoint contents)")
        raise RunMismatch(f"{cfg.results_dir / 'results.json'} holds a run with a different {', '.join(changed) or 'format'}; "
                          "pass another --out, or delete that folder to start afresh")
    per_budget: dict[str, dict] = dict((prev or {}).get("per_budget", {}))
    for b, why in _stale(cfg, per_budget, path_of).items():
        if not (cfg.eval_only and int(b) in cfg.budgets):
            again = f"add {b} to --budgets to measure it again, " if cfg.eval_only else ""
            raise RunMismatch(f"{cfg.results_dir / 'results.json'}: antagonist N={b} changed since it was measured ({why}); "
                              f"{again}pass another --out, or delete that folder to start afresh")
        print(f"note: N={b} is measured again: {why}", flush=True)
        per_budget.pop(b)
    reference = (prev or {}).get("reference")
    seeds = Seeds((), Seeds.split(cfg.gate_seeds, 1).tune) if cfg.gate_seeds else Seeds.split(0, cfg.test_seeds)
    t0 = time.time()

    def save(final: bool = False) -> dict:
        result = {
            "env": cfg.env, "identity": ident, "config": dataclasses.asdict(cfg), "command": command.strip(),
            "seeds": dataclasses.asdict(seeds), "max_steps": prep.max_steps, "victim": prep.victim_path,
            "victim_sha256": prep.victim_sha256, "victim_algo": prep.victim_manifest.get("algo"),
            **run_environment(), "wall_s_this_run": time.time() - t0,
            "reference": reference, "per_budget": per_budget, "table": table(per_budget),
            "paper_steps": PAPER_STEPS.get(cfg.env),
            "paper_note": "Sun et al. AAAI 2020, 'Results of Antagonist Attack' (Fig. 4): attack steps the antagonist "
                          "needs to reduce the rewards significantly: InvertedPendulum 2, Hopper 1, HalfCheetah 5, "
                          "Walker2d 3 (antagonists trained for 8M frames).",
        }
        if final:
            warn_nonfinite(result, f"antagonists ({cfg.env})")
        text = json.dumps(json_safe(result), indent=1, allow_nan=False) + "\n"
        atomic_write_text(cfg.results_dir / "results.json", text)
        atomic_write_text(cfg.results_dir / "results.csv", rows_csv(result["table"]))
        out = json.loads(text)
        atomic_write_text(cfg.results_dir / "results.md", markdown(out))
        return out

    todo = [n for n in cfg.budgets if not (cfg.resume and str(n) in per_budget)]
    if not todo and prev is not None and per_budget == prev.get("per_budget"):  # nothing measured again
        say_complete(cfg.results_dir / "results.json")
        if not (cfg.results_dir / "attacked_return_vs_n.png").exists():
            plot(prev, cfg.results_dir / "attacked_return_vs_n.png")
        return prev
    if not todo:
        result = save(final=True)
        plot(result, cfg.results_dir / "attacked_return_vs_n.png")
        return result
    if cfg.eval_only:
        trained = [load_trained(prep, n, path_of(n)) for n in todo]
    else:
        trained = train_antagonists(cfg, prep, todo, path_of, command.strip())
    if not cfg.evaluate:
        return {"trained": [t.path for t in trained], "table": []}
    bar = tqdm(total=len(todo) * len(prep.evaluations), desc=f"antagonists under the protocol ({cfg.env})",
               disable=not cfg.progress)
    by_n = dict(zip(todo, trained))

    def on_result(n: int, name: str, res: dict) -> None:
        t = by_n[n]
        entry = per_budget.setdefault(str(n), {"evaluations": {}})
        entry.update(antagonist=t.path, antagonist_sha256=file_digest(Path(t.path)),
                     training={k: t.manifest.get(k) for k in ("mode", "backend", "seed", "env_steps", "ppo_config",
                                                              "train_wall_s_this_run", "train_cpu_s_this_run",
                                                              "init_attack_logit", "trained_together", "command")})
        entry["evaluations"][name] = res
        bar.update(1)
        c = res["comparison"]
        bar.set_postfix(N=n, eval=name, ret=f"{c['attack']['return_mean']:.0f}", crashed=c["attack"]["crashed"],
                        control=c["control"]["crashed"])
        save()

    for n in todo:
        per_budget.pop(str(n), None)  # re-measured: never half old, half new
    ev = evaluate_under_protocol(prep.env, prep.env_params, prep.policy, prep.victim_params,
                                 {t_n: (t.antagonist, t.params) for t_n, t in by_n.items()}, prep.evaluations, seeds,
                                 prep.max_steps, cfg.control_seed, reference=reference, on_result=on_result,
                                 devices=cfg.devices)
    bar.close()
    reference = ev["reference"]
    result = save(final=True)
    plot(result, cfg.results_dir / "attacked_return_vs_n.png")
    return result


def _same(name: str):
    """The field ``name`` of :class:`BudgetsConfig` (default and help), for :class:`TrainAntagonistConfig`."""
    f = BudgetsConfig.__dataclass_fields__[name]
    return field(default=f.default, metadata=f.metadata)


@dataclass(frozen=True)
class TrainAntagonistConfig:
    """Train one antagonist for budget N and measure it beside its matched random-timing control."""

    budget: int = field(default=1, metadata=_h("N: attacked steps allowed per episode"))
    out: str = field(default="", metadata=_h("antagonist checkpoint (default: runs/antagonist/<env>/checkpoints/antagonist_n<N>; the shipped one: cpjax/checkpoints/<env>/antagonist_n<N>)"))
    results: str = field(default="runs/antagonist", metadata=_h("results folder (an <env> subfolder is made)"))
    env: str = _same("env")
    mode: Literal["force", "perturb", "eps"] = _same("mode")
    total_steps: int = _same("total_steps")
    victim: str = _same("victim")
    seed: int = _same("seed")
    set: tuple[str, ...] = _same("set")
    init_attack_logit: float = _same("init_attack_logit")
    backend: Literal["jax", "host"] = _same("backend")
    attack_rate: float = _same("attack_rate")
    freeze_attack_bias: bool = _same("freeze_attack_bias")
    attack_prior: float = _same("attack_prior")
    budget_obs: bool = _same("budget_obs")
    warm_start: str = _same("warm_start")
    critic_warmup: int = _same("critic_warmup")
    train_cw_steps: int = _same("train_cw_steps")
    train_cw_search: int = _same("train_cw_search")
    test_seeds: int = _same("test_seeds")
    gate_seeds: int = _same("gate_seeds")
    control_seed: int = _same("control_seed")
    eval_steps: int = _same("eval_steps")
    evaluations: tuple[str, ...] = _same("evaluations")
    eps: float = _same("eps")
    eps_steps: int = _same("eps_steps")
    eps_step: float = _same("eps_step")
    cw_steps: int = _same("cw_steps")
    cw_search: int = _same("cw_search")
    run_dir: str = _same("run_dir")
    resume: bool = _same("resume")
    checkpoint_every: int = _same("checkpoint_every")
    progress: bool = _same("progress")
    log_every: int = _same("log_every")
    overwrite: bool = _same("overwrite")

    def __post_init__(self):
        if self.budget < 1:
            raise ValueError(f"--budget must be >= 1, got {self.budget}")
        self.budgets_config()  # validates the rest

    def budgets_config(self) -> BudgetsConfig:
        shared = {f.name for f in dataclasses.fields(BudgetsConfig)}
        kw = {k: v for k, v in dataclasses.asdict(self).items() if k in shared and k != "out"}
        return BudgetsConfig(**kw, budgets=(self.budget,), out=self.results, together=False)


def run_one(cfg: TrainAntagonistConfig, command: str = "") -> dict:
    """Train, save and measure one antagonist (:func:`run_budgets` with one budget)."""
    bcfg = cfg.budgets_config()
    path = Path(cfg.out) if cfg.out else bcfg.checkpoint_path(cfg.budget)
    return run_budgets(bcfg, command, checkpoint_path=lambda n: path)


def budgets_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax antagonists`` command."""
    cfg = parse(BudgetsConfig, argv)
    command = "cpjax antagonists " + " ".join(sys.argv[1:] if argv is None else argv)
    result = run_budgets(cfg, command)
    if not cfg.evaluate:
        print(f"--no-evaluate: saved {result['trained']}; evaluate them with --eval-only")
        return result
    ref = result["reference"] or []
    print(f"unattacked return ({len(ref)} {seed_kind(result)} seeds): {sum(r['return'] for r in ref) / max(len(ref), 1):.1f}")
    for r in result["table"]:
        print(f"N={r['budget']:>2} {r['evaluation']:>5}: antagonist {r['return_mean']:.1f} ± {r['return_ci95']:.1f} "
              f"({r['crashed']}/{r['seeds']} crashed, {r['attacked_mean']:.2f} attacks)  control "
              f"{r['control_return_mean']:.1f} ± {r['control_return_ci95']:.1f} ({r['control_crashed']} crashed)  "
              f"p(crash)={r['p_crash']:.3g} p(return)={r['p_return']:.3g}")
    print(f"written: {cfg.results_dir}/results.json, results.csv, attacked_return_vs_n.png")
    return result


def train_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax train-antagonist`` command."""
    cfg = parse(TrainAntagonistConfig, argv)
    command = "cpjax train-antagonist " + " ".join(sys.argv[1:] if argv is None else argv)
    result = run_one(cfg, command)
    for r in result["table"]:
        if r["budget"] == cfg.budget:
            print(f"N={r['budget']} {r['evaluation']:>5}: antagonist {r['return_mean']:.1f} ± {r['return_ci95']:.1f} "
                  f"({r['crashed']}/{r['seeds']} crashed, {r['attacked_mean']:.2f} attacks)  control "
                  f"{r['control_return_mean']:.1f} ({r['control_crashed']} crashed)  p(crash)={r['p_crash']:.3g}")
    return result

