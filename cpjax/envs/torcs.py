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

import atexit
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import weakref
from pathlib import Path
from typing import Any, Self

import flax.struct
import jax
import numpy as np

from cpjax.envs.driving import NUM_RAYS, OBS_DIM, OBS_HIGH, OBS_LOW, RAY_RANGE
from cpjax.types import BoxSpace, DiscreteSpace, PRNGKey, StepResult

# ----------------------------------------------------------------------- installation and tracks
SYSTEM_LIB = Path("/usr/lib/x86_64-linux-gnu/torcs")  # torcs-bin, lib/, modules/ (Debian)
SYSTEM_DATA = Path("/usr/share/games/torcs")  # tracks, cars, config
ROBOT = "cpjax_bridge"
WORKDIR_PREFIX = "cpjax-torcs-"  # private dirs: <tmp>/cpjax-torcs-<pid>-<random>
INSTALL_HINT = "run `bash torcs/install.sh` (Debian's torcs package plus our robot)"

# TORCS' own road tracks, each checked here to start and to be lapped by the robot's autopilot.
TORCS_TRACKS: dict[str, str] = {
    name: "road"
    for name in (
        "g-track-1", "g-track-2", "g-track-3", "alpine-1", "alpine-2", "aalborg", "forza",
        "ruudskogen", "corkscrew", "e-track-1", "e-track-2", "e-track-3", "e-track-4",
        "e-track-6", "wheel-1", "wheel-2", "street-1", "spring", "brondehach", "eroad",
        "ole-road-1",
    )
}  # fmt: skip
DEFAULT_TRACKS = ("g-track-1", "alpine-1", "ruudskogen", "aalborg", "e-track-2")

# ------------------------------------------------------------ the bridge protocol (float64 arrays)
PROTOCOL_VERSION = 1
S_TIME, S_ANGLE, S_TRACKPOS, S_SPEEDX, S_SPEEDY, S_SPEEDZ = 1, 2, 3, 4, 5, 6
S_TRACK = slice(7, 7 + NUM_RAYS)
S_RPM = 7 + NUM_RAYS
S_WHEELSPIN = slice(S_RPM + 1, S_RPM + 5)
S_X, S_Y, S_YAW, S_YAWRATE, S_DISTRACED, S_DISTFROMSTART, S_DAMAGE = range(S_RPM + 5, S_RPM + 12)
S_GEAR, S_STEER, S_SPEEDCMD, S_TRACKLEN, S_WIDTH = range(S_RPM + 12, S_RPM + 17)
SENSOR_LEN = S_RPM + 17  # 43
COMMAND_LEN = 5  # steer, accel, brake, mode, repeat
MODE_QUIT, MODE_MANUAL, MODE_SPEED, MODE_AUTO = -1, 0, 1, 2
ROBOT_DT = 0.02  # s of simulated time per robot call

SPEED_SCALE = 1.0 / 300.0  # km/h -> the driving env's km/h / 300


class TorcsError(RuntimeError):
    """TORCS is missing, failed to start, or died / fell silent during a race."""


def torcs_home() -> Path:
    """The user TORCS directory that ``torcs/install.sh`` builds the robot into."""
    default = Path.home() / ".cache" / "cpjax" / "torcs"
    return Path(os.environ.get("CPJAX_TORCS_HOME", default))


def missing_install(home: Path | None = None) -> str | None:
    """Why TORCS cannot run here (one line, with the install command), or ``None`` if it can."""
    home = torcs_home() if home is None else home
    needed = [
        SYSTEM_LIB / "torcs-bin",
        SYSTEM_DATA / "config" / "raceengine.xml",
        home / "drivers" / ROBOT / f"{ROBOT}.so",
        home / "modules",
        home / "templates" / "race.xml",
        home / "templates" / f"{ROBOT}.xml",
    ]
    for path in needed:
        if not path.exists():
            return f"TORCS is not installed ({path} is missing): {INSTALL_HINT}"
    return None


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


# ------------------------------------------------------------------------------------ one race
_LIVE_RACES: weakref.WeakSet[_Race] = weakref.WeakSet()


def _close_live_races() -> None:
    for race in list(_LIVE_RACES):
        race.close()


atexit.register(_close_live_races)


def _die_with_parent() -> list[str]:
    """A command prefix that sends TORCS SIGTERM when this process dies (util-linux ``setpriv``).

    Without it (no ``setpriv``) the robot still ends TORCS when the socket closes.  A prefix, not a
    ``preexec_fn``: that would force a plain ``fork`` of this multithreaded (JAX) process.
    """
    setpriv = shutil.which("setpriv")
    return [setpriv, "--pdeathsig", "TERM", "--"] if setpriv else []


class _Race:
    """One TORCS process and its socket; owned by a ``TorcsEnv``."""

    def __init__(self, workdir: Path, home: Path, track: str, car: str, env_vars: dict[str, str]):
        self.workdir = workdir
        self.home = home
        self.log_path = workdir / "torcs.log"
        self.conn: socket.socket | None = None
        self.proc: subprocess.Popen | None = None
        race_xml = self._write_config(track, car)
        sock_path = workdir / "bridge.sock"
        sock_path.unlink(missing_ok=True)
        server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            server.bind(str(sock_path))
            server.listen(1)
            server.settimeout(float(env_vars["CPJAX_TORCS_TIMEOUT"]))
            self.proc = self._launch(race_xml, dict(env_vars, CPJAX_TORCS_SOCKET=str(sock_path)))
            _LIVE_RACES.add(self)
            try:
                self.conn, _ = server.accept()
            except OSError as err:
                self.close()
                raise TorcsError(
                    f"TORCS did not connect to the robot socket ({err}); {self._tail()}"
                )
            self.conn.settimeout(float(env_vars["CPJAX_TORCS_TIMEOUT"]))
        finally:
            server.close()

    def _write_config(self, track: str, car: str) -> Path:
        """A private ``~/.torcs`` (the race engine's config, our robot's car) and the race XML."""
        local = self.workdir / "home" / ".torcs"
        shutil.rmtree(local, ignore_errors=True)
        shutil.copytree(SYSTEM_DATA / "config", local / "config")
        robot_dir = local / "drivers" / ROBOT
        robot_dir.mkdir(parents=True)
        robot_xml = (self.home / "templates" / f"{ROBOT}.xml").read_text()
        (robot_dir / f"{ROBOT}.xml").write_text(robot_xml.replace("@CAR@", car))
        race = (self.home / "templates" / "race.xml").read_text()
        race = race.replace("@TRACK@", track).replace("@CATEGORY@", TORCS_TRACKS[track])
        race_xml = self.workdir / "race.xml"
        race_xml.write_text(race.replace("@LAPS@", "1000"))
        return race_xml

    def _launch(self, race_xml: Path, env_vars: dict[str, str]) -> subprocess.Popen:
        env = dict(os.environ, HOME=str(self.workdir / "home"), **env_vars)
        lib = str(SYSTEM_LIB / "lib")
        env["LD_LIBRARY_PATH"] = lib + (
            ":" + env["LD_LIBRARY_PATH"] if "LD_LIBRARY_PATH" in env else ""
        )
        local = self.workdir / "home" / ".torcs"
        cmd = _die_with_parent() + [
            str(SYSTEM_LIB / "torcs-bin"),
            "-l",
            str(local),
            "-L",
            str(self.home),
            "-D",
            str(SYSTEM_DATA),
        ]
        with open(self.log_path, "wb") as log:
            return subprocess.Popen(
                cmd + ["-r", str(race_xml)],
                cwd=SYSTEM_DATA,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # its own process group, spared the terminal's Ctrl-C
            )

    def _tail(self) -> str:
        """The exit status and the last line of TORCS' log, for error messages."""
        status = (
            "running"
            if self.proc is None or self.proc.poll() is None
            else f"exit code {self.proc.returncode}"
        )
        try:
            lines = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            lines = []
        last = lines[-1] if lines else "(empty log)"
        return f"TORCS {status}, log {self.log_path}: {last}"

    def exchange(self, command: np.ndarray | None) -> np.ndarray:
        """Send one command (unless ``None``) and read the next sensor packet.

        Args:
          command: [COMMAND_LEN] float64, or ``None`` to read the first packet of the race.
        Returns:
          [SENSOR_LEN] float64.
        Raises:
          TorcsError: when TORCS died, closed the socket or stayed silent past the timeout.
        """
        if self.conn is None:
            raise TorcsError("this race is closed; call reset() to start a new one")
        size = SENSOR_LEN * 8
        try:
            if command is not None:
                self.conn.sendall(command.tobytes())
            buf = bytearray()
            while len(buf) < size:
                chunk = self.conn.recv(size - len(buf))
                if not chunk:
                    raise ConnectionError("socket closed")
                buf += chunk
        except BaseException as err:  # also Ctrl-C mid-packet: the stream is out of step now
            if not isinstance(err, (OSError, ConnectionError)):
                self.close()
                raise
            if self.proc is not None:
                try:
                    self.proc.wait(timeout=0.5)
                except subprocess.TimeoutExpired:
                    pass
            message = f"TORCS stopped answering ({err}); {self._tail()}"
            self.close()
            raise TorcsError(message) from None
        sensors = np.frombuffer(bytes(buf), np.float64)
        if sensors[0] != PROTOCOL_VERSION:
            self.close()
            raise TorcsError(f"robot protocol {sensors[0]} != {PROTOCOL_VERSION}: {INSTALL_HINT}")
        return sensors

    def close(self) -> None:
        """Ask the robot to quit, then kill the process group; idempotent."""
        if self.conn is not None:
            try:
                self.conn.sendall(_command(0.0, MODE_QUIT).tobytes())
            except OSError:
                pass
            self.conn.close()
            self.conn = None
        if self.proc is not None:
            try:
                self.proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(self.proc.pid, signal.SIGKILL)  # its whole process group
                except ProcessLookupError:
                    pass
                self.proc.wait()
            self.proc = None
        _LIVE_RACES.discard(self)


def _command(steer: float, mode: int, repeat: int = 1) -> np.ndarray:
    return np.array([steer, 0.0, 0.0, mode, repeat], np.float64)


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
    jittable = False  # steps a process: drivers (cpjax.studies.host_episode) call it eagerly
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


def _sweep_stale_workdirs() -> None:
    """Remove the private dirs of envs whose process died without cleaning up (e.g. SIGKILL)."""
    for path in Path(tempfile.gettempdir()).glob(f"{WORKDIR_PREFIX}*-*"):
        pid = path.name[len(WORKDIR_PREFIX) :].split("-", 1)[0]
        if not pid.isdigit():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(path, ignore_errors=True)
        except PermissionError:  # alive, someone else's
            pass


def _cleanup(workdir: Path) -> None:
    """Finalizer of a ``TorcsEnv``: its races are closed by ``atexit``; remove the private dir."""
    _close_live_races_in(workdir)
    shutil.rmtree(workdir, ignore_errors=True)


def _close_live_races_in(workdir: Path) -> None:
    for race in list(_LIVE_RACES):
        if race.workdir == workdir:
            race.close()
