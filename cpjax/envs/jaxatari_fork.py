"""jaxatari's Pong and Breakout behind the ``Env`` protocol, jittable: the JAX fork for scale.

The same interface and preprocessing as the real games (:class:`cpjax.envs.atari.AtariEnv`): frame
skip 4 with the last two frames max-pooled, grayscale (ITU-R 601 luma of jaxatari's RGB render,
the weights ALE's grayscale screen uses), rows 34..193 pooled 2×2 to 80×80 in [0, 1], 4 stacked
frames, 0..30 no-op frames at reset drawn from the key, the minimal action set, raw score changes
as rewards, ``points`` for the attack studies' short episodes.  Because it is pure JAX, forks
are a ``vmap`` of the state (``cpjax.models.dynamics.SimulatorPredictor`` scores every CP sequence
on the fork in one batched call) and whole studies run under ``jit``.

The observation's last 128 entries are a *synthetic RAM*: zeros except the bytes that
``cpjax.envs.atari_ram`` decodes (ball, agent paddle, the ball's direction), written from
jaxatari's state with the real game's byte offsets, so the divergences ``T = p·dist`` of
``cpjax.divergences`` read the fork exactly as they read the real game.  Positions are centres
in screen pixels: jaxatari stores top-left corners (ball 2×4, Pong paddle 4×16, Breakout paddle
16×4), checked against its renders (``tests/test_atari_fork.py``).

What does not transfer is measured by ``cpjax atari-fidelity`` (README, "Atari"): jaxatari is a
re-implementation, not the game, and its frames are drawn with cpjax's flat-colour sprites
(``cpjax.envs.atari_sprites``), so a victim trained on the real game's frames sees other pixels.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from cpjax.envs import atari_ram as ar
from cpjax.envs.atari import (CROP_TOP, FRAME_SIZE, GAMES, OBS_DIM, OBS_HIGH, OBS_LOW, STACK, AtariParams, check_args,
                              observation)
from cpjax.types import DiscreteSpace, PRNGKey, StepResult

LUMA = (0.299, 0.587, 0.114)
# top-left corner -> centre, in pixels (sizes from jaxatari's constants)
BALL_CENTRE = (0.5, 1.5)
PONG_PADDLE_CENTRE = (1.5, 7.5)
BREAKOUT_PADDLE_CENTRE_X = 7.5


@flax.struct.dataclass
class ForkState:
    """One moment of a jaxatari game plus the wrapper's frame stack and counters."""

    game: object  # jaxatari's state pytree (its PRNG key inside)
    frames: jax.Array  # [4, 80, 80] uint8
    t: jax.Array  # int32 agent steps since reset
    points: jax.Array  # int32 points scored (Pong, either side) / lives lost (Breakout)
    over: jax.Array  # bool game over


def gray_frame(rgb: jax.Array) -> jax.Array:
    """``[210, 160, 3]`` RGB -> ``[80, 80]`` uint8: luma, rows 34..193, 2×2 mean (as ``atari.preprocess``)."""
    g = rgb.astype(jnp.float32) @ jnp.asarray(LUMA, jnp.float32)
    g = jnp.rint(g)
    field = g[CROP_TOP:CROP_TOP + 2 * FRAME_SIZE]
    return jnp.rint(field.reshape(FRAME_SIZE, 2, FRAME_SIZE, 2).mean((1, 3))).astype(jnp.uint8)


class JaxAtariEnv:
    """jaxatari Pong or Breakout with the real games' preprocessing; ``jittable``.

    Args:
      game: ``"pong"`` or ``"breakout"``.
      frame_skip: frames per agent step (>= 2).
      points: ``default_params.points`` (0: whole games).
    Hashed and compared by identity (it holds jaxatari's env), so it is a static ``jit`` argument.
    """

    jittable = True

    def __init__(self, game: str = "pong", frame_skip: int = 4, points: int = 0):
        check_args(game, frame_skip, points)
        from cpjax.envs.atari_sprites import make as make_jaxatari

        self.game, self.frame_skip, self.points = game, int(frame_skip), int(points)
        self.name = f"{game}-jax"
        self.env = make_jaxatari(game)
        self.action_space = DiscreteSpace(int(self.env.action_space().n))
        if self.action_space.n != GAMES[game].num_actions:
            raise RuntimeError(f"jaxatari {game} has {self.action_space.n} actions, ALE's minimal set {GAMES[game].num_actions}")
        self.obs_dim = OBS_DIM
        self.obs_low, self.obs_high = OBS_LOW, OBS_HIGH

    @property
    def default_params(self) -> AtariParams:
        return AtariParams(points=self.points)

    # ------------------------------------------------------------------------------ helpers
    def ram(self, g) -> jax.Array:
        """The synthetic RAM ``[128]`` float32: the bytes ``atari_ram`` decodes, from jaxatari's state."""
        ram = jnp.zeros((ar.RAM_SIZE,), jnp.float32)
        bx = g.ball_x.astype(jnp.float32) + BALL_CENTRE[0]
        by = g.ball_y.astype(jnp.float32) + BALL_CENTRE[1]
        if self.game == "pong":
            px = jnp.float32(self.env.consts.PLAYER_X + PONG_PADDLE_CENTRE[0])
            py = g.player_y.astype(jnp.float32) + PONG_PADDLE_CENTRE[1]
            toward = g.ball_vel_x > 0  # moving right, to the agent
            ram = ram.at[ar.PONG_BALL_X].set(bx - ar.PONG_BALL_OFFSET[0])
            ram = ram.at[ar.PONG_BALL_Y].set(by - ar.PONG_BALL_OFFSET[1])
            ram = ram.at[ar.PONG_PLAYER_X].set(px - ar.PONG_PADDLE_OFFSET[0])
            ram = ram.at[ar.PONG_PLAYER_Y].set(py - ar.PONG_PADDLE_OFFSET[1])
            return ram.at[ar.PONG_BALL_VX].set(jnp.where(toward, 255.0, 1.0))  # int8 < 0: toward
        px = g.player_x.astype(jnp.float32) + BREAKOUT_PADDLE_CENTRE_X
        falling = g.ball_vel_y > 0
        ram = ram.at[ar.BREAKOUT_BALL_X].set(bx - ar.BREAKOUT_BALL_OFFSET[0])
        ram = ram.at[ar.BREAKOUT_BALL_Y].set(by - ar.BREAKOUT_BALL_OFFSET[1])
        ram = ram.at[ar.BREAKOUT_PLAYER_X].set(px - ar.BREAKOUT_PADDLE_X_OFFSET)
        return ram.at[ar.BREAKOUT_BALL_VY].set(jnp.where(falling, 1.0, 255.0))

    def _lives(self, g) -> jax.Array:
        return jnp.asarray(getattr(g, "lives", 0), jnp.int32)

    def _frame(self, g) -> jax.Array:
        return gray_frame(self.env.render(g))

    # ---------------------------------------------------------------------------------- api
    def reset(self, key: PRNGKey, params: AtariParams):
        k_game, k_noop = jax.random.split(key)
        _, g = self.env.reset(k_game)
        noops = jax.random.randint(k_noop, (), 0, jnp.asarray(params.noop_max) + 1)
        g = jax.lax.fori_loop(0, noops, lambda _, s: self.env.step(s, jnp.int32(0))[1], g)
        frames = jnp.repeat(self._frame(g)[None], STACK, 0)
        state = ForkState(game=g, frames=frames, t=jnp.int32(0), points=jnp.int32(0), over=jnp.asarray(False))
        return self.observe(state, params), state

    def step(self, key: PRNGKey, state: ForkState, action, params: AtariParams) -> StepResult:
        del key  # jaxatari's own key lives in its state
        a = jnp.asarray(action, jnp.int32)
        lives0 = self._lives(state.game)

        def frame(carry, i):
            g, rew, over, last = carry
            _, g2, r, d, _ = self.env.step(g, a)
            g = jax.tree.map(lambda x, y: jnp.where(over, x, y), g, g2)
            rew = rew + jnp.where(over, 0.0, jnp.asarray(r, jnp.float32))
            over = over | d
            seen = jnp.where(i >= self.frame_skip - 2, 1, 0)
            img = jax.lax.cond(seen > 0, lambda: self._frame(g), lambda: jnp.zeros((FRAME_SIZE, FRAME_SIZE), jnp.uint8))
            last = jnp.where(seen > 0, jnp.stack([last[1], img]), last)
            return (g, rew, over, last), None

        empty = jnp.zeros((2, FRAME_SIZE, FRAME_SIZE), jnp.uint8)
        (g, reward, over, last), _ = jax.lax.scan(frame, (state.game, jnp.float32(0.0), state.over, empty),
                                                  jnp.arange(self.frame_skip))
        frame_new = jnp.maximum(last[0], last[1])
        frames = jnp.concatenate([state.frames[1:], frame_new[None]], 0)
        life_lost = self._lives(g) < lives0
        scored = (reward != 0.0) if self.game == "pong" else life_lost
        points = state.points + scored.astype(jnp.int32)
        t = state.t + 1
        ended = over | ((params.points > 0) & (points >= params.points))
        truncated = (t >= params.max_steps) & ~ended
        failed = (reward < 0.0) if self.game == "pong" else life_lost
        new = ForkState(game=g, frames=frames, t=t, points=points, over=over)
        info = {"truncated": truncated, "crashed": ended & failed, "life_lost": life_lost, "lives": self._lives(g)}
        return StepResult(self.observe(new, params), new, reward, ended | truncated, info)

    def observe(self, state: ForkState, params: AtariParams) -> jax.Array:
        del params
        return observation(state.frames, self.ram(state.game))
