"""``cpjax atari-fidelity``: how faithful jaxatari's Pong and Breakout are to the real games.

The same policy plays both: the real game (ale-py, :class:`cpjax.envs.atari.AtariEnv`, positions
decoded from the RAM by ``cpjax.envs.atari_ram``) and jaxatari's JAX port (the synthetic RAM of
``cpjax.envs.jaxatari_fork``, decoded the same way; ``jit`` + ``vmap`` over games, one
``lax.scan`` over agent steps), both with frame skip 4
(one agent step = 4 frames of the same action).  Measured per game and pooled:

* episode length (agent steps to game over, capped at ``--max-steps``) and score (the return:
  Pong's point difference, Breakout's bricks' points);
* ball speed: ``|Δx|``, ``|Δy|`` of the ball per agent step, over steps with the ball in play at
  both ends and no point or life lost between them (so resets do not count);
* paddle dynamics: the agent's paddle displacement per agent step for each action (Pong: its y,
  Breakout: its x), mean and mean absolute, and the displacement after k steps of the same action
  from rest (how fast the paddle reaches the ball);

under a uniformly random policy, or the victim's greedy policy (``--victim``; it reads the real
game's frames on both, so on the fork it plays only as well as the frames transfer).  Both sides
go through cpjax's envs (``AtariEnv`` and ``cpjax.envs.jaxatari_fork``): the same preprocessing
and the same RAM decoding.  Positions are screen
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
from cpjax.config import flag, parse
from cpjax.protocol.runs import check_results, json_safe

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
    victim: str = field(default="", metadata={"help": "play the victim (checkpoint or module:factory, greedy) "
                                                     "instead of the random policy (one game: --games)"})
    out: str = field(default="runs/atari_fidelity", metadata={"help": "output folder"})
    overwrite: bool = field(default=False, metadata={"help": "replace the results of an earlier run in --out (committed ones included)"})
    progress: bool = field(default=True, metadata={"help": "progress bars"})

    def __post_init__(self):
        bad = [g for g in self.games if g not in GAMES]
        if bad or not self.games:
            raise ValueError(f"--games {list(self.games)}: allowed: {', '.join(GAMES)}")
        if self.victim and len(self.games) != 1:
            raise ValueError(f"--victim plays one game: pass --games pong or --games breakout, got {list(self.games)}")
        for name in ("ale_games", "jax_games", "max_steps", "paddle_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag(self, name)} must be >= 1, got {getattr(self, name)}")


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


# ------------------------------------------------------------------------------------ games
def _axis(game: str) -> str:
    return "paddle_y" if game == "pong" else "paddle_x"


def play_ale(game: str, cfg: FidelityConfig, victim=None) -> dict:
    """Games on the real game (``victim``: ``(policy, params)`` greedy, else uniformly random);
    positions from the RAM."""
    from cpjax.envs import make
    from cpjax.envs.atari_ram import POSITIONS

    env = make(game)
    params = dataclasses.replace(env.default_params, max_steps=cfg.max_steps)
    decode, axis = POSITIONS[game], _axis(game)
    n_act = env.action_space.n
    rng = np.random.default_rng(cfg.seed)
    act_fn = None if victim is None else jax.jit(lambda o: victim[0].act(victim[1], o))
    t_max = cfg.max_steps + 1
    rec = {k: np.zeros((t_max, cfg.ale_games), np.float32) for k in ("bx", "by", "pad", "live")}
    act = np.zeros((t_max, cfg.ale_games), np.int32)
    event = np.zeros((t_max, cfg.ale_games), bool)
    valid = np.zeros((t_max, cfg.ale_games), bool)
    length, score, over = (np.zeros(cfg.ale_games, np.int64), np.zeros(cfg.ale_games), np.zeros(cfg.ale_games, bool))
    for g in tqdm(range(cfg.ale_games), desc=f"ALE {game}", disable=not cfg.progress):
        obs, s = env.reset(jax.random.key(cfg.seed * 100_003 + g), params)
        for t in range(t_max):
            pos = decode(np.asarray(s.ram, np.float32))
            rec["bx"][t, g], rec["by"][t, g] = pos.ball_x, pos.ball_y
            rec["pad"][t, g], rec["live"][t, g] = getattr(pos, axis), pos.in_play
            valid[t, g] = True
            if t == t_max - 1:
                break
            a = int(rng.integers(n_act)) if act_fn is None else int(act_fn(obs))
            act[t, g] = a
            obs, s, r, done, info = env.step(None, s, a, params)
            score[g] += float(r)
            event[t + 1, g] = r != 0 or info["life_lost"]
            length[g] = t + 1
            if done:
                over[g] = not info["truncated"]
                break
    return {"games": game_stats(length, score, over),
            "ball": motion_stats(rec["bx"], rec["by"], (rec["live"] > 0.5) & valid, event),
            "paddle": paddle_stats(rec["pad"], act, valid, n_act),
            "paddle_run": paddle_run(env, game, cfg, env.step)}


def play_jax(game: str, cfg: FidelityConfig, victim=None) -> dict:
    """The same on jaxatari's fork (``cpjax.envs.jaxatari_fork``, the same preprocessing and RAM
    decoding): ``vmap`` over games, one ``lax.scan`` over agent steps, a game frozen once over."""
    from cpjax.envs import make
    from cpjax.envs.atari_ram import POSITIONS

    env = make(f"{game}-jax")
    params = dataclasses.replace(env.default_params, max_steps=cfg.max_steps)
    decode, axis = POSITIONS[game], _axis(game)
    n_act = env.action_space.n

    def one_game(key):
        k_reset, k_act = jax.random.split(key)
        obs, state = env.reset(k_reset, params)

        def body(carry, k):
            obs, state, over, finished = carry
            pos = decode(obs[-128:])
            a = jax.random.randint(k, (), 0, n_act) if victim is None else victim[0].act(victim[1], obs).astype(jnp.int32)
            nobs, nstate, r, done, info = env.step(None, state, a, params)
            keep = lambda x, y: jnp.where(over, x, y)  # noqa: E731
            row = (pos.ball_x, pos.ball_y, getattr(pos, axis), pos.in_play, a, jnp.where(over, 0.0, r), ~over,
                   (r != 0) | info["life_lost"])
            finished = finished | (~over & done & ~info["truncated"])  # game over, not the step cap
            return (keep(obs, nobs), jax.tree.map(keep, state, nstate), over | done, finished), row

        init = (obs, state, jnp.asarray(False), jnp.asarray(False))
        (*_, finished), rows = jax.lax.scan(body, init, jax.random.split(k_act, cfg.max_steps))
        return rows, finished

    t0 = time.time()
    keys = jax.random.split(jax.random.key(cfg.seed + 7), cfg.jax_games)
    rows, over = jax.jit(jax.vmap(one_game))(keys)
    bx, by, pad, live, act, rew, valid, event = (np.swapaxes(np.asarray(x), 0, 1) for x in rows)  # [T, G]
    event = np.concatenate([np.zeros_like(event[:1]), event[:-1]], 0)  # the step t -> t+1's event, at t+1
    return {"games": game_stats(valid.sum(0), rew.sum(0), np.asarray(over)),
            "ball": motion_stats(bx, by, (live > 0.5) & valid, event),
            "paddle": paddle_stats(pad, act, valid, n_act),
            "paddle_run": paddle_run(env, game, cfg, jax.jit(env.step)), "wall_s": time.time() - t0}


def paddle_run(env, game: str, cfg: FidelityConfig, step) -> dict:
    """Per action: the paddle's displacement after 1..k steps of it from the serve (no no-ops)."""
    from cpjax.envs.atari_ram import POSITIONS

    params = dataclasses.replace(env.default_params, noop_max=0)
    where = lambda obs: float(getattr(POSITIONS[game](np.asarray(obs)[-128:]), _axis(game)))  # noqa: E731
    out = {}
    for a in range(env.action_space.n):
        obs, s = env.reset(jax.random.key(0), params)
        start, path = where(obs), []
        for _ in range(cfg.paddle_steps):
            obs, s, *_ = step(None, s, jnp.int32(a), params)
            path.append(where(obs) - start)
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
    out = Path(cfg.out)
    check_results([out / "fidelity.json", out / "fidelity.md"], cfg.overwrite)  # before any work
    policy = f"the victim {cfg.victim}, greedy" if cfg.victim else "uniform random"
    result = {"config": dataclasses.asdict(cfg), "policy": policy, "frame_skip": FRAME_SKIP, "games": {}}
    for game in cfg.games:
        victim = None
        if cfg.victim:
            from cpjax import zoo
            from cpjax.envs import make

            victim = zoo.load_any_victim(cfg.victim, game, make(game))[:2]
        t0 = time.time()
        ale = play_ale(game, cfg, victim)
        ale["wall_s"] = time.time() - t0
        result["games"][game] = {"ale": ale, "jaxatari": play_jax(game, cfg, victim)}
        atomic_write_text(out / "fidelity.json", json.dumps(json_safe(result), indent=1, allow_nan=False) + "\n")
    atomic_write_text(out / "fidelity.md", table(result))
    print(table(result), end="")
    print(f"written: {out}/fidelity.json, fidelity.md")
    return result
