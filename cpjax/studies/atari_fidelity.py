"""``cpjax atari-fidelity``: how faithful jaxatari's Pong and Breakout are to the real games.

The same policy plays both: the real game (ale-py, :class:`cpjax.envs.atari.AtariEnv`, positions
decoded from the RAM by ``cpjax.envs.atari_ram``) and jaxatari's JAX port (positions read from its
state; ``jit`` + ``vmap`` over games, one ``lax.scan`` over agent steps), both with frame skip 4
(one agent step = 4 frames of the same action).  Measured per game and pooled:

* episode length (agent steps to game over, capped at ``--max-steps``) and score (the return:
  Pong's point difference, Breakout's bricks' points);
* ball speed: ``|Δx|``, ``|Δy|`` of the ball per agent step, over steps with the ball in play at
  both ends and no point or life lost between them (so resets do not count);
* paddle dynamics: the agent's paddle displacement per agent step for each action (Pong: its y,
  Breakout: its x), mean and mean absolute, and the displacement after k steps of the same action
  from rest (how fast the paddle reaches the ball);

under a uniformly random policy (``--policy random``; the victim's policy is ``--victim``, on the
real game's frames for both, so it only transfers as far as the frames do).  Positions are screen
pixels in both, so speeds and displacements compare directly (origins may differ; no absolute
position is compared).  Writes ``fidelity.json`` and ``fidelity.md`` (a table) under ``--out``.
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
from tqdm.auto import tqdm

from cpjax.checkpoint import atomic_write_text
from cpjax.cli import parse
from cpjax.studies.runs import ensure_writable, json_safe

GAMES = ("pong", "breakout")
FRAME_SKIP = 4
JUMP = 30.0  # px: a larger per-step move is a reset (new serve), not motion


@dataclass(frozen=True)
class FidelityConfig:
    """Compare jaxatari's Pong and Breakout with the real games (ALE) under one policy."""

    games: tuple[str, ...] = field(default=GAMES, metadata={"help": "pong and/or breakout"})
    ale_games: int = field(default=10, metadata={"help": "games played on the real game (ALE)"})
    jax_games: int = field(default=64, metadata={"help": "games played on jaxatari (vmapped)"})
    max_steps: int = field(default=5000, metadata={"help": "agent steps per game at most (4 frames each)"})
    paddle_steps: int = field(default=8, metadata={"help": "k for the paddle's displacement after k equal actions"})
    seed: int = field(default=0, metadata={"help": "seed of the policies' actions and ALE's no-op starts"})
    out: str = field(default="runs/atari_fidelity", metadata={"help": "output folder"})
    progress: bool = field(default=True, metadata={"help": "progress bars"})

    def __post_init__(self):
        bad = [g for g in self.games if g not in GAMES]
        if bad or not self.games:
            raise ValueError(f"--games {list(self.games)}: allowed: {', '.join(GAMES)}")
        for name in ("ale_games", "jax_games", "max_steps", "paddle_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")


# ------------------------------------------------------------------------------- statistics
def motion_stats(ball_x: np.ndarray, ball_y: np.ndarray, live: np.ndarray, event: np.ndarray) -> dict:
    """Ball speed per agent step from positions ``[T, G]``: steps with the ball live at both ends,
    no scoring event between them and no reset-sized jump."""
    dx, dy = np.abs(np.diff(ball_x, axis=0)), np.abs(np.diff(ball_y, axis=0))
    ok = live[1:] & live[:-1] & ~event[1:] & (dx < JUMP) & (dy < JUMP)
    dx, dy = dx[ok], dy[ok]
    if dx.size == 0:
        return {"steps": 0}
    return {"steps": int(dx.size), "dx_mean": float(dx.mean()), "dy_mean": float(dy.mean()),
            "dx_p90": float(np.percentile(dx, 90)), "dy_p90": float(np.percentile(dy, 90)),
            "dx_max": float(dx.max()), "dy_max": float(dy.max())}


def paddle_stats(paddle: np.ndarray, action: np.ndarray, valid: np.ndarray, n_actions: int) -> dict:
    """Per action: the paddle's mean and mean-absolute displacement over the next agent step."""
    d = np.diff(paddle, axis=0)
    ok = valid[1:] & valid[:-1] & (np.abs(d) < JUMP)
    out = {}
    for a in range(n_actions):
        sel = ok & (action[:-1] == a)
        out[str(a)] = {"steps": int(sel.sum()), "mean": float(d[sel].mean()) if sel.any() else None,
                       "mean_abs": float(np.abs(d[sel]).mean()) if sel.any() else None}
    return out


def game_stats(length: np.ndarray, score: np.ndarray, over: np.ndarray) -> dict:
    return {"games": int(length.size), "finished": int(over.sum()), "length_mean": float(length.mean()),
            "length_std": float(length.std()), "score_mean": float(score.mean()), "score_std": float(score.std()),
            "lengths": length.tolist(), "scores": score.tolist()}


# ------------------------------------------------------------------------------------- ALE
def play_ale(game: str, cfg: FidelityConfig) -> dict:
    """Random games on the real game; positions from the RAM."""
    from cpjax.envs import make
    from cpjax.envs.atari_ram import POSITIONS

    env = make(game)
    params = dataclasses.replace(env.default_params, max_steps=cfg.max_steps)
    decode = POSITIONS[game]
    n_act = env.action_space.n
    rng = np.random.default_rng(cfg.seed)
    t_max = cfg.max_steps + 1
    rec = {k: np.zeros((t_max, cfg.ale_games), np.float32) for k in ("bx", "by", "pad", "live")}
    act = np.zeros((t_max, cfg.ale_games), np.int32)
    event = np.zeros((t_max, cfg.ale_games), bool)
    valid = np.zeros((t_max, cfg.ale_games), bool)
    length, score, over = (np.zeros(cfg.ale_games, np.int64), np.zeros(cfg.ale_games), np.zeros(cfg.ale_games, bool))
    axis = "paddle_y" if game == "pong" else "paddle_x"
    for g in tqdm(range(cfg.ale_games), desc=f"ALE {game}", disable=not cfg.progress):
        _, s = env.reset(jax.random.key(cfg.seed * 100_003 + g), params)
        for t in range(t_max):
            pos = decode(np.asarray(s.ram, np.float32))
            rec["bx"][t, g], rec["by"][t, g] = pos.ball_x, pos.ball_y
            rec["pad"][t, g], rec["live"][t, g] = getattr(pos, axis), pos.in_play
            valid[t, g] = True
            if t == t_max - 1:
                break
            a = int(rng.integers(n_act))
            act[t, g] = a
            _, s, r, done, info = env.step(None, s, a, params)
            score[g] += float(r)
            event[t + 1, g] = r != 0 or info["life_lost"]
            length[g] = t + 1
            if done:
                over[g] = not info["truncated"]
                break
    return {"games": game_stats(length, score, over),
            "ball": motion_stats(rec["bx"], rec["by"], (rec["live"] > 0.5) & valid, event),
            "paddle": paddle_stats(rec["pad"], act, valid, n_act),
            "paddle_run": paddle_run_ale(env, game, cfg)}


def paddle_run_ale(env, game: str, cfg: FidelityConfig) -> dict:
    """Displacement after k steps of one action from the serve position (the first frame)."""
    from cpjax.envs.atari_ram import POSITIONS

    params = dataclasses.replace(env.default_params, noop_max=0)
    axis = "paddle_y" if game == "pong" else "paddle_x"
    out = {}
    for a in range(env.action_space.n):
        _, s = env.reset(jax.random.key(0), params)
        start = float(getattr(POSITIONS[game](np.asarray(s.ram, np.float32)), axis))
        path = []
        for _ in range(cfg.paddle_steps):
            _, s, *_ = env.step(None, s, a, params)
            path.append(float(getattr(POSITIONS[game](np.asarray(s.ram, np.float32)), axis)) - start)
        out[str(a)] = path
    return out


# -------------------------------------------------------------------------------- jaxatari
def _jax_positions(game: str, state):
    if game == "pong":
        return state.ball_x, state.ball_y, state.player_y
    return state.ball_x, state.ball_y, state.player_x


def play_jax(game: str, cfg: FidelityConfig, policy_actions: np.ndarray | None = None) -> dict:
    """Random games on jaxatari, vmapped over games, one scan over agent steps."""
    from cpjax.envs.atari_sprites import make as make_jaxatari

    env = make_jaxatari(game)
    n_act = int(env.action_space().n)
    t_max = cfg.max_steps

    def agent_step(state, a):
        def frame(carry, _):
            st, rew, done = carry
            _, st2, r, d, _ = env.step(st, a)
            st = jax.tree.map(lambda x, y: jnp.where(done, x, y), st, st2)
            return (st, rew + jnp.where(done, 0.0, jnp.asarray(r, jnp.float32)), done | d), None

        (state, rew, done), _ = jax.lax.scan(frame, (state, jnp.float32(0.0), jnp.asarray(False)), None,
                                             length=FRAME_SKIP)
        return state, rew, done

    def one_game(key):
        k_reset, k_act = jax.random.split(key)
        _, state = env.reset(k_reset)
        actions = jax.random.randint(k_act, (t_max,), 0, n_act)

        def body(carry, a):
            state, over = carry
            bx, by, pad = _jax_positions(game, state)
            lives = getattr(state, "lives", jnp.int32(0))
            nstate, r, done = agent_step(state, a)
            nstate = jax.tree.map(lambda x, y: jnp.where(over, x, y), state, nstate)
            life_lost = getattr(nstate, "lives", jnp.int32(0)) < lives
            row = (bx.astype(jnp.float32), by.astype(jnp.float32), jnp.asarray(pad, jnp.float32), a,
                   jnp.where(over, 0.0, r), ~over, (r != 0) | life_lost)
            return (nstate, over | done), row

        (state, over), rows = jax.lax.scan(body, (state, jnp.asarray(False)), actions)
        return rows, over

    t0 = time.time()
    keys = jax.random.split(jax.random.key(cfg.seed + 7), cfg.jax_games)
    (bx, by, pad, act, rew, valid, event), over = jax.jit(jax.vmap(one_game))(keys)
    bx, by, pad, act, rew, valid, event, over = (np.asarray(x) for x in (bx, by, pad, act, rew, valid, event, over))
    t_of = lambda x: np.swapaxes(x, 0, 1)  # noqa: E731  [G, T] -> [T, G]
    event = np.concatenate([np.zeros_like(event[:, :1]), event[:, :-1]], 1)  # the event ends step t
    length = valid.sum(1)
    live = valid & (by > 0)
    res = {"games": game_stats(length, rew.sum(1), over),
           "ball": motion_stats(t_of(bx), t_of(by), t_of(live), t_of(event)),
           "paddle": paddle_stats(t_of(pad), t_of(act), t_of(valid), n_act),
           "paddle_run": paddle_run_jax(env, game, agent_step, n_act, cfg), "wall_s": time.time() - t0}
    return res


def paddle_run_jax(env, game: str, agent_step, n_act: int, cfg: FidelityConfig) -> dict:
    out = {}
    for a in range(n_act):
        _, s = env.reset(jax.random.key(0))
        start = float(_jax_positions(game, s)[2])
        path = []
        for _ in range(cfg.paddle_steps):
            s, _, _ = agent_step(s, jnp.int32(a))
            path.append(float(_jax_positions(game, s)[2]) - start)
        out[str(a)] = path
    return out


# ------------------------------------------------------------------------------------ table
def table(result: dict) -> str:
    lines = ["| game | backend | games (finished) | length (agent steps) | score | ball |Δx| / |Δy| per step (p90) "
             "| paddle |Δ| per step by action |", "|---|---|---|---|---|---|---|"]
    for game, res in result["games"].items():
        for backend in ("ale", "jaxatari"):
            r = res[backend]
            g, b = r["games"], r["ball"]
            ball = (f"{b['dx_mean']:.2f} / {b['dy_mean']:.2f} ({b['dx_p90']:.0f} / {b['dy_p90']:.0f})"
                    if b.get("steps") else "–")
            pad = ", ".join(f"{a}: {v['mean_abs']:.2f}" for a, v in r["paddle"].items() if v["mean_abs"] is not None)
            lines.append(f"| {game} | {backend} | {g['games']} ({g['finished']}) | {g['length_mean']:.0f} ± "
                         f"{g['length_std']:.0f} | {g['score_mean']:.1f} ± {g['score_std']:.1f} | {ball} | {pad} |")
    return "\n".join(lines) + "\n"


def fidelity_main(argv: list[str] | None = None) -> dict:
    """The ``cpjax atari-fidelity`` command."""
    cfg = parse(FidelityConfig, argv)
    out = ensure_writable(Path(cfg.out))
    result = {"config": dataclasses.asdict(cfg), "policy": "uniform random", "frame_skip": FRAME_SKIP, "games": {}}
    for game in cfg.games:
        t0 = time.time()
        ale = play_ale(game, cfg)
        ale["wall_s"] = time.time() - t0
        result["games"][game] = {"ale": ale, "jaxatari": play_jax(game, cfg)}
        atomic_write_text(out / "fidelity.json", json.dumps(json_safe(result), indent=1) + "\n")
    atomic_write_text(out / "fidelity.md", table(result))
    print(table(result), end="")
    print(f"written: {out}/fidelity.json, fidelity.md")
    return result
