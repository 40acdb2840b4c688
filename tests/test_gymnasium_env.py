"""Gymnasium envs by name (cpjax.envs.gymnasium_env): Gymnasium's episodes bit for bit with every step a
restore of the saved state, forks that replay exactly, refusals in one line, and a CLI sweep on one."""

import json
import os
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.envs import make
from cpjax.models.dynamics import SimulatorPredictor

gymnasium = pytest.importorskip("gymnasium")
ROOT = Path(__file__).resolve().parents[1]
CLASSIC = ["CartPole-v1", "Pendulum-v1", "Acrobot-v1", "MountainCarContinuous-v0"]
MUJOCO = ["Hopper-v4", "Hopper-v5", "Walker2d-v4", "HalfCheetah-v4", "InvertedPendulum-v5", "Ant-v4"]


def _mujoco_ok() -> bool:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gymnasium.make("Hopper-v4")
        return True
    except (ImportError, gymnasium.error.DependencyNotInstalled):  # the extra: pip install 'cpjax[gymnasium]'
        return False


def _ids():
    out = [pytest.param(i) for i in CLASSIC]
    skip = pytest.mark.skipif(not _mujoco_ok(), reason="Gymnasium's MuJoCo extra is not installed")
    out += [pytest.param(i, marks=skip) for i in MUJOCO]
    return out + [pytest.param("ALE/Pong-v5", marks=pytest.mark.skipif(
        not __import__("importlib").util.find_spec("ale_py"), reason="ale-py is not installed"))]


def _reference(env_id: str, key):
    """Gymnasium's own env, reset as cpjax resets its world from ``key``."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = gymnasium.make(env_id)
    obs, _ = ref.reset(seed=int(jax.random.randint(key, (), 0, 2**31 - 1)))
    return ref, obs


@pytest.mark.parametrize("env_id", _ids())
def test_an_episode_is_gymnasiums_bit_for_bit_though_every_step_restores(env_id):
    world = make(f"gymnasium:{env_id}")
    params, key = world.default_params, jax.random.key(7)
    obs, s = world.reset(key, params)
    ref, ref_obs = _reference(env_id, key)
    assert np.array_equal(obs, np.ravel(ref_obs).astype(np.float32))
    ref.action_space.seed(3)
    for t in range(120):
        a = ref.action_space.sample()
        ref_obs, r, term, trunc, _ = ref.step(a)
        obs, s, reward, done, info = world.step(None, s, a, params)
        assert np.array_equal(obs, np.ravel(ref_obs).astype(np.float32)), t
        assert float(reward) == np.float32(r) and bool(info["crashed"]) == term and int(s.env_state.t) == t + 1
        if term or trunc:
            assert bool(done)
            break


@pytest.mark.parametrize("env_id", ["CartPole-v1", pytest.param("Ant-v4", marks=pytest.mark.skipif(
    not _mujoco_ok(), reason="Gymnasium's MuJoCo extra is not installed"))])
def test_forks_replay_exactly_and_the_simulator_predictor_vmaps_them(env_id):
    world = make(f"gymnasium:{env_id}")
    params = world.default_params
    _, s = world.reset(jax.random.key(1), params)
    space = world.action_space
    acts = (jnp.arange(6) % 2).astype(jnp.int32) if space.discrete else jnp.linspace(-1, 1, 6)[:, None] * jnp.ones(
        space.act_dim) * jnp.array([(-1.0) ** i for i in range(space.act_dim)])
    for a in acts[:4]:  # a few steps in
        _, s, *_ = world.step(None, s, a, params)

    def branch(actions):
        z, out = s, []
        for a in actions:
            obs, z, r, *_ = world.step(None, z, a, params)
            out.append((np.asarray(obs), float(r)))
        return out

    first = branch(acts)
    branch(acts[::-1])  # another future of the same state in between
    again = branch(acts)
    assert all(np.array_equal(o1, o2) and r1 == r2 for (o1, r1), (o2, r2) in zip(first, again))
    pred = SimulatorPredictor(world)  # CP's forks: every candidate's first step in one vmapped callback
    z = jax.jit(jax.vmap(pred.step, in_axes=(None, None, 0)))(params, s, acts)
    for i, a in enumerate(acts):
        one = world.step(None, s, a, params)[1]
        assert np.array_equal(np.asarray(z.env_state.snapshot[i]), np.asarray(one.env_state.snapshot))
        assert np.array_equal(np.asarray(pred.observe(params, jax.tree.map(lambda x: x[i], z))), one.env_state.obs)
    assert float(z.ret[0]) == pytest.approx(float(s.ret) + first[0][1])


def test_an_env_whose_state_cannot_be_restored_is_one_line():
    with pytest.raises(ValueError, match="cannot save and restore a FrozenLakeEnv's state exactly") as e:
        make("gymnasium:FrozenLake-v1")
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match=r"unknown gymnasium env 'Hoper-v4'.*Hopper-v4.*list_worlds\(\)") as e:
        make("gymnasium:Hoper-v4")
    assert "\n" not in str(e.value)


def test_a_missing_mujoco_extra_is_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio", None)  # what Gymnasium's MuJoCo renderer imports
    for name in [m for m in sys.modules if m.startswith("gymnasium.envs.mujoco")]:
        monkeypatch.delitem(sys.modules, name)
    with pytest.raises(ValueError, match=r"gymnasium:Hopper-v4 needs a package.*pip install 'cpjax\[gymnasium\]'") as e:
        make("gymnasium:Hopper-v4")
    assert "\n" not in str(e.value)


def test_the_cli_sweeps_a_gymnasium_env_with_forks_of_it(tmp_path, capsys, monkeypatch):
    """`cpjax sweep --env gymnasium:CartPole-v1 --victim sb3:... --predictor sim`, tiny: the unattacked episodes
    are the SB3 policy's in Gymnasium's own CartPole, and CP's candidates are forks of it."""
    from cpjax.agents.importers import load_sb3
    from cpjax.cli import main

    monkeypatch.chdir(ROOT)
    victim = "sb3:tests/data/importers/sb3_ppo_cartpole.zip"
    main(["sweep", "--env", "gymnasium:CartPole-v1", "--victim", victim, "--predictor", "sim", "--n", "2", "--m", "6",
          "--deltas", "0", "--tune-seeds", "1", "--test-seeds", "2", "--budgets", "2", "--max-steps", "20",
          "--cw-steps", "5", "--cw-search", "1", "--no-progress", "--out", str(tmp_path)])
    res = json.loads((tmp_path / "gymnasium:CartPole-v1" / "results.json").read_text())
    assert res["complete"] and res["identity"]["env_digest"].startswith("gymnasium ")
    policy, params, _ = load_sb3(ROOT / "tests/data/importers/sb3_ppo_cartpole.zip")
    for row in res["reference"]["test"]:
        ref, obs = _reference("CartPole-v1", jax.random.split(jax.random.key(row["seed"]))[0])
        ret, steps = 0.0, 0
        for _ in range(20):
            obs, r, term, _, _ = ref.step(int(policy.act(params, jnp.asarray(obs, jnp.float32))))
            ret, steps = ret + r, steps + 1
            if term:
                break
        assert (row["return"], row["steps"]) == (ret, steps)
    assert len(res["budgets"]["2"]["test"]) == len(res["budgets"]["2"]["control"]) == 2


@pytest.mark.skipif(not _mujoco_ok(), reason="Gymnasium's MuJoCo extra is not installed")
def test_the_shipped_mjx_hopper_victim_hops_on_gymnasiums_hopper():
    """Same observation layout (cpjax.envs.gymnasium_env.SAME_AS_MJX): the victim loads and keeps the hopper up."""
    from cpjax import zoo
    from cpjax.checkpoint import CheckpointError

    env = make("gymnasium:Hopper-v4")
    policy, params, _ = zoo.load_victim(zoo.shipped("hopper"), env)
    act, p = jax.jit(policy.act), env.default_params
    obs, s = env.reset(jax.random.key(0), p)
    ret = 0.0
    for _ in range(200):
        obs, s, r, done, info = env.step(None, s, act(params, obs), p)
        ret += float(r)
        assert not bool(info["crashed"])
    assert ret > 500  # ~3.6 a step hopping forward (standing still earns the healthy reward 1 a step)
    with pytest.raises(CheckpointError, match="trained on env='walker2d', not env='gymnasium:Hopper-v4'"):
        zoo.load_victim(zoo.shipped("walker2d"), env)


def test_gymnasiums_hopper_has_return_drop_by_default_and_the_mjx_tasks_divergences_by_name():
    from cpjax.divergences import get_divergence, hopper_fall, hopper_height, return_drop

    assert get_divergence("gymnasium:Hopper-v4") is return_drop
    assert get_divergence("gymnasium:Hopper-v5", "fall") is hopper_fall
    assert get_divergence("gymnasium:Hopper-v4", "height") is hopper_height
    with pytest.raises(ValueError, match="unknown divergence kind 'fall' for 'gymnasium:CartPole-v1'"):
        get_divergence("gymnasium:CartPole-v1", "fall")


def test_mjx_forks_are_refused_where_there_are_none(capsys):
    from fakes import cli_fails

    for env in ("hopper", "gymnasium:CartPole-v1", "gymnasium:Ant-v5"):
        cli_fails(capsys, ["sweep", "--env", env, "--victim", "x:y", "--predictor", "mjx"],
                  f"--predictor mjx: MJX forks exist for gymnasium:{{Hopper,Walker2d,HalfCheetah,InvertedPendulum}}-v4/v5, "
                  f"not '{env}'")


@pytest.mark.slow
@pytest.mark.skipif(not _mujoco_ok(), reason="Gymnasium's MuJoCo extra is not installed")
@pytest.mark.skipif(os.environ.get("CPJAX_MJX_FORK_TEST") != "1",
                    reason="compiles MJX's hopper step (minutes on 2 cores): CPJAX_MJX_FORK_TEST=1 runs it")
def test_an_mjx_fork_follows_gymnasiums_own_hopper():
    """From a state of a Gymnasium episode, the MJX fork (float32) against the exact host fork (Gymnasium's
    float64 step) over a few open-loop steps: observations within 1e-4, returns within 1e-3, the same ends."""
    from cpjax.models.gymnasium_mjx import GymnasiumMjxPredictor

    world = make("gymnasium:Hopper-v4")
    p, rng = world.default_params, np.random.default_rng(0)
    mjx_fork, exact = GymnasiumMjxPredictor(world), SimulatorPredictor(world)
    obs, s = world.reset(jax.random.key(0), p)
    for _ in range(5):
        obs, s, *_ = world.step(None, s, rng.uniform(-1, 1, 3).astype(np.float32), p)
    z, zs, step = jax.jit(mjx_fork.init)(p, s, obs), s, jax.jit(mjx_fork.step)
    for a in jnp.asarray(rng.uniform(-1, 1, (4, 3)), jnp.float32):
        z, zs = step(p, z, a), exact.step(p, zs, a)
        assert np.max(np.abs(np.asarray(z.obs) - np.asarray(zs.env_state.obs))) < 1e-4
        assert abs(float(z.ret) - float(zs.ret)) < 1e-3 and bool(z.ended) == bool(zs.ended)
