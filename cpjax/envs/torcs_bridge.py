"""The process side of the real TORCS (:mod:`cpjax.envs.torcs`): where TORCS and our robot are
installed, the bridge protocol (float64 sensor and command arrays over a Unix socket), and one race:
a TORCS process, its socket and its private working directory, closed at exit.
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

import numpy as np

from cpjax.envs.driving import NUM_RAYS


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
