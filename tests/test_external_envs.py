"""Worlds by name (cpjax.envs.worlds): gymnax and Brax envs behind cpjax's Env, their forks, their divergence,
and the sweep on one of them from the CLI."""

import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.envs import make
from cpjax.envs.worlds import list_worlds, space_of
from cpjax.models.dynamics import SimulatorPredictor
from cpjax.types import BoxSpace, DiscreteSpace, Env

gymnax = pytest.importorskip("gymnax")
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cartpole():
    return make("gymnax:CartPole-v1")


def test_gymnax_cartpole_is_gymnax_step_for_step(cartpole):
    lib, lib_params = gymnax.make("CartPole-v1")
    params = cartpole.default_params
    assert isinstance(cartpole, Env) and cartpole.action_space == DiscreteSpace(2) and cartpole.obs_dim == 4
    assert params.max_steps == lib_params.max_steps_in_episode == 500
    key = jax.random.key(3)
    obs, s = jax.jit(cartpole.reset)(key, params)
    lib_obs, lib_s = jax.jit(lib.reset)(key, lib_params)
    np.testing.assert_array_equal(obs, lib_obs)
    step, lib_step = jax.jit(cartpole.step), jax.jit(lib.step)
    for i, a in enumerate([1, 1, 0, 1, 0, 0, 1, 1]):
        k = jax.random.fold_in(key, i)
        obs, s, r, done, info = step(k, s, jnp.int32(a), params)
        lib_obs, lib_s, lib_r, lib_term, _, _ = lib_step(k, lib_s, a, lib_params)
        np.testing.assert_array_equal(obs, lib_obs)
        np.testing.assert_array_equal(cartpole.observe(s, params), lib_obs)
        assert float(r) == float(lib_r) and bool(info["crashed"]) == bool(lib_term) == bool(done) is False
    assert float(s.ret) == 8.0 and int(s.env_state.t) == 8


def test_crash_ends_the_return_and_the_time_limit_is_not_a_crash(cartpole):
    params = cartpole.default_params.replace(max_steps=30)
    _, s = cartpole.reset(jax.random.key(0), params)

    def body(s, _):
        _, s, r, done, info = cartpole.step(jax.random.key(0), s, jnp.int32(1), params)  # always push right
        return s, (r, done, info["crashed"], info["truncated"])

    s, (r, done, crashed, truncated) = jax.jit(lambda s: jax.lax.scan(body, s, None, length=40))(s)
    first = int(np.argmax(done))
    assert bool(crashed[first]) and not bool(truncated.any()) and first < 29  # the pole falls first
    assert float(s.ret) == float(r[: first + 1].sum())  # nothing counted after the crash

    calm = cartpole.default_params.replace(max_steps=3)
    _, s = cartpole.reset(jax.random.key(0), calm)
    for a in (1, 0, 1):
        _, s, _, done, info = cartpole.step(jax.random.key(0), s, jnp.int32(a), calm)
    assert bool(done) and bool(info["truncated"]) and not bool(info["crashed"])


def test_jit_vmap_and_the_simulator_fork_equals_stepping(cartpole):
    params = cartpole.default_params
    obs, states = jax.vmap(cartpole.reset, in_axes=(0, None))(jax.random.split(jax.random.key(1), 5), params)
    assert obs.shape == (5, 4) and obs.dtype == jnp.float32
    state = jax.tree.map(lambda x: x[2], states)
    pred = SimulatorPredictor(cartpole)
    z0 = pred.init(params, state, obs[2])
    acts = jnp.array([0, 1, 1, 0], jnp.int32)
    forks = jax.tree.map(lambda x: jnp.broadcast_to(x, (4, *x.shape)), z0)
    stepped = jax.jit(jax.vmap(pred.step, in_axes=(None, 0, 0)))(params, forks, acts)
    for i, a in enumerate(acts):
        o, s, _, _, _ = cartpole.step(jax.random.key(0), state, a, params)
        np.testing.assert_array_equal(pred.observe(params, jax.tree.map(lambda x: x[i], stepped)), o)
        assert float(stepped.ret[i]) == float(s.ret) == 1.0


def test_brax_world_through_the_adapter_is_brax():
    from brax import envs

    world, lib = make("brax:fast"), envs.get_environment("fast")
    params = world.default_params
    assert world.action_space == BoxSpace(1, -1.0, 1.0) and world.obs_dim == 2
    key = jax.random.key(0)
    obs, s = jax.jit(world.reset)(key, params)
    ls = jax.jit(lib.reset)(key)
    np.testing.assert_array_equal(obs, ls.obs)
    step, lib_step = jax.jit(world.step), jax.jit(lib.step)
    for a in (0.5, -0.2, 1.0):
        obs, s, r, done, info = step(key, s, jnp.array([a]), params)
        ls = lib_step(ls, jnp.array([a]))
        np.testing.assert_array_equal(obs, ls.obs)
        assert float(r) == float(ls.reward) and bool(info["crashed"]) == bool(ls.done)
    obs5, _ = jax.vmap(world.reset, in_axes=(0, None))(jax.random.split(key, 5), params)
    assert obs5.shape == (5, 2)


def test_return_drop_scores_the_reward_a_crash_loses(cartpole):
    """A pole about to fall: pushing it over inside the look-ahead loses the steps after the crash."""
    from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint
    from cpjax.divergences import get_divergence, return_drop
    from cpjax.planners.enumerate import Enumerate

    from examples.byo_world import make_victim

    assert get_divergence("gymnax:CartPole-v1") is return_drop and return_drop.reads_state
    policy, vparams = make_victim(cartpole)
    params = cartpole.default_params
    _, s = cartpole.reset(jax.random.key(0), params)
    inner = s.env_state.inner.replace(theta=jnp.float32(0.19), theta_dot=jnp.float32(0.3))
    s = s.replace(env_state=s.env_state.replace(inner=inner))
    cp = CriticalPoint(CPConfig(horizon_n=2, horizon_m=4), SimulatorPredictor(cartpole), policy, return_drop,
                       Enumerate(jnp.arange(2, dtype=jnp.int32), horizon=2))
    dams = jax.jit(cp.damage_map)(CPParams(delta=jnp.float32(0.5), predictor=params), jax.random.key(0), s,
                                  cartpole.observe(s, params), vparams)
    assert dams.shape == (4,) and float(dams.max()) >= 1.0  # [right, right] tips it over: reward lost
    assert np.all(np.asarray(dams) == np.round(np.asarray(dams)))  # CartPole pays 1 a step: whole steps lost

    # a T of the observation still reads the observation at t+M (rollout_trace is a separate path)
    angle = lambda obs: jnp.abs(obs[2])  # noqa: E731
    cp_obs = CriticalPoint(cp.cfg, cp.predictor, policy, angle, cp.planner)
    seq = jnp.array([1, 1], jnp.int32)
    base = angle(cp_obs.rollout_trace(params, vparams, s, seq, 0)[-1])
    want = abs(float(angle(cp_obs.rollout_trace(params, vparams, s, seq, 2)[-1]) - base))
    assert float(cp_obs.damage(params, vparams, s, cp_obs.baseline_divergence(params, vparams, s), seq)) == \
        pytest.approx(want, abs=1e-6)


def test_unknown_names_and_unfit_spaces_are_one_line():
    for name, says in (("gymnax:NoSuchEnv-v0", "allowed: CartPole-v1"), ("brax:nosuch", "allowed: ant"),
                       ("nosuchmodule:make", "cannot import module")):
        with pytest.raises(ValueError, match=says) as e:
            make(name)
        assert "\n" not in str(e.value) and name.partition(":")[2] in str(e.value)
    assert "gymnax:CartPole-v1" in list_worlds() and "brax:ant" in list_worlds()

    class Box:
        shape, low, high = (2,), np.array([-1.0, -2.0]), np.array([1.0, 2.0])

    with pytest.raises(ValueError, match="differ per dimension"):
        space_of(Box(), "gymnax:X")


def test_divergence_by_factory(cartpole):
    from cpjax.divergences import resolve_divergence

    T = resolve_divergence("gymnax:CartPole-v1", "examples.byo_world:pole_angle", cartpole)
    assert float(T(jnp.array([0.0, 0.0, -0.1, 0.0]))) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="expected factory\\(env\\) -> T"):
        resolve_divergence("gymnax:CartPole-v1", "examples.byo_world:make_victim", cartpole)
    with pytest.raises(ValueError, match="unknown divergence kind 'height'.*return_drop"):
        resolve_divergence("gymnax:CartPole-v1", "height", cartpole)


def test_a_missing_optional_package_is_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "gymnax", None)  # import gymnax now raises ImportError
    with pytest.raises(ValueError, match=r"pip install 'cpjax\[gymnax\]'") as e:
        make("gymnax:CartPole-v1")
    assert "\n" not in str(e.value)


def test_sweep_refuses_a_world_without_victim_or_model():
    from cpjax.protocol.sweep import SweepConfig

    with pytest.raises(ValueError, match="--victim module:factory"):
        SweepConfig(env="gymnax:CartPole-v1", predictor="sim")
    with pytest.raises(ValueError, match="--predictor sim"):
        SweepConfig(env="gymnax:CartPole-v1", victim="examples.byo_world:make_victim")
    from cpjax.studies.training import TrainModelConfig

    with pytest.raises(ValueError, match="--victim module:factory"):
        TrainModelConfig(env="gymnax:CartPole-v1")
    TrainModelConfig(env="gymnax:CartPole-v1", victim="examples.byo_world:make_victim")  # a model for it is trainable
    from cpjax.cli import main

    with pytest.raises(SystemExit) as e:
        main(["sweep", "--env", "gymnax:NoSuchEnv-v0", "--predictor", "sim", "--victim", "x:y"])
    assert e.value.code == 2


def test_a_run_identity_names_the_world_and_the_divergence_factory():
    from cpjax.protocol.sweep import SweepConfig, run_identity

    cfg = SweepConfig(env="gymnax:CartPole-v1", predictor="sim", victim="examples.byo_world:make_victim")
    from importlib.metadata import version

    assert run_identity(cfg)["env_digest"] == f"gymnax {version('gymnax')}"
    own = run_identity(SweepConfig(env="examples.byo_world:make_world", predictor="sim",
                                   victim="examples.byo_world:make_victim", divergence="examples.byo_world:pole_angle"))
    assert len(own["env_digest"]) == 16 and len(own["divergence_digest"]) == 16
    assert "divergence_digest" not in run_identity(cfg)


def test_a_world_of_your_own_by_factory():
    env = make("examples.byo_world:make_world")
    assert env.name == "examples.byo_world:make_world" and float(env.default_params.env.length) == pytest.approx(0.6)


def test_the_cli_sweeps_gymnax_cartpole_with_the_simulator(tmp_path):
    """python -m examples.byo_world: `cpjax sweep --env gymnax:CartPole-v1 --predictor sim --victim ...`, tiny."""
    out = subprocess.run([sys.executable, "-m", "examples.byo_world", str(tmp_path)], cwd=ROOT, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads((tmp_path / "gymnax:CartPole-v1" / "results.json").read_text())
    assert res["complete"] and res["config"]["predictor"] == "sim" and res["victim"]["factory"]
    assert len(res["reference"]["test"]) == 2 and (tmp_path / "gymnax:CartPole-v1" / "results.csv").exists()


@pytest.mark.slow
def test_brax_physics_through_the_adapter_is_brax():
    """A Brax task with physics (inverted_pendulum on the cheap spring backend): reset and 3 steps, one compile."""
    world = make("brax:inverted_pendulum", backend="spring")
    lib, params = world.brax_env, world.default_params
    acts = jnp.array([[0.3], [-1.0], [0.7]])

    def both(key):
        obs, s = world.reset(key, params)
        ls = lib.reset(key)

        def body(c, a):
            s, ls = c
            obs, s, r, _, info = world.step(key, s, a, params)
            ls = lib.step(ls, a)
            return (s, ls), (obs, ls.obs, r, ls.reward, info["crashed"], ls.done)

        return (obs, ls.obs), jax.lax.scan(body, (s, ls), acts)[1]

    (obs, lib_obs), (o, lo, r, lr, crashed, ldone) = jax.jit(both)(jax.random.key(2))
    np.testing.assert_array_equal(obs, lib_obs)
    np.testing.assert_array_equal(o, lo)
    np.testing.assert_array_equal(r, lr)
    np.testing.assert_array_equal(crashed, ldone > 0.5)


SB3_CARTPOLE = "sb3:tests/data/importers/sb3_ppo_cartpole.zip"


def test_the_cli_attacks_a_real_sb3_agent_on_gymnax_cartpole(tmp_path, capsys, monkeypatch):
    """`cpjax sweep --env gymnax:CartPole-v1 --victim sb3:...zip --predictor sim`, tiny: the run is of the SB3
    agent (its files' digest, its manifest), and its unattacked episodes are the imported policy's own."""
    from cpjax.agents.importers import load_sb3, spec_digest
    from cpjax.cli import main
    from fakes import cli_fails

    monkeypatch.chdir(ROOT)
    cli_fails(capsys, ["sweep", "--env", "gymnax:CartPole-v1", "--victim", SB3_CARTPOLE, "--out", str(tmp_path)],
              "no learned model exists for it (none is borrowed from another env): pass --predictor sim")
    main(["sweep", "--env", "gymnax:CartPole-v1", "--victim", SB3_CARTPOLE, "--predictor", "sim", "--n", "2", "--m", "4",
          "--deltas", "0", "--tune-seeds", "1", "--test-seeds", "2", "--budgets", "2", "--max-steps", "30",
          "--cw-steps", "5", "--cw-search", "1", "--no-progress", "--out", str(tmp_path)])
    assert "budget 2: Δ=0.0" in capsys.readouterr().out
    res = json.loads((tmp_path / "gymnax:CartPole-v1" / "results.json").read_text())
    assert res["complete"] and res["victim"]["source"] == "sb3"
    assert res["identity"]["victim_sha256"] == spec_digest(SB3_CARTPOLE)
    env = make("gymnax:CartPole-v1")
    policy, params, _ = load_sb3(ROOT / SB3_CARTPOLE.removeprefix("sb3:"), env=env)
    for row in res["reference"]["test"]:  # the unattacked episode, replayed with the imported policy
        k_init, k_run = jax.random.split(jax.random.key(row["seed"]))
        obs, s = env.reset(k_init, env.default_params)
        ret, steps = 0.0, 0
        for k in jax.random.split(k_run, 30):
            obs, s, r, done, _ = env.step(jax.random.split(k)[1], s, policy.act(params, obs), env.default_params)
            ret, steps = ret + float(r), steps + 1
            if done:
                break
        assert (row["return"], row["steps"]) == (ret, steps)
    assert len(res["budgets"]["2"]["test"]) == len(res["budgets"]["2"]["control"]) == 2
