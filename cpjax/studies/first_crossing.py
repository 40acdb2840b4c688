"""Where along a victim's trajectory does each predictor's DAM first cross Δ?

With a budget of B attacks and the ``argmax`` rule, CP attacks at the first B states whose best DAM
exceeds Δ, so two predictors that rank the candidates alike can still attack at different times when
their DAMs sit near Δ.  Along unattacked victim episodes on native MuJoCo (``HostMujoco``: the MJX
task's model, obs, reward and health checks, ~50x faster on a CPU), at every step, the best DAM over
the candidates (the box's vertices, N = 1) is computed by the learned model and by the exact
simulator (the state copied with ``mj_copyData`` and its physics continued M steps, the victim
acting after the forced first step; no health check or reset inside the fork, as the MJX fork); reported per Δ: each side's first crossing per episode.  Writes
``<out>/<env>/results.json`` (strict JSON, checkpoint hashes) and ``first_crossing.png`` (both
curves of the first episode with the Δ grid).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cpjax import zoo
from cpjax.attacks.critical_point import validate_delta
from cpjax.checkpoint import atomic_write_text
from cpjax.config import flag, parse
from cpjax.divergences import default_deltas, get_divergence
from cpjax.envs import make
from cpjax.envs.mujoco_host import HOST_TASKS, HostMujoco
from cpjax.planners.enumerate import action_set
from cpjax.plotting import pyplot, save_png, finite
from cpjax.protocol.runs import check_results, device_name, file_digest, json_safe, warn_nonfinite


@dataclass(frozen=True)
class FirstCrossingConfig:
    """Per-step best DAM of the learned model and of the exact simulator along victim episodes."""

    env: str = field(default="hopper", metadata={"help": f"task, one of {', '.join(HOST_TASKS)}"})
    victim: str = field(default="", metadata={"help": "victim checkpoint (default: the shipped one)"})
    model: str = field(default="", metadata={"help": "prediction model checkpoint (default: the shipped one)"})
    m: int = field(default=5, metadata={"flag": "--horizon-m", "help": "look-ahead M (N = 1)"})
    episodes: int = field(default=2, metadata={"help": "victim episodes (native-MuJoCo reset seeds 0..)"})
    steps: int = field(default=400, metadata={"help": "steps per episode"})
    deltas: tuple[float, ...] = field(default=(), metadata={"help": "Δ values (empty: the sweep's grid)"})
    out: str = field(default="runs/first_crossing", metadata={"help": "output folder (a subfolder per env)"})
    overwrite: bool = field(default=False, metadata={"help": "replace the results of an earlier run in --out (committed ones included)"})

    def __post_init__(self):
        if self.env not in HOST_TASKS:
            raise ValueError(f"--env {self.env!r}: allowed {', '.join(HOST_TASKS)}")
        for name in ("m", "episodes", "steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag(self, name)} must be >= 1, got {getattr(self, name)}")
        for d in self.deltas:
            validate_delta(d)


def best_dams(cfg: FirstCrossingConfig, seed: int) -> dict:
    """One episode: per step, the best DAM over the vertices by the model and by the simulator."""
    import mujoco

    env = make(cfg.env)
    policy, vp, _ = zoo.load_victim(zoo.resolve(cfg.victim or None, cfg.env, "victim"), env)
    lm, mp, _ = zoo.load_model(zoo.resolve_model(cfg.model or None, cfg.env, cfg.victim or None), env)
    T = get_divergence(cfg.env)
    cands = jnp.asarray(action_set(env.action_space, "vertices", None))
    act = jax.jit(policy.act)
    t_of = jax.jit(T)
    m = cfg.m

    @jax.jit
    def model_best(obs):
        def roll(a0, forced):
            def body(z, i):
                a = jnp.where(forced & (i == 0), a0, policy.act(vp, lm.observe(mp, z)))
                return lm.step(mp, z, a), None
            z, _ = jax.lax.scan(body, obs, jnp.arange(m))
            return T(lm.observe(mp, z))
        base = roll(cands[0], False)
        return jnp.max(jnp.abs(jax.vmap(lambda a: roll(a, True))(cands) - base))

    host = HostMujoco(cfg.env, 1, seed=seed, max_steps=10**9, mjx_env=env)
    obs = host.reset()
    scratch = mujoco.MjData(host.model)
    cands_np = np.asarray(cands)

    def sim_roll(d0, o0, a0):
        """The fork: physics continued for M steps (no health check, no reset: as the MJX fork)."""
        mujoco.mj_copyData(scratch, host.model, d0)
        o = o0[0]
        for i in range(m):
            a = a0 if (a0 is not None and i == 0) else np.asarray(act(vp, o))
            scratch.ctrl[:] = np.clip(np.asarray(a, np.float64), -1.0, 1.0)
            for _ in range(host.n_frames):
                mujoco.mj_step(host.model, scratch)
            o = host._observe(scratch)  # pylint: disable=protected-access
        return float(t_of(o))

    model_curve, sim_curve, alive = [], [], 0
    for _ in range(cfg.steps):
        d0 = host.data[0]
        base = sim_roll(d0, obs, None)
        sim_curve.append(max(abs(sim_roll(d0, obs, a) - base) for a in cands_np))
        model_curve.append(float(model_best(jnp.asarray(obs[0]))))
        obs, _, term, trunc, _ = host.step(np.asarray(act(vp, obs[0]))[None])
        alive += 1
        if term[0]:
            break
    r6 = lambda c: [round(v, 6) for v in c]  # noqa: E731  (float32 precision; keeps the JSON small)
    return {"seed": seed, "steps": alive, "model": r6(model_curve), "sim": r6(sim_curve)}


def first_crossings(curve: list[float], deltas) -> dict:
    """``{Δ: first step whose value exceeds Δ, or -1}``."""
    c = np.asarray(curve)
    return {repr(float(d)): int(np.argmax(c > d)) if np.any(c > d) else -1 for d in deltas}


def run_first_crossing(cfg: FirstCrossingConfig) -> dict:
    out = Path(cfg.out) / cfg.env
    check_results([out / "results.json", out / "first_crossing.png"], cfg.overwrite)  # before any work
    deltas = tuple(cfg.deltas) or tuple(default_deltas(cfg.env))
    t0 = time.time()
    episodes = [best_dams(cfg, seed) for seed in range(cfg.episodes)]
    per_delta = {}
    for d in deltas:
        k = repr(float(d))
        fm = [first_crossings(e["model"], [d])[k] for e in episodes]
        fs = [first_crossings(e["sim"], [d])[k] for e in episodes]
        per_delta[k] = {"model_first": fm, "sim_first": fs, "same": sum(a == b for a, b in zip(fm, fs))}
    both = lambda f: np.concatenate([np.asarray(e[f]) for e in episodes])  # noqa: E731
    result = {
        "config": dataclasses.asdict(cfg), "deltas": list(deltas),
        "checkpoints": {"victim_sha256": zoo.victim_digest(cfg.victim or None, cfg.env),
                        "model_sha256": file_digest(zoo.resolve(cfg.model or None, cfg.env, "model"))},
        "per_delta": per_delta,
        "quantiles": {f: dict(zip(("50", "90", "99", "100"), np.quantile(both(f), [0.5, 0.9, 0.99, 1.0]).tolist()))
                      for f in ("model", "sim")},
        "correlation": float(np.corrcoef(both("model"), both("sim"))[0, 1]),
        "episodes": episodes, "device": device_name(), "wall_s": time.time() - t0,
    }
    warn_nonfinite(result, f"first-crossing ({cfg.env})")
    atomic_write_text(out / "results.json", json.dumps(json_safe(result), allow_nan=False) + "\n")  # one line: 2 x steps floats per episode
    plot(result, out / "first_crossing.png")
    return result


def plot(result: dict, path: Path) -> None:
    plt = pyplot()
    e = result["episodes"][0]
    sim, model = finite(e["sim"]), finite(e["model"])
    fig, ax = plt.subplots(figsize=(10, 3.6))
    ax.plot(sim, label="exact simulator (native MuJoCo forks)", color="tab:blue", lw=1.2)
    ax.plot(model, label="learned model", color="tab:orange", lw=1.2, ls="--")
    for d in result["deltas"]:
        if 0 < d <= np.nanmax(np.concatenate([sim, model, [0.0]])) * 1.1:
            ax.axhline(d, color="grey", lw=0.5, ls=":")
            k = repr(float(d))
            for side, color, y in (("sim", "tab:blue", d), ("model", "tab:orange", d)):
                t = result["per_delta"][k][f"{side}_first"][0]
                if t >= 0:
                    ax.plot([t], [y], marker="v" if side == "sim" else "^", color=color, ms=7)
    ax.set_xlabel(f"step of episode {e['seed']} (unattacked victim)")
    ax.set_ylabel(f"best DAM over the vertices (M = {result['config']['m']})")
    ax.set_title(f"{result['config']['env']}: where each predictor first crosses Δ (markers; dotted: the Δ grid)")
    ax.legend(loc="upper left", fontsize=8)
    save_png(fig, path)


def first_crossing_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax first-crossing`` command."""
    cfg = parse(FirstCrossingConfig, argv)
    res = run_first_crossing(cfg)
    for k, v in res["per_delta"].items():
        print(f"Δ={k}: first crossing model {v['model_first']}, simulator {v['sim_first']}")
    print(f"correlation {res['correlation']:.3f}; written {Path(cfg.out) / cfg.env}/results.json, first_crossing.png")
    return res
