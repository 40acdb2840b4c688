"""The real TORCS 1.3.7 behind the ``Env`` protocol, stepped through our ``cpjax_bridge`` robot.

Not jittable: ``reset`` starts a console race (``torcs-bin -r race.xml``, one process per episode,
about 50 ms) and ``step`` exchanges one packet per robot call over a UNIX socket with the robot
built by ``bash torcs/install.sh`` (source and protocol in ``torcs/robot/cpjax_bridge.cpp``).
Observations and actions are numpy arrays with the layout, names and scaling of
``cpjax.envs.driving`` (``angle``, ``trackPos``, ``speedX``, ``speedY``, 19 range finders), so
victims and attacks move between the two envs unchanged:

* ``angle`` is heading minus track axis (left > 0): the opposite sign of TORCS' own ``angle``.
* speeds are km/h / 300 in the car frame (y to the left); rays are m / 200, capped at 200 m, at
  -90, -80, ..., 90 degrees (index 4 looks right, 13 ahead, 22 left).

Time.  TORCS simulates at 500 Hz and calls robots every 0.02 s (sometimes 0.022 s: the race
engine's robot clock), gym_torcs' step.  ``TorcsEnv(frame_skip=k)`` holds each action for ``k``
robot calls (``k = 5`` is the 0.1 s step of the JAX env).  Like the JAX env the agent only steers;
the robot's speed controller holds ``min(target_speed, corner limit)`` where corners are taken at
``corner_grip * mu g / R`` with a braking envelope before them.

Episodes.  ``reset`` picks a track (``params.track_id``, or uniformly from ``tracks``) and a warm-up
time in ``[warmup_low, warmup_high]`` seconds during which the robot drives itself from the grid, so
an episode starts at speed somewhere on the lap.  An episode ends when the car leaves the road
(``|trackPos| > 1``), spins (``|angle| > pi/2``) or takes damage (gym_torcs' criteria), or after
``max_steps``.  Replaying the same actions from the same key gives the same trajectory bit for bit
(TORCS has no randomness in console mode), which is how experiments "fork" TORCS.

Processes.  Each race runs in its own process group with a private ``HOME``; it is killed on
``close()``, on the next ``reset``, at interpreter exit (``atexit``), and the robot ends TORCS by
itself when the socket closes (a crash of the Python side) or stays silent for ``timeout`` seconds.
"""

from __future__ import annotations

import os
import tempfile
import weakref
from pathlib import Path
from typing import Any, Self

import flax.struct
import jax
import numpy as np

from cpjax.envs.driving import OBS_DIM, OBS_HIGH, OBS_LOW, RAY_RANGE
from cpjax.envs.torcs_bridge import (  # noqa: F401 (the bridge's names, where cpjax.envs.torcs has always had them)
    SYSTEM_LIB, SYSTEM_DATA, ROBOT, WORKDIR_PREFIX, INSTALL_HINT, TORCS_TRACKS, DEFAULT_TRACKS,
    PROTOCOL_VERSION, S_TIME, S_ANGLE, S_TRACKPOS, S_SPEEDX, S_SPEEDY, S_SPEEDZ, S_TRACK, S_RPM, S_WHEELSPIN,
    S_X, S_Y, S_YAW, S_YAWRATE, S_DISTRACED, S_DISTFROMSTART, S_DAMAGE, S_GEAR, S_STEER, S_SPEEDCMD, S_TRACKLEN,
    S_WIDTH, SENSOR_LEN, COMMAND_LEN, MODE_QUIT, MODE_MANUAL, MODE_SPEED, MODE_AUTO, ROBOT_DT, SPEED_SCALE,
    TorcsError, torcs_home, missing_install, _LIVE_RACES, _close_live_races, _die_with_parent, _Race, _command,
    _sweep_stale_workdirs, _cleanup, _close_live_races_in,
)
from cpjax.types import BoxSpace, DiscreteSpace, PRNGKey, StepResult


# ------------------------------------------------------------------------------ params and state
@flax.struct.dataclass
class TorcsParams:
    """Per-episode settings (read at ``reset``; not traced: TORCS is not jittable).

    Speeds in m/s, times in s.  Defaults follow ``DrivingParams``.
    """

    track_id: int = -1  # index into the env's ``tracks``; < 0 picks one uniformly at random
    max_steps: int = 2000  # env steps per episode (40 s at frame_skip = 1)
    target_speed: float = 36.0  # speed on straights (130 km/h)
    corner_grip: float = 0.7  # corners at this fraction of mu g / R
    reward_scale: float = 0.1  # reward = reward_scale * speedX[m/s] * (cos(angle) - |trackPos|)
    speed_gain: float = 3.0  # speed controller P gain, 1/s
    max_accel: float = 4.0  # m/s^2 asked at full throttle (pedal scale)
    max_brake: float = 8.0  # m/s^2 asked at full brake (pedal scale)
    speed_preview: float = 0.5  # s of look-ahead when reading the speed limit
    warmup_low: float = 5.0  # the robot drives itself from the grid for U(low, high) s ...
    warmup_high: float = 60.0  # ... before the episode starts


@flax.struct.dataclass
class TorcsState:
    """Where an episode stands.  TORCS cannot be forked: only the newest state can be stepped."""

    obs: np.ndarray  # [OBS_DIM] float32, the driving-env observation
    sensors: np.ndarray  # [SENSOR_LEN] float64, the robot's raw packet (layout above)
    t: int  # env steps since reset
    start_dist: float  # distance raced when the episode started, m
    episode: int  # which race of this env the state belongs to
    track: int  # track id (index into the env's ``tracks``)


def observation(sensors: np.ndarray) -> np.ndarray:
    """The driving-env observation from a raw sensor packet.

    Args:
      sensors: [SENSOR_LEN] float64.
    Returns:
      [OBS_DIM] float32.
    """
    head = np.array(
        [
            -sensors[S_ANGLE],
            sensors[S_TRACKPOS],
            sensors[S_SPEEDX] * SPEED_SCALE,
            sensors[S_SPEEDY] * SPEED_SCALE,
        ]
    )
    rays = np.minimum(sensors[S_TRACK], RAY_RANGE) / RAY_RANGE
    return np.concatenate([head, rays]).astype(np.float32)


# ------------------------------------------------------------------------------------------ env
class TorcsEnv:
    """TORCS with our robot; satisfies ``cpjax.types.Env`` with numpy in and out.

    Args:
      tracks: names from ``TORCS_TRACKS``; the track id is the index in this tuple.
      frame_skip: robot calls (0.02 s each) per env step; the action is held for all of them.
      discrete_actions: ``None`` for continuous steering (``BoxSpace(1)``), or ``n >= 2`` for
        ``DiscreteSpace(n)`` steering ``linspace(-1, 1, n)[i]``, as the driving env.
      car: a TORCS car name (default ``car1-trb1``, one the dfsg data ships).
      timeout: seconds either side waits for the other before giving up.
    Raises:
      ValueError: for a bad track, frame_skip, discrete_actions, car or timeout.
      TorcsError: when TORCS or the robot is not installed (with the install command).
    """

    name = "torcs"
    jittable = False  # steps a process: drivers (cpjax.attacks.host_episode) call it eagerly
    obs_dim = OBS_DIM
    obs_low = OBS_LOW
    obs_high = OBS_HIGH

    def __init__(
        self,
        tracks: tuple[str, ...] = DEFAULT_TRACKS,
        frame_skip: int = 1,
        discrete_actions: int | None = None,
        car: str = "car1-trb1",
        timeout: float = 30.0,
    ):
        tracks = (tracks,) if isinstance(tracks, str) else tuple(tracks)
        for track in tracks:
            if track not in TORCS_TRACKS:
                raise ValueError(
                    f"unknown TORCS track {track!r}; allowed: {', '.join(TORCS_TRACKS)}"
                )
        if not tracks:
            raise ValueError("tracks must name at least one track")
        if int(frame_skip) != frame_skip or frame_skip < 1:
            raise ValueError(f"frame_skip must be a positive int, got {frame_skip!r}")
        if discrete_actions is not None and (
            int(discrete_actions) != discrete_actions or discrete_actions < 2
        ):
            raise ValueError(
                f"discrete_actions must be None or an int >= 2, got {discrete_actions!r}"
            )
        if not (SYSTEM_DATA / "cars" / car).is_dir() and SYSTEM_DATA.is_dir():
            raise ValueError(f"unknown TORCS car {car!r}; see {SYSTEM_DATA / 'cars'}")
        if not timeout > 0:
            raise ValueError(f"timeout must be > 0 seconds, got {timeout!r}")
        self.home = torcs_home()
        reason = missing_install(self.home)
        if reason is not None:
            raise TorcsError(reason)
        self.tracks = tracks
        self.num_tracks = len(tracks)
        self.frame_skip = int(frame_skip)
        self.discrete_actions = None if discrete_actions is None else int(discrete_actions)
        self.car = car
        self.timeout = float(timeout)
        if self.discrete_actions is None:
            self.action_space = BoxSpace(act_dim=1)
            self.steer_levels = None
        else:
            self.name = "torcs-discrete"
            self.action_space = DiscreteSpace(self.discrete_actions)
            self.steer_levels = np.linspace(-1.0, 1.0, self.discrete_actions)
        _sweep_stale_workdirs()
        self._workdir = Path(tempfile.mkdtemp(prefix=f"{WORKDIR_PREFIX}{os.getpid()}-"))
        self._race: _Race | None = None
        self._episode = 0
        self._t = 0
        self._finalizer = weakref.finalize(self, _cleanup, self._workdir)

    @property
    def default_params(self) -> TorcsParams:
        return TorcsParams()

    # ------------------------------------------------------------------------------------ api
    def reset(self, key: PRNGKey, params: TorcsParams) -> tuple[np.ndarray, TorcsState]:
        """Start a new race: a track and a warm-up drawn from ``key``, then the agent's episode.

        Returns:
          obs: [OBS_DIM] float32; state: a ``TorcsState``.
        Raises:
          TorcsError: when TORCS fails to start.
          ValueError: for a ``params.track_id`` out of range.
        """
        track, warmup = self._draw_start(key, params)
        self.close()
        self._race = _Race(
            self._workdir, self.home, self.tracks[track], self.car, self._env_vars(params)
        )
        self._episode += 1
        self._t = 0
        self._race.exchange(None)  # the first robot call, on the grid
        calls = max(round(warmup / ROBOT_DT), 1)
        sensors = self._race.exchange(_command(0.0, MODE_AUTO, calls))
        state = TorcsState(
            obs=observation(sensors),
            sensors=sensors,
            t=0,
            start_dist=float(sensors[S_DISTRACED]),
            episode=self._episode,
            track=track,
        )
        return state.obs, state

    def step(self, key: PRNGKey, state: TorcsState, action: Any, params: TorcsParams) -> StepResult:
        """Hold ``action`` for ``frame_skip`` robot calls (fewer if the episode ends first).

        Args:
          key: unused (TORCS is deterministic), kept for the ``Env`` protocol.
          state: the newest ``TorcsState`` of the current race.
          action: [1] float steering in [-1, 1] (+1 = full left), or an int index if discrete.
          params: ``TorcsParams``.
        Returns:
          obs [OBS_DIM] float32, the next state, reward (float32, for the state arrived in), done
          (bool) and info ``{"crashed", "truncated", "progress" (m), "damage", "time" (s),
          "x", "y", "yaw", "sensors"}``.
        Raises:
          TorcsError: when TORCS died (the message says how), or for a stale ``state``.
        """
        del key
        self._check_current(state)
        command = _command(self.steering(action), MODE_SPEED)
        sensors, crashed = state.sensors, False
        for _ in range(self.frame_skip):
            previous = sensors
            sensors = self._race.exchange(command)
            crashed = self.crashed(sensors, previous)
            if crashed:
                break
        self._t += 1
        obs = observation(sensors)
        truncated = self._t >= params.max_steps and not crashed
        state = state.replace(obs=obs, sensors=sensors, t=self._t)
        info = {
            "crashed": crashed,
            "truncated": truncated,
            "progress": float(sensors[S_DISTRACED] - state.start_dist),
            "damage": float(sensors[S_DAMAGE]),
            "time": float(sensors[S_TIME]),
            "x": float(sensors[S_X]),
            "y": float(sensors[S_Y]),
            "yaw": float(sensors[S_YAW]),
            "sensors": sensors,
        }
        return StepResult(obs, state, self.reward(sensors, params), crashed or truncated, info)

    def observe(self, state: TorcsState, params: TorcsParams) -> np.ndarray:
        """The driving-env observation of ``state``: [OBS_DIM] float32."""
        del params
        return state.obs

    def reward(self, sensors: np.ndarray, params: TorcsParams) -> np.float32:
        """The paper's ``speed * (cos(angle) - |trackPos|)``, speed in m/s, * ``reward_scale``."""
        speed = sensors[S_SPEEDX] / 3.6
        value = params.reward_scale * speed * (np.cos(sensors[S_ANGLE]) - abs(sensors[S_TRACKPOS]))
        return np.float32(value)

    @staticmethod
    def crashed(sensors: np.ndarray, previous: np.ndarray) -> bool:
        """Off the road (``|trackPos| > 1``), spun (``|angle| > pi/2``) or newly damaged."""
        off = abs(sensors[S_TRACKPOS]) > 1.0 or abs(sensors[S_ANGLE]) > np.pi / 2
        return bool(off or sensors[S_DAMAGE] > previous[S_DAMAGE])

    def steering(self, action: Any) -> float:
        """Steering in ``[-1, 1]`` from an action (``[1]`` float, or an int index)."""
        if self.steer_levels is None:
            return float(np.clip(np.reshape(np.asarray(action, np.float64), ()), -1.0, 1.0))
        index = int(np.clip(int(np.asarray(action)), 0, self.discrete_actions - 1))
        return float(self.steer_levels[index])

    def close(self) -> None:
        """End the current race, if any (the env can ``reset`` again afterwards)."""
        if self._race is not None:
            self._race.close()
            self._race = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -------------------------------------------------------------------------------- helpers
    def _draw_start(self, key: PRNGKey, params: TorcsParams) -> tuple[int, float]:
        """The track id and warm-up seconds an episode starts with (validated)."""
        if params.track_id >= self.num_tracks:
            raise ValueError(
                f"params.track_id {params.track_id} out of range: {self.num_tracks} tracks "
                f"{self.tracks} (< 0 draws one at random)"
            )
        if not 0.0 <= params.warmup_low <= params.warmup_high:
            raise ValueError(
                "need 0 <= warmup_low <= warmup_high (seconds), got "
                f"{params.warmup_low}, {params.warmup_high}"
            )
        k_track, k_warm = jax.random.split(key)
        track = int(jax.random.randint(k_track, (), 0, self.num_tracks))
        track = track if params.track_id < 0 else int(params.track_id)
        u = float(jax.random.uniform(k_warm, ()))
        return track, params.warmup_low + u * (params.warmup_high - params.warmup_low)

    def _env_vars(self, params: TorcsParams) -> dict[str, str]:
        values = {
            "TARGET_SPEED": params.target_speed,
            "CORNER_GRIP": params.corner_grip,
            "SPEED_GAIN": params.speed_gain,
            "MAX_ACCEL": params.max_accel,
            "MAX_BRAKE": params.max_brake,
            "SPEED_PREVIEW": params.speed_preview,
            "TIMEOUT": self.timeout,
        }
        return {f"CPJAX_TORCS_{k}": repr(float(v)) for k, v in values.items()}

    def _check_current(self, state: TorcsState) -> None:
        if self._race is None or self._race.conn is None:
            raise TorcsError("no race is running (TORCS ended or was closed); call reset() first")
        if state.episode != self._episode or state.t != self._t:
            raise TorcsError(
                f"TORCS cannot be forked: step() needs the newest state (episode {self._episode}, "
                f"t {self._t}), got episode {state.episode}, t {state.t}; replay from reset instead"
            )


