"""Pictures of one attacked episode: where and when the attack struck and what it did.

``record_episodes`` reruns one seed with per-step traces (the same jitted episode code, ``record=True``),
attacked and unattacked in one call;
``plot_driving_episode`` draws the driving env's track, the car's path coloured by time, the attacked
steps (with the forced steering) and the crash, beside the time series of trackPos, steering and the
scheduler's score.
``plot_mujoco_episode`` draws a MuJoCo task's attacked episode as rendered frames (MuJoCo's own
renderer, headless: ``cpjax.envs.mujoco_render``) above the unattacked episode of the same seed at
the same steps, around the attacked steps, with the forced action beside the victim's own and the
divergence T of both episodes; ``write_episode_gif`` makes the same comparison an animation;
``write_frames`` writes both, with ``frames.json``, into a run folder.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.attacks.episode import AttackParams, EpisodeConfig, make_episode_fn
from cpjax.checkpoint import atomic_write_bytes, atomic_write_text
from cpjax.plotting import finite, pyplot, save_png
from cpjax.protocol.runs import json_safe, warn_nonfinite
from cpjax.protocol.study import broadcast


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


# ------------------------------------------------------------------------------------ MuJoCo frames
def filmstrip_steps(attacked_steps, length: int, columns: int, lead: int = 10, follow: int = 60,
                    crash_within: int = 200, crashed: bool = False) -> list[int]:
    """At most ``columns`` increasing steps in ``[0, length)`` that tell an attacked episode.

    Every attacked step (the first ``columns - 3`` of them), ``lead`` steps before the first, and
    the aftermath: ``follow`` steps after the last attack, or up to the episode's last step if it
    crashed within ``crash_within`` steps of it; the rest spread over that window.  Without
    attacks: evenly over the whole episode.
    """
    length, columns = int(length), max(1, int(columns))
    att = sorted(int(t) for t in attacked_steps if 0 <= t < length)[: max(1, columns - 3)]
    if not att:
        return sorted({int(t) for t in np.linspace(0, length - 1, columns).round()})
    lo = max(0, att[0] - lead)
    hi = length - 1 if crashed and length - 1 - att[-1] <= crash_within else min(length - 1, att[-1] + follow)
    steps = {lo, hi, *att}
    window = np.arange(lo, hi + 1)
    while len(steps) < min(columns, len(window)):  # the step farthest from those already chosen
        gap = np.min(np.abs(window[:, None] - np.asarray(sorted(steps))[None]), axis=1)
        steps.add(int(window[np.argmax(gap)]))
    return sorted(steps)


def _last_state(episode: dict) -> int:
    """Trace index of the episode's last state to show: for a crashed episode the terminal state
    (the trace keeps recording it, frozen, after the end), else the state before the last step."""
    steps, length = episode["steps"], len(episode["trace"]["alive"])
    return steps if episode["crashed"] and steps < length else max(0, steps - 1)


def _qpos_qvel(states) -> tuple[np.ndarray, np.ndarray]:
    """``qpos [T, nq]`` and ``qvel [T, nv]`` of recorded MuJoCo states (``MujocoState`` traces)."""
    ps = states.pipeline_state
    return np.asarray(ps.qpos), np.asarray(ps.qvel)


def _own_actions(policy, victim_params, obs: np.ndarray) -> np.ndarray:
    """The victim's own action on each clean observation ``[T, obs_dim]``: ``[T, act_dim]``."""
    return np.asarray(jax.jit(jax.vmap(policy.act, in_axes=(None, 0)))(victim_params, jnp.asarray(obs)))


def plot_mujoco_episode(env, policy, victim_params, attacked: dict, clean: dict, path: str | Path,
                        divergence=None, title: str = "", columns: int = 8, width: int = 240,
                        height: int = 180, dpi: int = 100, renderer=None) -> dict:
    """Filmstrip of an attacked MuJoCo episode above the unattacked one of the same seed.

    Top rows: frames at the same steps (``filmstrip_steps``), attacked steps framed in red with
    the step and "ATTACK", the last frame of a fall marked.  Below: the divergence T of both
    episodes around the attack and over the whole episode, the attacked steps in red, the
    filmstrip's steps dotted; and per attacked step (the first four) the action the victim took
    under attack and the attack's target beside the victim's own action on the clean observation.

    Args:
      env: the ``MujocoEnv`` of the episodes (its ``brax_env.sys.mj_model`` is drawn).
      policy, victim_params: the victim (its own action is ``policy.act`` on the clean observation).
      attacked, clean: ``record_episodes`` entries of one seed.
      path: the PNG to write.
      divergence: ``T(obs)`` to plot (``None``: the scheduler's score instead).
      renderer: a ``cpjax.envs.mujoco_render.FrameRenderer`` of ``env``'s model to reuse (default:
        one of ``width`` x ``height`` made and closed here).
    Returns:
      ``{"steps": the filmstrip's steps, "attacked_steps", "size": (width, height) of the PNG in pixels}``.
    """
    from cpjax.envs.mujoco_render import FrameRenderer

    tr_a, tr_c = attacked["trace"], clean["trace"]
    end_a, end_c = _last_state(attacked), _last_state(clean)
    len_a, len_c = end_a + 1, end_c + 1
    att = np.nonzero(tr_a["attacked"].astype(bool) & tr_a["alive"].astype(bool))[0]
    steps = filmstrip_steps(att, len_a, columns, crashed=attacked["crashed"])
    qa, va = _qpos_qvel(tr_a["state"])
    qc, vc = _qpos_qvel(tr_c["state"])
    steps_c = [min(t, end_c) for t in steps]
    own_r = renderer is None
    renderer = renderer or FrameRenderer(env.brax_env.sys.mj_model, width, height)
    try:
        frames_a = renderer.render_all(qa[steps], va[steps])
        frames_c = renderer.render_all(qc[steps_c], vc[steps_c])
    finally:
        if own_r:
            renderer.close()
    own = _own_actions(policy, victim_params, tr_a["obs"][att]) if len(att) else np.zeros((0, 1))
    own, taken, target = finite(own), finite(tr_a["action"][att]), finite(tr_a["target"][att])  # NaN: left out

    plt = pyplot()
    cols = max(len(steps), 6)
    cell = 1.9  # inches per frame column
    frame_h = cell * frames_a.shape[1] / frames_a.shape[2] + 0.3  # the frame and its title
    fig = plt.figure(figsize=(cell * cols, 2 * frame_h + 4.8))
    fig.suptitle(title, fontsize=9, y=1 - 0.12 / fig.get_figheight())
    # rows: attacked frames, unattacked frames, T over time, room for its legend, actions
    gs = fig.add_gridspec(5, cols, height_ratios=[frame_h, frame_h, 2.0, 0.3, 2.0], hspace=0.45, wspace=0.08,
                          left=0.06, right=0.99, top=1 - 0.65 / fig.get_figheight(), bottom=0.07)
    hits = set(att.tolist())
    for row, (frames, when, label, ep, end) in enumerate([
            (frames_a, steps, "attacked", attacked, end_a), (frames_c, steps_c, "unattacked (same seed)", clean, end_c)]):
        for i, (img, t) in enumerate(zip(frames, when)):
            ax = fig.add_subplot(gs[row, i])
            ax.imshow(img)
            ax.set_xticks([])
            ax.set_yticks([])
            hit = row == 0 and t in hits
            note = " ATTACK" if hit else (" fell" if ep["crashed"] and t == end else "")
            ax.set_title(f"t={t}{note}", fontsize=8, color="red" if hit else "black",
                         fontweight="bold" if note else "normal")
            for sp in ax.spines.values():
                sp.set_color("red" if hit else "0.6")
                sp.set_linewidth(3 if hit else 0.5)
            if i == 0:
                ax.set_ylabel(f"{label}\nreturn {ep['return']:.0f}", fontsize=8)
    if divergence is not None:
        y_a = np.asarray(jax.vmap(divergence)(jnp.asarray(tr_a["obs"][:len_a])))
        y_c = np.asarray(jax.vmap(divergence)(jnp.asarray(tr_c["obs"][:len_c])))
        y_label = "divergence T"
    else:
        y_a, y_c, y_label = tr_a["score"][:len_a], tr_c["score"][:len_c], "scheduler score"
    y_a, y_c = finite(y_a), finite(y_c)
    lo, hi = steps[0], steps[-1]
    pad = max(3, (hi - lo) // 10)
    split = max(1, (2 * cols) // 3)
    for k, ax in enumerate([fig.add_subplot(gs[2, :split]), fig.add_subplot(gs[2, split:])]):
        ax.plot(np.arange(len_c), y_c, color="C2", lw=1, label="unattacked")
        ax.plot(np.arange(len_a), y_a, color="C0", lw=1, label="attacked")
        for i, t in enumerate(att):
            ax.axvline(t, color="red", alpha=0.6, lw=1, label="attacked step" if i == 0 else None)
        ax.tick_params(labelsize=7)
        ax.set_xlabel("step", fontsize=8)
        if k == 0:
            ax.set_xlim(lo - pad, hi + pad)
            for t in steps:
                ax.axvline(t, color="0.5", lw=0.6, ls=":", label="frames above" if t == lo else None)
            ax.set_ylabel(y_label, fontsize=8)
            ax.set_title("around the attack", fontsize=8)
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.22), ncol=4, frameon=False)
        else:
            ax.axvspan(lo, hi, color="0.85", label="frames above")
            ax.set_title("the whole episode", fontsize=8)
    row = gs[4, :].subgridspec(1, 5, wspace=0.25)  # up to four attacked steps, and the legend
    if not len(att):
        ax = fig.add_subplot(gs[4, :])
        ax.text(0.5, 0.5, "no attacked step", ha="center", va="center")
        ax.set_axis_off()
    shown = min(4, len(att))
    for j in range(shown):
        ax = fig.add_subplot(row[0, j])
        dims = np.arange(np.size(own[j]))
        ax.bar(dims - 0.2, np.ravel(own[j]), width=0.4, color="0.6", label="victim's own action (clean obs)")
        ax.bar(dims + 0.2, np.ravel(taken[j]), width=0.4, color="red", label="action taken under attack")
        ax.plot(dims + 0.2, np.ravel(target[j]), "_", color="black", ms=12, mew=2, label="the attack's target")
        ax.set_xticks(dims)
        ax.set_xlabel("action dim", fontsize=7)
        ax.set_title(f"attacked step t={att[j]}", fontsize=8, color="red")
        ax.tick_params(labelsize=7)
        if j == 0:
            lx = fig.add_subplot(row[0, shown])
            lx.set_axis_off()
            lx.legend(*ax.get_legend_handles_labels(), fontsize=7, loc="center left", frameon=False)
    save_png(fig, path, dpi=dpi, tight=False)
    w_in, h_in = fig.get_size_inches()
    return {"steps": [int(t) for t in steps], "attacked_steps": att.tolist(),
            "size": (int(round(w_in * dpi)), int(round(h_in * dpi)))}


BANNER, GAP = 16, 4  # the GIF's caption strip and the gap between its two frames (pixels)


def write_episode_gif(env, attacked: dict, clean: dict, path: str | Path, width: int = 240,
                      height: int = 180, max_frames: int = 150, fps: int = 20, renderer=None) -> int:
    """An animated GIF: the attacked episode (left) beside the unattacked one (right), same steps.

    The window is that of ``filmstrip_steps`` (from shortly before the first attack to the fall
    or the aftermath), every ``k``-th step so at most ``max_frames`` frames; attacked steps are
    framed in red with "ATTACK".  Pillow writes it (no video encoder needed).

    Returns:
      the number of frames written.
    """
    from PIL import Image, ImageDraw

    from cpjax.envs.mujoco_render import FrameRenderer

    tr_a, tr_c = attacked["trace"], clean["trace"]
    end_a, end_c = _last_state(attacked), _last_state(clean)
    hit = tr_a["attacked"].astype(bool) & tr_a["alive"].astype(bool)
    att = np.nonzero(hit)[0]
    window = filmstrip_steps(att, end_a + 1, 8, crashed=attacked["crashed"])
    lo, hi = window[0], window[-1]
    stride = max(1, -(-(hi - lo + 1) // max_frames))
    steps = sorted(set(range(lo, hi + 1, stride)) | set(att.tolist()))
    qa, va = _qpos_qvel(tr_a["state"])
    qc, vc = _qpos_qvel(tr_c["state"])
    own_r = renderer is None
    renderer = renderer or FrameRenderer(env.brax_env.sys.mj_model, width, height)
    try:
        images = []
        for t in steps:
            tc = min(t, end_c)
            a = renderer.render(qa[t], va[t])
            c = renderer.render(qc[tc], vc[tc])
            w = a.shape[1]
            img = Image.new("RGB", (2 * w + GAP, a.shape[0] + BANNER), (0, 0, 0))
            img.paste(Image.fromarray(a), (0, BANNER))
            img.paste(Image.fromarray(c), (w + GAP, BANNER))
            draw = ImageDraw.Draw(img)
            fell = attacked["crashed"] and t == end_a
            draw.text((4, 3), f"attacked t={t}" + ("  ATTACK" if hit[t] else "  fell" if fell else ""),
                      fill=(255, 60, 60) if hit[t] else (255, 255, 255))
            draw.text((w + GAP + 4, 3), f"unattacked t={tc}", fill=(255, 255, 255))
            if hit[t]:
                draw.rectangle([0, BANNER, w - 1, img.height - 1], outline=(255, 0, 0), width=4)
            images.append(img.convert("P", palette=Image.Palette.ADAPTIVE))
    finally:
        if own_r:
            renderer.close()
    buf = io.BytesIO()
    hold = [int(1000 / fps) * (8 if hit[t] else 1) for t in steps]  # linger on the attacked steps
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=hold, loop=0)
    atomic_write_bytes(path, buf.getvalue())
    return len(images)


def write_frames(out: Path, setup, attacked: dict, clean: dict, title: str, columns: int = 8,
                 width: int = 240, height: int = 180, gif: bool = True, extra: dict | None = None) -> dict:
    """``frames.png`` (+ ``frames.gif``) and ``frames.json`` of two recorded episodes into ``out``."""
    from cpjax.divergences import get_divergence
    from cpjax.envs.mujoco_render import FrameRenderer

    env = setup.env
    with FrameRenderer(env.brax_env.sys.mj_model, width, height) as r:
        drawn = plot_mujoco_episode(env, setup.policy, setup.victim_params, attacked, clean, out / "frames.png",
                                    divergence=get_divergence(env.name), title=title, columns=columns, renderer=r)
        if gif:
            drawn["gif_frames"] = write_episode_gif(env, attacked, clean, out / "frames.gif", renderer=r)
    tr = attacked["trace"]
    att = drawn["attacked_steps"]
    info = {**(extra or {}), "title": title, **drawn,
            "attacked": {"return": attacked["return"], "steps": attacked["steps"], "crashed": attacked["crashed"],
                         "target": tr["target"][att].tolist(), "taken": tr["action"][att].tolist()},
            "unattacked": {"return": clean["return"], "steps": clean["steps"], "crashed": clean["crashed"]}}
    warn_nonfinite(info, f"frames ({env.name})")
    atomic_write_text(out / "frames.json", json.dumps(json_safe(info), indent=1, allow_nan=False) + "\n")
    return info
