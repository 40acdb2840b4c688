"""Ball and paddle positions of Atari Pong and Breakout decoded from the 128-byte RAM.

No emulator needed: these are ``jnp`` functions of a RAM vector ``[..., 128]`` (bytes as floats, so
a learned RAM model's predictions decode the same way), used by the divergences T = p·dist of
``cpjax.divergences`` and by ``cpjax.envs.atari``.

Byte indices are AtariARI's annotations (Anand et al. 2019): Pong ``player_y 51, player_x 46,
ball_x 49, ball_y 54, enemy_y 50``; Breakout ``ball_x 99, ball_y 101, player_x 72``.  The velocity
bytes (Pong 58, Breakout 103) are not in AtariARI; we found them by correlating every byte with the
ball's displacement.  The offsets turn bytes into the centre of the object on ALE's 210×160 screen
(x right, y down); all were measured against ale-py frames (``tests/test_atari.py`` checks them):

* Pong: ball centre ``(ram[49] - 48.5, ram[54] - 12.5)``; the agent's (right, green) paddle centre
  ``(ram[46] - 46.5, ram[51] - 6.5)`` (``ram[46]`` is always 188: x = 141.5); ``int8(ram[58]) < 0``
  while the ball moves right, toward the agent.
* Breakout: ball centre ``(ram[99] - 48.5, ram[101] + 10.5)``; paddle centre
  ``(ram[72] - 39.5, 190.5)`` (16 px wide, rows 189-192); ``int8(ram[103]) > 0`` while the ball
  falls.

A ball out of play (between points, before a serve) has ``ball_y == 0`` in both games.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from cpjax.types import Array

RAM_SIZE = 128

PONG_BALL_X, PONG_BALL_Y, PONG_BALL_VX = 49, 54, 58
PONG_PLAYER_X, PONG_PLAYER_Y, PONG_ENEMY_Y = 46, 51, 50
BREAKOUT_BALL_X, BREAKOUT_BALL_Y, BREAKOUT_BALL_VY = 99, 101, 103
BREAKOUT_PLAYER_X = 72

# byte -> screen-pixel centre offsets (measured against frames, see the module docstring)
PONG_BALL_OFFSET = (-48.5, -12.5)
PONG_PADDLE_OFFSET = (-46.5, -6.5)
PONG_ENEMY_Y_OFFSET = -7.5
BREAKOUT_BALL_OFFSET = (-48.5, 10.5)
BREAKOUT_PADDLE_X_OFFSET = -39.5
BREAKOUT_PADDLE_Y = 190.5


class Positions(NamedTuple):
    """Decoded objects, each ``[...]`` float32, in screen pixels (x right, y down)."""

    ball_x: Array
    ball_y: Array
    paddle_x: Array  # the agent's paddle centre
    paddle_y: Array
    toward: Array  # 1.0 while the ball moves toward the agent's side (right in Pong, down in Breakout)
    in_play: Array  # 1.0 while a ball is on the field (its y byte is not 0)


def signed_byte(b: Array) -> Array:
    """A byte ``0..255`` read as int8 ``-128..127`` (floats in, floats out)."""
    return jnp.where(b >= 127.5, b - 256.0, b)


def pong_positions(ram: Array) -> Positions:
    """Ball and agent-paddle positions in Pong.

    Args:
      ram: ``[..., 128]`` RAM bytes (any float or int dtype).
    Returns:
      ``Positions`` of shape ``[...]``.
    """
    ram = jnp.asarray(ram, jnp.float32)
    ball_y_byte = ram[..., PONG_BALL_Y]
    return Positions(
        ball_x=ram[..., PONG_BALL_X] + PONG_BALL_OFFSET[0],
        ball_y=ball_y_byte + PONG_BALL_OFFSET[1],
        paddle_x=ram[..., PONG_PLAYER_X] + PONG_PADDLE_OFFSET[0],
        paddle_y=ram[..., PONG_PLAYER_Y] + PONG_PADDLE_OFFSET[1],
        toward=(signed_byte(ram[..., PONG_BALL_VX]) < 0).astype(jnp.float32),
        in_play=(ball_y_byte > 0.5).astype(jnp.float32),
    )


def breakout_positions(ram: Array) -> Positions:
    """Ball and paddle positions in Breakout.

    Args:
      ram: ``[..., 128]`` RAM bytes (any float or int dtype).
    Returns:
      ``Positions`` of shape ``[...]``.
    """
    ram = jnp.asarray(ram, jnp.float32)
    ball_y_byte = ram[..., BREAKOUT_BALL_Y]
    return Positions(
        ball_x=ram[..., BREAKOUT_BALL_X] + BREAKOUT_BALL_OFFSET[0],
        ball_y=ball_y_byte + BREAKOUT_BALL_OFFSET[1],
        paddle_x=ram[..., BREAKOUT_PLAYER_X] + BREAKOUT_PADDLE_X_OFFSET,
        paddle_y=jnp.full_like(ball_y_byte, BREAKOUT_PADDLE_Y),
        toward=(signed_byte(ram[..., BREAKOUT_BALL_VY]) > 0).astype(jnp.float32),
        in_play=(ball_y_byte > 0.5).astype(jnp.float32),
    )


POSITIONS = {"pong": pong_positions, "breakout": breakout_positions}
