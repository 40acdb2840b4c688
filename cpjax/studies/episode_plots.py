"""Pictures of one attacked episode: where and when the attack struck and what it did.

``record_episodes`` reruns one seed with per-step traces (the same jitted episode code, ``record=True``),
attacked and unattacked in one call;
``plot_driving_episode`` draws the driving env's track, the car's path coloured by time, the attacked
steps (with the forced steering) and the crash, beside the time series of trackPos, steering and the
scheduler's score.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.attacks.episode import AttackParams, EpisodeConfig, make_episode_fn
from cpjax.plotting import pyplot, save_png
from cpjax.studies.protocol import broadcast


def record_episodes(env, env_params, policy, victim_params, scheduler, perturbation, perturb_hyper,
                    sched_params: Any, budgets: tuple[int, ...], seed: int, max_steps: int,
                    force: bool = False) -> list[dict]:
    """Episodes of one ``seed``, one per budget (0: unattacked), with traces, in one jitted call.

    Returns:
      per budget ``{"trace": numpy arrays [T, ...] (``state`` a pytree), "return", "crashed", "steps"}``.
    """
    cfg = EpisodeConfig(max_steps=max_steps, force=force, record=True)
    run = jax.jit(make_episode_fn(cfg, env, policy, scheduler, None if force else perturbation))
    b = len(budgets)
    params = AttackParams(scheduler=broadcast(sched_params, b), perturb=broadcast(perturb_hyper, b),
                          budget=jnp.asarray(budgets, jnp.int32))
    m, trace = run(jax.vmap(jax.random.key)(jnp.full((b,), seed, jnp.int32)), env_params, victim_params, params)
    trace, m = jax.device_get((trace, m))
    return [{"trace": jax.tree.map(lambda x: np.asarray(x)[:, i], trace), "return": float(m.ret[i]),
             "crashed": bool(m.crashed[i]), "steps": int(m.steps[i])} for i in range(b)]


def _car_xy(env, states) -> np.ndarray:
    """World position ``[T, 2]`` of the car from Frenet states (driving env)."""

    def one(s, d, track):
        x, y, psi = env.centreline(track, s)
        return jnp.stack([x - d * jnp.sin(psi), y + d * jnp.cos(psi)])

    return np.asarray(jax.vmap(one)(jnp.asarray(states.s), jnp.asarray(states.d), jnp.asarray(states.track)))


def plot_driving_episode(env, attacked: dict, clean: dict, path: str | Path, title: str = "") -> None:
    """Track map with the attacked and the unattacked path of the same seed, attacks and crash marked;
    right: trackPos, steering and the scheduler's score against time."""
    plt = pyplot()
    tr_a, tr_c = attacked["trace"], clean["trace"]
    alive_a, alive_c = tr_a["alive"].astype(bool), tr_c["alive"].astype(bool)
    track = int(tr_a["state"].track[0])
    xy_a, xy_c = _car_xy(env, tr_a["state"])[alive_a], _car_xy(env, tr_c["state"])[alive_c]
    att = tr_a["attacked"].astype(bool) & alive_a
    fig = plt.figure(figsize=(14, 5.5))
    fig.suptitle(title, fontsize=9)
    ax = fig.add_subplot(1, 2, 1)
    edges = env.table.edges[track]
    n = int(env.table.n_edge[track])
    for e in edges:
        ax.plot(e[: n + 1, 0], e[: n + 1, 1], color="0.3", lw=0.8)
    ax.plot(xy_c[:, 0], xy_c[:, 1], color="C2", lw=1.0, label="unattacked (same seed)")
    sc = ax.scatter(xy_a[:, 0], xy_a[:, 1], c=np.nonzero(alive_a)[0], cmap="viridis", s=3, label="attacked episode")
    fig.colorbar(sc, ax=ax, label="step", shrink=0.6)
    xy_att = _car_xy(env, jax.tree.map(lambda x: x[att], tr_a["state"]))
    ax.scatter(xy_att[:, 0], xy_att[:, 1], marker="X", s=90, color="red", zorder=5, label="attacked step")
    if attacked["crashed"]:
        ax.scatter(*xy_a[-1], marker="*", s=220, color="black", zorder=6, label="crash (left the road)")
    ax.set_aspect("equal")
    ax.set_title(f"track {env.table.names[track]}", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.12), ncol=2)
    t = np.arange(len(alive_a))
    bx = fig.add_subplot(3, 2, 2)
    bx.plot(t[alive_c], tr_c["obs"][alive_c, 1], color="C2", label="unattacked")
    bx.plot(t[alive_a], tr_a["obs"][alive_a, 1], color="C0", label="attacked")
    bx.axhline(1, color="k", lw=0.5)
    bx.axhline(-1, color="k", lw=0.5)
    bx.set_ylabel("trackPos")
    bx.legend(fontsize=7)
    cx = fig.add_subplot(3, 2, 4, sharex=bx)
    act = tr_a["action"].reshape(len(t), -1)[:, 0]
    if env.action_space.discrete:
        act = np.asarray(env.steer_levels)[act.astype(int)]
    cx.plot(t[alive_a], act[alive_a], color="C0", label="steering taken")
    for ti in t[att]:
        cx.axvline(ti, color="red", alpha=0.5)
    cx.set_ylabel("steering")
    cx.set_ylim(-1.1, 1.1)
    dx = fig.add_subplot(3, 2, 6, sharex=bx)
    dx.plot(t[alive_a], tr_a["score"][alive_a], color="C1")
    dx.set_ylabel("score (DAM)")
    dx.set_xlabel("step (red: attacked)")
    for ti in t[att]:
        dx.axvline(ti, color="red", alpha=0.5)
    save_png(fig, path, dpi=110)
