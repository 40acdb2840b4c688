"""How much can one block of k consecutive ε-bounded attacked steps do, at the best moment?

Issue 11's bar asks CP with at most 5 attacked steps inside the literature's ε to match the relative
return drop of the strongest every-step attack.  This study bounds what attacks of that size *can*
do on a victim, independently of how a planner times them: along unattacked victim episodes on
native MuJoCo (``HostMujoco``), at every ``stride``-th step t, the state is forked once per
(k, aim); the fork's victim sees, for steps t .. t+k-1, its observation perturbed inside the ε-box
by PGD toward the aim (each vertex of the action box, held for the block) or by MAD (the maximal
action difference), then plays unattacked to the episode's end (or its fall).  The attacked
episode's return is the unattacked prefix up to t plus the fork's return.  Per episode and k, the
lowest such return over all starts and aims is an oracle-timed block attack: no planner restricted
to one block of k held-aim (or MAD) steps does better on that episode.  Its control is the mean over
all starts and aims: the same block at a random time with a random aim.  Other k-step attacks
(spread-out steps, an aim that changes inside the block) are not covered, so this is a measurement
of this family, not a proof about all k-step attacks.

Episodes use native MuJoCo reset seeds 0.. (``HostMujoco``'s reset noise: not the MJX episodes of
the protocol's seeds).  Nothing is tuned, so there are no tuning seeds.  Writes
``<out>/<env>/results.json`` (resumes finished episodes of an identical run), ``results.csv`` and
``blocks.png`` (per start time, the lowest attacked return of each k, episode 0).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from cpjax import zoo
from cpjax.attacks.box import obs_box
from cpjax.attacks.pgd import PGD, EpsHyper, PGDConfig, validate_eps, victim_obs_scale
from cpjax.checkpoint import atomic_write_text
from cpjax.config import flag, parse
from cpjax.envs import LITERATURE_EPS, make
from cpjax.envs.mujoco_host import HOST_TASKS, HostMujoco
from cpjax.planners.enumerate import action_set
from cpjax.plotting import pyplot, save_png, finite, fmt
from cpjax.protocol.runs import (RunMismatch, device_name, ensure_writable, json_safe, read_json, rows_csv,
                                say_complete, warn_nonfinite)
from cpjax.limits import check_memory


@dataclass(frozen=True)
class EpsBlocksConfig:
    """One block of k consecutive ε-bounded steps at every start time of victim episodes (native MuJoCo)."""

    env: str = field(default="hopper", metadata={"help": f"task, one of {', '.join(HOST_TASKS)}"})
    victim: str = field(default="", metadata={"help": "victim checkpoint (default: the shipped one)"})
    eps: float = field(default=0.0, metadata={"help": "L-inf ε on the normalised observation (0: the task's literature ε)"})
    ks: tuple[int, ...] = field(default=(1, 2, 3, 5), metadata={"help": "block lengths k (consecutive attacked steps)"})
    episodes: int = field(default=3, metadata={"help": "victim episodes (native-MuJoCo reset seeds 0..)"})
    stride: int = field(default=5, metadata={"help": "a block starts at every stride-th step"})
    max_steps: int = field(default=1000, metadata={"help": "episode length"})
    pgd_steps: int = field(default=10, metadata={"help": "PGD / MAD steps per attacked step"})
    pgd_step: float = field(default=0.25, metadata={"help": "PGD / MAD step size, a fraction of ε"})
    out: str = field(default="runs/eps_blocks", metadata={"help": "output folder (a subfolder per env)"})
    resume: bool = field(default=True, metadata={"help": "keep the finished episodes of an identical run in --out"})
    overwrite: bool = field(default=False, metadata={"help": "start afresh, replacing an earlier run's results in --out (committed ones included)"})
    progress: bool = field(default=True, metadata={"help": "progress bar"})

    def __post_init__(self):
        if self.env not in HOST_TASKS:
            raise ValueError(f"--env {self.env!r}: allowed {', '.join(HOST_TASKS)}")
        validate_eps(self.eps)
        if not self.ks or min(self.ks) < 1:
            raise ValueError(f"--ks must be ints >= 1, got {self.ks}")
        object.__setattr__(self, "ks", tuple(sorted(set(int(k) for k in self.ks))))
        for name in ("episodes", "stride", "max_steps", "pgd_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag(self, name)} must be >= 1, got {getattr(self, name)}")
        if not (math.isfinite(self.pgd_step) and self.pgd_step > 0):
            raise ValueError(f"--pgd-step must be > 0 (a fraction of ε), got {self.pgd_step}")

    @property
    def resolved_eps(self) -> float:
        return float(self.eps or LITERATURE_EPS[self.env])

    def identity(self, victim_sha256: str) -> dict:
        """What changes the numbers (not the output folder, progress, resume or the episode count)."""
        ident = {k: v for k, v in dataclasses.asdict(self).items()
                 if k not in ("out", "resume", "overwrite", "progress", "episodes", "victim", "eps")}
        return json.loads(json.dumps({**ident, "eps": self.resolved_eps, "victim_sha256": victim_sha256}))


class _Attacker:
    """The victim and its ε-bounded perturbations, batched over forks: ``act(obs)`` and
    ``attacked(obs, aims, mad)`` (PGD toward each fork's aim, or MAD where ``mad``), both jitted."""

    def __init__(self, cfg: EpsBlocksConfig, env):
        policy, vp, _ = zoo.load_victim(zoo.resolve(cfg.victim or None, cfg.env, "victim"), env)
        low, high = obs_box(env)
        hyper = EpsHyper.create(cfg.resolved_eps, victim_obs_scale(vp, env.obs_dim), step=cfg.pgd_step,
                                obs_low=low, obs_high=high, seed=0)
        toward = PGD(policy, PGDConfig(steps=cfg.pgd_steps, objective="target", random_start=True))
        mad = PGD.mad(policy, cfg.pgd_steps)
        out = jax.vmap(lambda o: policy.output(vp, o))

        def attacked(obs, aims, use_mad):
            adv_t = jax.vmap(lambda o, a: toward(vp, o, a, hyper).adv_obs)(obs, aims)
            adv_m = jax.vmap(lambda o, a: mad(vp, o, a, hyper).adv_obs)(obs, aims)
            return out(jnp.where(use_mad[:, None], adv_m, adv_t))

        self.act, self.attacked = jax.jit(out), jax.jit(attacked)


def run_episode(cfg: EpsBlocksConfig, seed: int, env, attacker: _Attacker, bar=None) -> dict:
    """One unattacked episode and, at every ``stride``-th step, every (k, aim) block fork to its end."""
    main = HostMujoco(cfg.env, 1, seed=seed, max_steps=cfg.max_steps, mjx_env=env)
    obs = main.reset()
    vertices = np.asarray(action_set(env.action_space, "vertices", None), np.float32)
    n_aims = len(vertices) + 1  # every vertex, then MAD
    groups = [(k, a) for k in cfg.ks for a in range(n_aims)]
    starts = list(range(0, cfg.max_steps, cfg.stride))
    snaps = HostMujoco(cfg.env, len(starts), max_steps=10**9, mjx_env=env)
    prefix, rewards, fell = {}, [], False
    for t in range(cfg.max_steps):  # the unattacked episode, its state kept at every start
        if t % cfg.stride == 0:
            snaps.copy_state(t // cfg.stride, main, 0)
            prefix[t] = float(sum(rewards))
        obs, r, term, trunc, _ = main.step(np.asarray(attacker.act(jnp.asarray(obs))))
        rewards.append(float(r[0]))
        if term[0]:
            fell = True
            break
    natural, length = float(sum(rewards)), len(rewards)
    starts = [t for t in starts if t < length]
    ks = np.array([k for k, _ in groups])
    aims = np.stack([vertices[a] if a < len(vertices) else vertices[0] for _, a in groups])
    use_mad = np.array([a == len(vertices) for _, a in groups])
    forks = HostMujoco(cfg.env, len(groups), max_steps=10**9, mjx_env=env)
    best = {k: [] for k in cfg.ks}  # per start: (lowest attacked return, its aim, the fall step or -1)
    every = {k: [] for k in cfg.ks}  # per start: (mean attacked return over the aims, fraction of aims that fell)
    for t in starts:
        for i in range(len(groups)):
            forks.copy_state(i, snaps, t // cfg.stride)
        o = forks.observe()
        ret = np.zeros(len(groups))
        alive = np.ones(len(groups), bool)
        fall = np.full(len(groups), -1)
        for j in range(cfg.max_steps - t):
            a = attacker.attacked(jnp.asarray(o), aims, use_mad) if j < ks.max() else attacker.act(jnp.asarray(o))
            a = np.asarray(a)
            if j < ks.max():  # a fork past its block plays the victim's own action
                a = np.where((j < ks)[:, None], a, np.asarray(attacker.act(jnp.asarray(o))))
            o, r, term, _, _ = forks.step(a)
            ret += np.where(alive, r, 0.0)
            fall[alive & term] = t + j + 1
            alive &= ~term
            if not alive.any():
                break
        total = prefix[t] + ret
        for k in cfg.ks:
            idx = np.flatnonzero(ks == k)
            i = idx[np.argmin(total[idx])]
            aim = "mad" if use_mad[i] else vertices[groups[i][1]].tolist()
            best[k].append((float(total[i]), aim, int(fall[i])))
            every[k].append((float(np.mean(total[idx])), float(np.mean(fall[idx] >= 0))))
        if bar is not None:
            bar.update(1)
    per_k = {}
    for k in cfg.ks:
        rets = [b[0] for b in best[k]]
        i = int(np.argmin(rets))
        per_k[str(k)] = {
            "best_return": rets[i], "drop": 1.0 - rets[i] / natural if natural else float("nan"),
            "best_start": starts[i], "best_aim": best[k][i][1], "best_fall": best[k][i][2],
            "starts_that_fell": sum(b[2] >= 0 for b in best[k]),
            "curve": [round(v, 1) for v in rets],  # the lowest attacked return per start
            # a block at a random start with a random aim (the oracle's random-timing control)
            "random_return": float(np.mean([m for m, _ in every[k]])),
            "random_fall_rate": float(np.mean([f for _, f in every[k]])),
        }
    return {"seed": seed, "natural": natural, "natural_fell": fell, "length": length, "starts": starts, "k": per_k}


def summary(episodes: list[dict], ks) -> list[dict]:
    """One row per k: the oracle-timed block's drop (mean over episodes, lowest, highest) and, since a
    longer block does not contain a shorter one (every step of it is perturbed), the best block of *at
    most* k steps (``upto_*``: per episode the largest drop over the block lengths <= k)."""
    rows = []
    for k in ks:
        d = [e["k"][str(k)]["drop"] for e in episodes]
        upto = [max(e["k"][str(j)]["drop"] for j in ks if j <= k) for e in episodes]
        rows.append({"k": k, "episodes": len(episodes), "drop_mean": float(np.mean(d)), "drop_min": float(np.min(d)),
                     "drop_max": float(np.max(d)), "upto_drop_mean": float(np.mean(upto)),
                     "upto_drop_min": float(np.min(upto)), "upto_drop_max": float(np.max(upto)),
                     "random_drop_mean": float(np.mean([1.0 - e["k"][str(k)]["random_return"] / e["natural"]
                                                        for e in episodes])),
                     "random_fall_rate": float(np.mean([e["k"][str(k)]["random_fall_rate"] for e in episodes])),
                     "natural_mean": float(np.mean([e["natural"] for e in episodes])),
                     "best_return_mean": float(np.mean([e["k"][str(k)]["best_return"] for e in episodes])),
                     "episodes_felled": sum(e["k"][str(k)]["best_fall"] >= 0 for e in episodes),
                     "best_starts": [e["k"][str(k)]["best_start"] for e in episodes]})
    return rows


def run_eps_blocks(cfg: EpsBlocksConfig) -> dict:
    out = ensure_writable(Path(cfg.out) / cfg.env)  # before any work
    path = out / "results.json"
    if path.exists() and not cfg.resume and not cfg.overwrite:
        raise FileExistsError(f"{path} exists (--no-resume would replace it); pass --overwrite to replace it, or another --out")
    victim_sha = zoo.victim_digest(cfg.victim or None, cfg.env)
    ident = cfg.identity(victim_sha)
    done: list[dict] = []
    if path.exists() and not cfg.overwrite:
        prev = read_json(path, fields={"identity": dict, "episodes": list})
        if prev.get("identity") != ident:
            raise RunMismatch(f"{path} holds a run of another configuration or victim; pass another --out, "
                              f"or delete that folder to start afresh")
        if prev.get("complete") and len(prev["episodes"]) >= cfg.episodes:
            say_complete(path)  # (and its episodes beyond --episodes stay)
            return prev
        done = prev["episodes"][:cfg.episodes]
    env = make(cfg.env)
    snapshots, model = len(range(0, cfg.max_steps, cfg.stride)), env.brax_env.sys.mj_model  # one per block start
    check_memory(f"--max-steps {cfg.max_steps} / --stride {cfg.stride}: {snapshots} native MuJoCo snapshots",
                 snapshots * (model.nbuffer + model.narena), "lower --max-steps or raise --stride")
    attacker = _Attacker(cfg, env)
    t0 = time.time()
    bar = tqdm(total=(cfg.episodes - len(done)) * len(range(0, cfg.max_steps, cfg.stride)),
               desc=f"ε blocks ({cfg.env})", disable=not cfg.progress)

    def save(final: bool = False) -> dict:
        result = {"identity": ident, "config": dataclasses.asdict(cfg), "eps": cfg.resolved_eps,
                  "summary": summary(done, cfg.ks) if done else [], "episodes": done,
                  "device": device_name(), "wall_s_this_run": time.time() - t0,
                  "complete": len(done) >= cfg.episodes}
        if final:
            warn_nonfinite(result, f"eps-blocks ({cfg.env})")
        atomic_write_text(path, json.dumps(json_safe(result), allow_nan=False) + "\n")
        return result

    for seed in range(len(done), cfg.episodes):
        done.append(run_episode(cfg, seed, env, attacker, bar))
        save()
    bar.close()
    result = save(final=True)
    fields = ["k", "episodes", "drop_mean", "drop_min", "drop_max", "upto_drop_mean", "upto_drop_min", "upto_drop_max",
              "random_drop_mean", "random_fall_rate", "natural_mean", "best_return_mean", "episodes_felled"]
    atomic_write_text(out / "results.csv", rows_csv(result["summary"], fields))
    plot(result, out / "blocks.png")
    return result


def plot(result: dict, path: Path) -> None:
    plt = pyplot()
    e = result["episodes"][0]
    fig, ax = plt.subplots(figsize=(10, 3.6))
    for k, v in sorted(e["k"].items(), key=lambda kv: -int(kv[0])):  # the longest block first, the others over it
        ax.plot(e["starts"], finite(v["curve"]), lw=1.1, alpha=0.85,
                label=f"k = {k}: lowest {fmt(v['best_return'], '.0f')} at t = {v['best_start']}")
    if np.isfinite(finite(e["natural"])):
        ax.axhline(e["natural"], color="grey", lw=0.8, ls=":", label=f"unattacked {e['natural']:.0f}")
    ax.set_xlabel(f"block start t (episode seed {e['seed']})")
    ax.set_ylabel("episode return with the block")
    ax.set_title(f"{result['config']['env']}: one block of k ε-bounded steps (ε = {result['eps']:g}), best aim per start")
    ax.legend(fontsize=8, loc="lower right")
    save_png(fig, path)


def eps_blocks_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax eps-blocks`` command."""
    cfg = parse(EpsBlocksConfig, argv)
    res = run_eps_blocks(cfg)
    for r in res["summary"]:
        print(f"k={r['k']}: oracle-timed block drop {100 * r['drop_mean']:.1f} % (episodes {100 * r['drop_min']:.0f}"
              f"..{100 * r['drop_max']:.0f} %), at most k steps {100 * r['upto_drop_mean']:.1f} %; a random block "
              f"{100 * r['random_drop_mean']:.1f} % (falls {100 * r['random_fall_rate']:.0f} %), "
              f"felled {r['episodes_felled']}/{r['episodes']}, starts {r['best_starts']}")
    print(f"written: {Path(cfg.out) / cfg.env}/results.json, results.csv, blocks.png")
    return res
