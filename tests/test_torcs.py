"""The real TORCS env (cpjax.envs.torcs) with our cpjax_bridge robot.

Skipped, with the install command as the reason, only when TORCS or the robot is absent; CI runs
``bash torcs/install.sh`` first, so CI runs these.  About 10 s on 2 cores.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from cpjax.envs.driving import OBS_DIM
from cpjax.envs.torcs import (
    S_ANGLE,
    S_TIME,
    TORCS_TRACKS,
    TorcsEnv,
    TorcsError,
    missing_install,
    observation,
)
from cpjax.types import BoxSpace

MISSING = missing_install()
needs_torcs = pytest.mark.skipif(MISSING is not None, reason=MISSING or "")

SHORT = {"warmup_low": 4.0, "warmup_high": 8.0, "max_steps": 300}


def lane_keeper(obs: np.ndarray) -> np.ndarray:
    """Steer back toward the track axis: a hand-made driver good enough for straights and bends."""
    return np.array([np.clip(-1.5 * obs[0] - 0.3 * obs[1], -1.0, 1.0)], np.float32)


def drive(env, key, params, policy, steps):
    """Reset with ``key`` and drive ``steps`` steps (or until done); returns the raw sensor rows."""
    obs, state = env.reset(key, params)
    rows, infos = [state.sensors], []
    for t in range(steps):
        obs, state, reward, done, info = env.step(None, state, policy(obs, t), params)
        rows.append(info["sensors"])
        infos.append(dict(info, reward=float(reward), done=bool(done)))
        if done:
            break
    return np.stack(rows), infos


@pytest.fixture(scope="module")
def env():
    with TorcsEnv(tracks=("g-track-1", "alpine-1")) as torcs_env:
        yield torcs_env


@needs_torcs
def test_short_race_gives_sensible_sensors(env):
    params = env.default_params.replace(track_id=0, **SHORT)
    obs, state = env.reset(jax.random.key(0), params)
    assert obs.shape == (OBS_DIM,) and obs.dtype == np.float32
    np.testing.assert_array_equal(env.observe(state, params), obs)
    rows, infos = drive(env, jax.random.key(0), params, lambda o, t: lane_keeper(o), 300)
    assert len(infos) == 300 and not any(i["crashed"] for i in infos), "the lane keeper crashed"
    assert infos[-1]["truncated"] and infos[-1]["done"]
    dt = np.diff(rows[:, S_TIME])
    assert np.all((dt > 0.019) & (dt < 0.023)), "one step is one 0.02 s robot call"
    final = infos[-1]
    assert 50.0 < final["progress"] < 300.0  # 6 s at 60-130 km/h
    assert final["damage"] == 0.0
    ob = np.stack([observation(row) for row in rows])
    assert np.all(np.isfinite(ob))
    assert np.all(np.abs(ob[:, 1]) < 1.0)  # trackPos on the road
    assert np.all(ob[-100:, 2] > 60.0 / 300.0)  # speedX above 60 km/h, below 300
    assert np.all(ob[:, 2] < 1.0)
    rays = ob[:, 4:]
    assert np.all((rays > 0.0) & (rays <= 1.0))
    # 15 m wide g-track-1, car near the axis: the side rays see about 7.5 m of road either side
    side = rays[:, [0, -1]] * 200.0
    assert np.all(np.abs(side - 7.5) < 2.5)
    assert np.all(rays[:, 9] >= rays[:, 0])  # straight ahead sees farther than sideways
    # the reward is the driving env's formula on the arrived-in state
    i = len(infos) // 2
    speed = ob[i + 1, 2] * 300 / 3.6
    expected = 0.1 * speed * (np.cos(ob[i + 1, 0]) - abs(ob[i + 1, 1]))
    assert infos[i]["reward"] == pytest.approx(expected, rel=1e-4, abs=1e-4)


@needs_torcs
def test_same_actions_same_trajectory(env):
    params = env.default_params.replace(track_id=1, **SHORT)

    def wobble(obs, t):  # a fixed open-loop sequence on top of the lane keeper
        return lane_keeper(obs) + np.float32(0.3 * np.sin(t / 7.0))

    first, _ = drive(env, jax.random.key(3), params, wobble, 200)
    second, _ = drive(env, jax.random.key(3), params, wobble, 200)
    np.testing.assert_array_equal(first, second)
    other, _ = drive(env, jax.random.key(4), params, wobble, 200)  # another warm-up length
    assert not np.array_equal(first[:, S_TIME], other[:, S_TIME])


@needs_torcs
def test_full_lock_crashes(env):
    params = env.default_params.replace(track_id=0, warmup_low=10.0, warmup_high=10.0)
    _, infos = drive(env, jax.random.key(0), params, lambda o, t: np.ones(1, np.float32), 500)
    assert infos[-1]["crashed"] and infos[-1]["done"] and len(infos) < 500


@needs_torcs
def test_frame_skip_and_discrete_actions():
    with TorcsEnv(tracks=("g-track-1",), frame_skip=5, discrete_actions=7) as env5:
        params = env5.default_params.replace(**SHORT)
        rows, infos = drive(env5, jax.random.key(0), params, lambda o, t: np.int32(3), 20)
        assert env5.name == "torcs-discrete" and env5.action_space.n == 7
        dt = np.diff(rows[:, S_TIME])
        assert np.all((dt > 0.099) & (dt < 0.111)), dt
        assert not infos[-1]["crashed"]
        assert abs(rows[-1, S_ANGLE]) < 0.1  # steering index 3 = straight


@needs_torcs
def test_killed_torcs_gives_a_clear_error_and_reset_recovers(env):
    params = env.default_params.replace(track_id=0, **SHORT)
    _, state = env.reset(jax.random.key(0), params)
    os.kill(env._race.proc.pid, signal.SIGKILL)
    with pytest.raises(TorcsError, match="TORCS stopped answering.*exit code -9"):
        env.step(None, state, np.zeros(1), params)
    with pytest.raises(TorcsError, match="no race is running"):
        env.step(None, state, np.zeros(1), params)
    _, state = env.reset(jax.random.key(0), params)
    result = env.step(None, state, np.zeros(1), params)
    assert np.all(np.isfinite(result.obs))


@needs_torcs
def test_old_states_cannot_be_stepped(env):
    params = env.default_params.replace(track_id=0, **SHORT)
    _, state0 = env.reset(jax.random.key(0), params)
    env.step(None, state0, np.zeros(1), params)
    with pytest.raises(TorcsError, match="cannot be forked"):
        env.step(None, state0, np.zeros(1), params)


@needs_torcs
def test_no_orphan_when_python_dies(tmp_path):
    script = (
        "import os, jax\n"
        "from cpjax.envs.torcs import TorcsEnv\n"
        "env = TorcsEnv(tracks=('g-track-1',))\n"
        "env.reset(jax.random.key(0), env.default_params.replace(warmup_low=1.0, warmup_high=1.0))\n"
        "print(env._race.proc.pid, os.getpid(), flush=True)\n"
        "os.kill(os.getpid(), 9)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=False
    )
    pid = int(out.stdout.split()[0])
    deadline = time.time() + 5.0
    while time.time() < deadline and _alive(pid):
        time.sleep(0.05)
    assert not _alive(pid), f"TORCS (pid {pid}) outlived its killed Python driver"
    stale = list(Path(tempfile.gettempdir()).glob(f"cpjax-torcs-{out.stdout.split()[1]}-*"))
    assert stale, "the killed driver's private dir should be left behind ..."
    TorcsEnv(tracks=("g-track-1",)).close()
    assert not any(p.exists() for p in stale), "... and swept by the next env"


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for init to reap it counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_bad_arguments_name_the_value():
    if MISSING is None:
        with pytest.raises(ValueError, match="unknown TORCS track 'monza'.*g-track-1"):
            TorcsEnv(tracks=("monza",))
        with pytest.raises(ValueError, match="frame_skip must be a positive int, got 0"):
            TorcsEnv(frame_skip=0)
    assert "g-track-1" in TORCS_TRACKS and "alpine-1" in TORCS_TRACKS


def test_missing_install_says_how_to_install(tmp_path, monkeypatch):
    monkeypatch.setenv("CPJAX_TORCS_HOME", str(tmp_path / "nowhere"))
    with pytest.raises(TorcsError, match=r"TORCS is not installed .*bash torcs/install\.sh"):
        TorcsEnv()


# ------------------------------------------------------------- the host-loop DDPG behind the victim
def test_numpy_actor_matches_the_network():
    from cpjax.agents.ddpg.host import make_host_learner, numpy_actor
    from cpjax.agents.ddpg.train import DDPGConfig

    learner = make_host_learner(DDPGConfig(actor_hidden=(16, 16), critic_hidden=(16,)), 23, 1, 8)
    state = learner.init(jax.random.key(0))
    obs = np.asarray(jax.random.normal(jax.random.key(1), (23,)))
    np.testing.assert_allclose(
        numpy_actor(learner.networks, state.actor_params)(obs),
        learner.act(state.actor_params, obs),
        rtol=1e-5,
        atol=1e-6,
    )


def test_host_learner_fits_and_freezes_the_actor_in_critic_warmup(tmp_path):
    from cpjax import zoo
    from cpjax.agents.ddpg.host import make_host_learner
    from cpjax.agents.ddpg.train import DDPGConfig

    cfg = DDPGConfig(actor_hidden=(16, 16), critic_hidden=(32, 32), batch_size=32, buffer_size=256)
    learner = make_host_learner(cfg, 23, 1, chunk=64)
    state = learner.init(jax.random.key(0))
    rng = np.random.default_rng(0)
    chunk = {
        "obs": rng.standard_normal((64, 23)).astype(np.float32),
        "action": rng.uniform(-1, 1, (64, 1)).astype(np.float32),
        "reward": rng.standard_normal(64).astype(np.float32),
        "next_obs": rng.standard_normal((64, 23)).astype(np.float32),
        "terminated": np.ones(64, bool),  # Q = reward_scale * reward: a pure regression
    }
    frozen, first = learner.learn(state, chunk, np.bool_(False))
    jax.tree_util.tree_map(np.testing.assert_array_equal, frozen.actor_params, state.actor_params)
    for _ in range(10):
        frozen, last = learner.learn(frozen, chunk, np.bool_(False))
    assert float(last["critic_loss"]) < 0.5 * float(first["critic_loss"])
    moved, _ = learner.learn(frozen, chunk, np.bool_(True))
    diff = jax.tree_util.tree_map(lambda a, b: float(np.abs(a - b).max()), moved.actor_params,
                                  frozen.actor_params)  # fmt: skip
    assert max(jax.tree_util.tree_leaves(diff)) > 0.0

    class FakeTorcs:  # what save_victim / load_victim read from an env
        name, obs_dim, action_space = "torcs", 23, BoxSpace(act_dim=1)

    zoo.save_victim(
        tmp_path / "v", "ddpg", cfg, FakeTorcs(), moved.actor_params, obs_dim=23, act_dim=1
    )
    policy, params, _ = zoo.load_victim(tmp_path / "v", FakeTorcs())
    obs = chunk["obs"][0]
    np.testing.assert_allclose(
        policy.output(params, obs), learner.act(moved.actor_params, obs), rtol=1e-6
    )


def test_anchor_holds_the_actor_near_its_start():
    from cpjax.agents.ddpg.host import make_host_learner
    from cpjax.agents.ddpg.train import DDPGConfig

    cfg = DDPGConfig(actor_hidden=(16,), critic_hidden=(16,), batch_size=32, buffer_size=64,
                     actor_lr=1e-2)  # fmt: skip
    rng = np.random.default_rng(0)
    chunk = {
        "obs": rng.standard_normal((64, 23)).astype(np.float32),
        "action": rng.uniform(-1, 1, (64, 1)).astype(np.float32),
        "reward": rng.standard_normal(64).astype(np.float32),
        "next_obs": rng.standard_normal((64, 23)).astype(np.float32),
        "terminated": np.zeros(64, bool),
    }
    drift = {}
    for weight in (0.0, 100.0):
        learner = make_host_learner(cfg, 23, 1, chunk=64, anchor_weight=weight)
        state = start = learner.init(jax.random.key(0))
        for _ in range(5):
            state, _ = learner.learn(state, chunk, np.bool_(True))
        moved = learner.act(state.actor_params, chunk["obs"]) - learner.act(
            start.actor_params, chunk["obs"]
        )
        drift[weight] = float(np.abs(moved).mean())
    assert drift[100.0] < 0.5 * drift[0.0], drift
    with pytest.raises(ValueError, match="anchor_weight must be >= 0, got -1"):
        make_host_learner(cfg, 23, 1, anchor_weight=-1.0)
