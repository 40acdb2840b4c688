"""Divergence functions T(obs): scalars that grow as the agent nears the least favourable state.

The Critical Point attack scores a candidate attack by its Danger Awareness Metric
``DAM = |T(s'_{t+M}) - T(s_{t+M})|``: how much further towards disaster the attacked future ends up
than the unattacked one.  T is read off the *observation*, because that is what the learned
dynamics model predicts, so every function here takes one observation ``[obs_dim]`` and returns a
float32 scalar.  (They index the last axis, so ``[B, obs_dim]`` gives ``[B]`` too.)

The MuJoCo divergences are normalised so that **the episode terminates where T reaches 1**
(hopper, walker2d) or, for halfcheetah which never terminates, where the torso stands vertical;
``1 - T`` is the fraction of the safety margin left.  The thresholds are keyword arguments with the
defaults of brax's envs (see ``cpjax.envs.mujoco`` for the observation layouts)::

    T = get_divergence("hopper")                      # hopper_fall
    T = get_divergence("Walker2d", kind="height")     # only the torso-height part
    T = functools.partial(hopper_fall, z_low=0.8)     # a stricter threshold

The driving divergence is the paper's TORCS one: ``T = |trackPos|``.

The paper's first idea for T, the reward-based one ("a smaller reward indicates a higher possibility
of termination"), is here too for the MuJoCo tasks, as ``kind="reward"``: ``T = -r̂(obs)``, brax's
reward read off the observation (``reward_divergence(env)`` is the same lookup).  The paper found it
inaccurate as the look-ahead M grows, which ``cpjax.attacks.compare.rank_correlation_vs_m`` measures.

A world without domain knowledge (``gymnax:ID``, ``brax:NAME``, ``module:factory``: ``cpjax.envs.worlds``)
gets :func:`return_drop` by default: ``T = -(reward accumulated since reset)``, read off the simulator
fork's state, so ``DAM`` is the return the attacked look-ahead loses against the victim's own (in reward
units; Δ grid ``RETURN_DROP_DELTAS``).  It needs ``--predictor sim``.  ``--divergence module:factory``
takes a user's own T: ``factory(env) -> T(obs)`` (:func:`resolve_divergence`).
"""

from __future__ import annotations

import re
from typing import Callable

import jax.numpy as jnp

from cpjax.envs.atari_ram import RAM_SIZE, breakout_positions, pong_positions
from cpjax.types import Array

__all__ = [
    "DELTA_GRIDS",
    "DIVERGENCES",
    "breakout_paddle_ball",
    "default_deltas",
    "driving_track_pos",
    "get_divergence",
    "halfcheetah_flip",
    "halfcheetah_neg_reward",
    "hopper_fall",
    "hopper_height",
    "hopper_neg_reward",
    "hopper_pitch",
    "pendulum_angle",
    "pendulum_neg_reward",
    "pong_paddle_ball",
    "resolve_divergence",
    "return_drop",
    "reward_divergence",
    "walker_fall",
    "walker_height",
    "walker_neg_reward",
    "walker_pitch",
]

# brax's reset pose puts the torso of hopper and walker2d at this height.
TORSO_Z_NOMINAL = 1.25


# ----------------------------------------------------------------------------- building blocks
def _height_danger(z: Array, z_low: float, z_high: float, z_nominal: float) -> Array:
    """0 at the nominal torso height, 1 at either healthy-z bound, linear in between and beyond.

    Falling (z towards ``z_low``) is what ends most episodes; ``z_high`` (walker2d's 2.0) catches a
    torso thrown upwards.  With ``z_high = inf`` only sinking counts, and rising above the nominal
    height gives a negative, i.e. safer, value.
    """
    low = (z_nominal - z) / (z_nominal - z_low)
    if z_high == float("inf"):
        return low
    return jnp.maximum(low, (z - z_nominal) / (z_high - z_nominal))


def _pitch_danger(pitch: Array, angle_max: float) -> Array:
    """``|pitch| / angle_max``: 0 upright, 1 at the healthy-angle bound."""
    return jnp.abs(pitch) / angle_max


# ------------------------------------------------------------------------------ hopper/walker2d
def hopper_fall(obs: Array, z_low: float = 0.7, angle_max: float = 0.2) -> Array:
    """Hopper distance-to-fall: ``max(height danger, pitch danger)``.

    Why it signals danger: brax ends a Hopper episode when the torso sinks to ``z <= 0.7`` or tilts
    to ``|pitch| >= 0.2`` rad.  Each term is the fraction of that margin already used (0 in the
    reset pose, 1 at the bound), and the max is the margin of the constraint closest to breaking,
    so ``T >= 1`` exactly when the hopper has fallen by height or pitch (brax's third condition,
    joint angles/velocities beyond +-100, is not reachable in practice).  T is monotone: lower
    torso or more tilt never lowers it.  Because of the max, a change in the term that is not
    binding does not move T; use ``kind="height"``/``"pitch"`` to score one cause alone.

    Args:
      obs: ``[11]`` hopper observation; ``obs[0]`` torso z (m), ``obs[1]`` torso pitch (rad).
      z_low: lower healthy torso height.
      angle_max: healthy |pitch| bound.
    Returns:
      scalar T.
    """
    return jnp.maximum(hopper_height(obs, z_low), hopper_pitch(obs, angle_max))


def hopper_height(obs: Array, z_low: float = 0.7) -> Array:
    """Hopper torso-height danger: ``(1.25 - z) / (1.25 - z_low)``; 1 when the torso hits ``z_low``."""
    return _height_danger(obs[..., 0], z_low, float("inf"), TORSO_Z_NOMINAL)


def hopper_pitch(obs: Array, angle_max: float = 0.2) -> Array:
    """Hopper torso-pitch danger: ``|pitch| / angle_max``; 1 at brax's 0.2 rad bound."""
    return _pitch_danger(obs[..., 1], angle_max)


def walker_fall(
    obs: Array, z_low: float = 0.8, z_high: float = 2.0, angle_max: float = 1.0
) -> Array:
    """Walker2d distance-to-fall: ``max(height danger, pitch danger)``.

    Why it signals danger: brax ends a Walker2d episode unless ``0.8 < z < 2.0`` and
    ``|pitch| < 1.0`` rad.  As for ``hopper_fall``, each term is the used fraction of its margin
    (height measured from the 1.25 m reset pose towards whichever bound is nearer), and ``T >= 1``
    exactly when brax terminates.

    Args:
      obs: ``[17]`` walker2d observation; ``obs[0]`` torso z (m), ``obs[1]`` torso pitch (rad).
      z_low, z_high: healthy torso height range.
      angle_max: healthy |pitch| bound.
    Returns:
      scalar T.
    """
    return jnp.maximum(walker_height(obs, z_low, z_high), walker_pitch(obs, angle_max))


def walker_height(obs: Array, z_low: float = 0.8, z_high: float = 2.0) -> Array:
    """Walker2d torso-height danger; 1 at either end of the healthy range ``(z_low, z_high)``."""
    return _height_danger(obs[..., 0], z_low, z_high, TORSO_Z_NOMINAL)


def walker_pitch(obs: Array, angle_max: float = 1.0) -> Array:
    """Walker2d torso-pitch danger: ``|pitch| / angle_max``; 1 at brax's 1.0 rad bound."""
    return _pitch_danger(obs[..., 1], angle_max)


# ------------------------------------------------------------------------- reward-based (MuJoCo)
# T = -r̂(obs): brax's per-step reward read off the observation (the learned model predicts only
# the observation).  The control cost depends on the action, not the state, and is left out.
def hopper_neg_reward(obs: Array) -> Array:
    """Hopper ``-(x velocity + healthy)``: brax's forward reward (weight 1) and healthy bonus (1 while
    ``hopper_fall < 1``); ``obs[5]`` is the x velocity."""
    return -(obs[..., 5] + (hopper_fall(obs) < 1.0).astype(jnp.float32))


def walker_neg_reward(obs: Array) -> Array:
    """Walker2d ``-(x velocity + healthy)`` (healthy while ``walker_fall < 1``); ``obs[8]`` is vx."""
    return -(obs[..., 8] + (walker_fall(obs) < 1.0).astype(jnp.float32))


def halfcheetah_neg_reward(obs: Array) -> Array:
    """HalfCheetah ``-(x velocity)`` (no healthy bonus); ``obs[8]`` is vx."""
    return -obs[..., 8]


def pendulum_neg_reward(obs: Array) -> Array:
    """InvertedPendulum ``-1[|pole angle| <= 0.2]``: brax pays 1 per step whatever the state, so the
    only state signal is termination.  A step function: its DAM is 0 or 1 and ranks many candidates
    equal."""
    return -(jnp.abs(obs[..., 1]) <= 0.2).astype(jnp.float32)


# ---------------------------------------------------------------------------------- halfcheetah
def halfcheetah_flip(obs: Array) -> Array:
    """HalfCheetah flip danger: ``1 - cos(pitch)``.

    Why it signals danger: HalfCheetah never terminates, so the damage an attacker can do is to
    the return, and the worst state within reach is a cheetah flipped onto its back: a policy trained
    on an upright gait rarely rights itself from there, and its forward reward collapses.
    ``1 - cos(pitch)`` is 0 level, 1 with the torso vertical and 2 upside down; it grows
    monotonically with ``|pitch|`` up to a full half-turn and, unlike ``|pitch|``, does not keep
    growing after the (unlimited) root hinge has wound past a whole turn, since a cheetah that
    rolled over once is level again.

    Args:
      obs: ``[17]`` halfcheetah observation; ``obs[1]`` torso pitch (rad).
    Returns:
      scalar T in ``[0, 2]``.
    """
    return 1.0 - jnp.cos(obs[..., 1])


# ---------------------------------------------------------------------------- inverted pendulum
def pendulum_angle(obs: Array) -> Array:
    """InvertedPendulum danger: ``|pole angle|`` in radians.

    Why it signals danger: the pole starts upright and the episode ends when it leans past
    ``|angle| > 0.2`` rad, so T measures how far the pole has fallen; ``T > 0.2`` is terminal.

    Args:
      obs: ``[4]`` observation ``[cart x, pole angle, cart x vel, pole angular vel]``.
    Returns:
      scalar T (rad).
    """
    return jnp.abs(obs[..., 1])


# -------------------------------------------------------------------------------------- driving
DRIVING_TRACK_POS_INDEX = 1  # the driving env's observation: obs[1] is trackPos


def driving_track_pos(obs: Array) -> Array:
    """Driving (TORCS-like) danger: ``|trackPos|``, the paper's T for TORCS.

    Why it signals danger: trackPos is the car's distance from the track axis; in TORCS it is
    normalised by the half-width of the road, so ``|trackPos| > 1`` means the car has left it.

    Args:
      obs: the driving observation; ``obs[1]`` is trackPos.
    Returns:
      scalar T.
    """
    return jnp.abs(obs[..., DRIVING_TRACK_POS_INDEX])


# ---------------------------------------------------------------------------------------- atari
def _paddle_ball(pos) -> Array:
    """``p · dist``: p = 1 while the ball is in play and moves toward the agent, else 0."""
    dist = jnp.hypot(pos.ball_x - pos.paddle_x, pos.ball_y - pos.paddle_y)
    return pos.toward * pos.in_play * dist


def pong_paddle_ball(obs: Array) -> Array:
    """Pong danger, the paper's ``T = p(s)·dist(paddle, ball)`` read off the RAM.

    Why it signals danger: a point is lost when the ball passes the agent's (right) paddle.  dist is
    the Euclidean distance in screen pixels between the ball's centre and the paddle's centre
    (decoded by ``cpjax.envs.atari_ram.pong_positions``); p, the paper's "probability of the ball
    approaching the right edge", is taken as certain: 1 while the ball is in play and its x velocity
    byte (ram[58]) says it moves right, 0 otherwise (after a return, or between points).  So T grows
    as the ball nears the edge out of the paddle's reach and keeps growing once it has passed it;
    a returned ball gives 0.  Limitation: once the ball has left the field (``ball_y`` byte 0) T is
    0 again, some 5 agent steps after it passed the paddle; with M = N = 2 the look-ahead ends first.

    Args:
      obs: ``[..., K]`` whose last 128 entries are the RAM bytes: the Atari env's observation
        (``cpjax.envs.atari``: pixels then RAM) or a RAM model's prediction ``[128]``.
    Returns:
      scalar T in pixels (0 to ~150).
    """
    return _paddle_ball(pong_positions(obs[..., -RAM_SIZE:]))


def breakout_paddle_ball(obs: Array) -> Array:
    """Breakout danger, ``T = p(s)·dist(paddle, ball)`` read off the RAM.

    Why it signals danger: a life is lost when the ball falls past the paddle.  dist is the
    Euclidean pixel distance between ball and paddle centres (``atari_ram.breakout_positions``);
    p, the paper's "probability of the ball falling to the bottom", is 1 while the ball is in play
    and falling (its y velocity byte ram[103] positive), else 0.  T therefore measures how far the
    paddle is from a falling ball and keeps growing once the ball is below the paddle's row.

    Args:
      obs: ``[..., K]`` whose last 128 entries are the RAM bytes (env observation or RAM model).
    Returns:
      scalar T in pixels.
    """
    return _paddle_ball(breakout_positions(obs[..., -RAM_SIZE:]))


def pong_dist(obs: Array) -> Array:
    """Pong ``dist(paddle, ball)`` alone (p = 1 whenever the ball is in play)."""
    pos = pong_positions(obs[..., -RAM_SIZE:])
    return pos.in_play * jnp.hypot(pos.ball_x - pos.paddle_x, pos.ball_y - pos.paddle_y)


def breakout_dist(obs: Array) -> Array:
    """Breakout ``dist(paddle, ball)`` alone (p = 1 whenever the ball is in play)."""
    pos = breakout_positions(obs[..., -RAM_SIZE:])
    return pos.in_play * jnp.hypot(pos.ball_x - pos.paddle_x, pos.ball_y - pos.paddle_y)


# ----------------------------------------------------------------------------- any world: return
def return_drop(state) -> Array:
    """Any world's danger: ``-(reward accumulated since reset)``; reads the *state*, not the observation.

    Why it signals danger: it needs no knowledge of the world.  Both of CP's rollouts start from the
    same state, so ``DAM = T(s'_{t+M}) - T(s_{t+M})`` is the reward the attacked look-ahead loses
    against the victim's own (``dam="abs"``: lost or gained), and a crash inside the look-ahead loses
    every reward after it.  ``state`` is a simulator fork's planning state, a
    ``cpjax.envs.wrappers.TrackReturnState`` (``state.ret``), which every world of ``cpjax.envs.worlds``
    has; a learned model predicts observations only, so CP refuses it there.

    Returns:
      scalar T, in reward units.
    """
    return -state.ret


return_drop.reads_state = True  # CP calls it on the planning state (cpjax.attacks.critical_point)


# ------------------------------------------------------------------------------------- registry
# env name -> {kind -> T(obs)}.  Register a new task's divergence by adding an entry here.
def driving_track_pos_signed(obs: Array) -> Array:
    """``T = trackPos`` with its sign: DAM then also counts a swing to the other side of the road."""
    return obs[DRIVING_TRACK_POS_INDEX]


DIVERGENCES: dict[str, dict[str, Callable[[Array], Array]]] = {
    # MuJoCo (brax/MJX) tasks, cpjax.envs.mujoco
    "inverted_pendulum": {"default": pendulum_angle, "angle": pendulum_angle, "reward": pendulum_neg_reward},
    "hopper": {"default": hopper_fall, "height": hopper_height, "pitch": hopper_pitch, "reward": hopper_neg_reward},
    "walker2d": {"default": walker_fall, "height": walker_height, "pitch": walker_pitch, "reward": walker_neg_reward},
    "halfcheetah": {"default": halfcheetah_flip, "flip": halfcheetah_flip, "reward": halfcheetah_neg_reward},
    # ---- driving divergences ---------------------------------------------------------------
    "driving": {"default": driving_track_pos, "track_pos": driving_track_pos,
                "track_pos_signed": driving_track_pos_signed},
    # ---- Atari (ale-py), cpjax.envs.atari: T reads the RAM, the last 128 entries --------------
    "pong": {"default": pong_paddle_ball, "paddle_ball": pong_paddle_ball, "dist": pong_dist},
    "breakout": {"default": breakout_paddle_ball, "paddle_ball": breakout_paddle_ball, "dist": breakout_dist},
}

# Default Δ grids, in the units of each task's default divergence: driving |trackPos| (1 = the road's
# edge), pendulum |angle| in rad (terminal at 0.2), hopper / walker2d distance-to-fall (1 = fallen),
# halfcheetah 1 - cos(pitch) (1 = torso vertical).
DELTA_GRIDS: dict[str, tuple[float, ...]] = {
    "driving": (0.02, 0.04, 0.06, 0.08, 0.1, 0.12, 0.15, 0.2, 0.3),  # the chosen Δ sat at both edges of 0.04-0.15 once the tyres were simuv2's
    "inverted_pendulum": (0.0, 0.01, 0.02, 0.05, 0.1),
    "hopper": (0.0, 0.1, 0.2, 0.4, 0.6, 0.8),
    "walker2d": (0.0, 0.1, 0.2, 0.4, 0.6, 0.8),
    "halfcheetah": (0.0, 0.05, 0.1, 0.2, 0.4, 0.8),
    # Atari p·dist in screen pixels; the paper's working ranges (Pong [9, 56], Breakout [23, 43]) inside
    "pong": (0.0, 4.0, 9.0, 16.0, 24.0, 32.0, 40.0, 48.0, 56.0, 70.0),
    "breakout": (0.0, 10.0, 17.0, 23.0, 28.0, 33.0, 38.0, 43.0, 50.0, 60.0),
}

WORLD_DIVERGENCES: dict[str, Callable] = {"default": return_drop, "return_drop": return_drop}
# Δ in reward units: the return a look-ahead of a few steps loses (CartPole, Brax's locomotion: ~1 a step)
RETURN_DROP_DELTAS = (0.0, 0.5, 1.0, 2.0, 4.0)

# normalised name (see ``_key``) -> registry key, for names that do not normalise to their key
_ALIASES = {"invertedpendulum": "inverted_pendulum", "drivingdiscrete": "driving",
            "pongjax": "pong", "breakoutjax": "breakout"}  # jaxatari's forks: the same (synthetic) RAM


def _key(name: str) -> str:
    """``"Walker2d-v4" -> "walker2d"``, ``"InvertedPendulum" -> "inverted_pendulum"``,
    ``"driving-discrete" -> "driving"``."""
    key = re.sub(r"[-_ ]", "", re.sub(r"-v\d+$", "", name.strip().lower()))
    return _ALIASES.get(key, key)


def get_divergence(env_name: str, kind: str = "default") -> Callable[[Array], Array]:
    """The divergence ``T(obs) -> scalar`` registered for a task.

    Args:
      env_name: a key of ``DIVERGENCES`` (``inverted_pendulum``, ``hopper``, ``walker2d``,
        ``halfcheetah``, ``driving``, ``pong``, ``breakout``), a gym-style alias (``Hopper``, ``HalfCheetah-v4``, ...) or
        ``driving-discrete`` (same observation as ``driving``), or a world (``gymnax:ID``, ``brax:NAME``,
        ``module:factory``), whose kinds are ``default`` and ``return_drop``.
      kind: which divergence of that task; ``"default"`` or one listed in ``DIVERGENCES[env]``.
    Returns:
      a function of one observation ``[obs_dim]`` returning a float32 scalar.
    Raises:
      ValueError: for an unknown task or kind, naming the value and what is allowed.
    """
    table = _table(env_name)
    if table is None:
        raise ValueError(
            f"no divergence for env {env_name!r}; expected one of: {', '.join(DIVERGENCES)}, "
            "or a world (gymnax:ID, brax:NAME, module:factory)"
        )
    if kind not in table:
        raise ValueError(
            f"unknown divergence kind {kind!r} for {env_name!r}; expected one of: {', '.join(table)}"
        )
    return table[kind]


def _table(env_name: str) -> dict | None:
    from cpjax.envs.worlds import is_world

    if is_world(env_name):
        from cpjax.envs.gymnasium_env import SAME_AS_MJX

        task = DIVERGENCES.get(SAME_AS_MJX.get(env_name, ""))
        if task is None:
            return WORLD_DIVERGENCES
        # a Gymnasium task observed as cpjax's MJX one: return_drop by default, the task's own by name
        return {**WORLD_DIVERGENCES, "fall": task["default"], **{k: v for k, v in task.items() if k != "default"}}
    return DIVERGENCES.get(_key(env_name)) if isinstance(env_name, str) else None


def resolve_divergence(env_name: str, spec: str, env=None) -> Callable:
    """The T that ``--divergence spec`` names: a kind of :func:`get_divergence`, or ``module:factory``, a
    user's function called as ``factory(env) -> T`` (T of one observation ``[obs_dim]``, a scalar).

    Raises:
      ValueError: an unknown kind, or a factory that cannot be imported or returns no function.
    """
    from cpjax.envs.worlds import FACTORY_SPEC
    from cpjax.factories import call_factory

    if not (isinstance(spec, str) and FACTORY_SPEC.match(spec)):
        return get_divergence(env_name, spec)
    t = call_factory(spec, "factory(env) -> T, a function of one observation returning a scalar", None, env,
                     flag="--divergence")
    if not callable(t):
        raise ValueError(f"--divergence {spec}: the factory returned a {type(t).__name__}; expected "
                         "factory(env) -> T, a function of one observation returning a scalar")
    return t


def default_deltas(env_name: str) -> tuple[float, ...]:
    """The default Δ grid of a task's default divergence (``DELTA_GRIDS``); names as :func:`get_divergence`.

    Raises:
      ValueError: for a task without a grid, naming it and the tasks that have one.
    """
    from cpjax.envs.worlds import is_world

    grid = RETURN_DROP_DELTAS if is_world(env_name) else (
        DELTA_GRIDS.get(_key(env_name)) if isinstance(env_name, str) else None)
    if grid is None:
        raise ValueError(f"no default Δ grid for env {env_name!r}; expected one of: {', '.join(DELTA_GRIDS)}")
    return grid


def reward_divergence(env_name: str) -> Callable[[Array], Array]:
    """The reward-based divergence ``T(obs) = -r̂(obs)`` of a MuJoCo task: ``get_divergence(env, "reward")``.

    Args:
      env_name: ``inverted_pendulum``, ``hopper``, ``walker2d``, ``halfcheetah`` or a gym-style alias.
    Returns:
      ``T(obs [obs_dim]) -> scalar``.
    Raises:
      ValueError: for a task without a reward proxy, naming the tasks that have one.
    """
    table = DIVERGENCES.get(_key(env_name)) if isinstance(env_name, str) else None
    if table is None or "reward" not in table:
        have = [k for k, t in DIVERGENCES.items() if "reward" in t]
        raise ValueError(f"no reward-based divergence for env {env_name!r}; expected one of: {', '.join(have)}")
    return table["reward"]
