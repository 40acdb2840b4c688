"""Agents trained with Stable-Baselines3 and CleanRL, imported without torch and without unpickling.

The files under tests/data/importers/ were made by the real libraries (make_files.py there, not run
in CI); each ``.npz`` holds the outputs that library computed on its ``obs``.
"""

import io
import json
import os
import pickle
import zipfile
from pathlib import Path

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax import zoo
from cpjax.checkpoint import CheckpointError
from cpjax.agents.importers import ImporterError, UnsafeFileError, load_cleanrl, load_sb3, spec_digest
from cpjax.evaluation import natural_return
from cpjax.types import BoxSpace, DiscreteSpace, Policy

DATA = Path(__file__).parent / "data" / "importers"
TOL = 1e-5


class PendulumSpace:  # an env stand-in: what the importers check (obs size, action space)
    name, obs_dim, action_space = "pendulum", 3, BoxSpace(1, -2.0, 2.0)


def refs(name):
    with np.load(DATA / f"{name}.npz") as z:
        return {k: z[k] for k in z.files}


def outputs(policy, params, obs):
    flat = obs.reshape(len(obs), -1)
    raw = jax.vmap(policy.raw, (None, 0))(params, flat)
    act = jax.vmap(policy.act, (None, 0))(params, flat)
    return np.asarray(raw), np.asarray(act)


# name, loader, the reference the network's raw output is compared with
SB3 = [("sb3_ppo_cartpole", "logits"), ("sb3_dqn_cartpole", "q"), ("sb3_ppo_pendulum", "mean"),
       ("sb3_a2c_pendulum", "mean"), ("sb3_td3_pendulum", "tanh"), ("sb3_sac_pendulum", "tanh"), ("sb3_td3_driving", "tanh"),
       ("sb3_ppo_cnn", "logits"), ("sb3_dqn_cnn", "q")]
CLEANRL = [("cleanrl_ppo_continuous", "mean"), ("cleanrl_ppo_cartpole", "logits"), ("cleanrl_td3", None),
           ("cleanrl_ppo_atari", "logits")]


@pytest.mark.parametrize("name,key", SB3)
def test_sb3_agent_reproduces_sb3(name, key):
    vn = DATA / f"{name}_vecnormalize.pkl"
    policy, params, man = load_sb3(DATA / f"{name}.zip", vecnormalize=vn if vn.exists() else None)
    assert isinstance(policy, Policy) and man["source"] == "sb3"
    r = refs(name)
    raw, act = outputs(policy, params, r["obs"])
    err = np.abs(raw - r[key]).max()
    assert err <= TOL * max(1.0, np.abs(r[key]).max())
    assert err <= 1e-3 * r[key].std()  # small beside the outputs' spread (an untrained head's are ~1e-2)
    # predict(obs, deterministic=True): the same action (argmax, or the box-mapped/clipped value)
    if policy.action_space.discrete:
        np.testing.assert_array_equal(act, r["action"])
    else:
        assert np.abs(act - r["action"].reshape(act.shape)).max() <= TOL
    if "log_std" in r:
        assert np.abs(params["log_std"] - r["log_std"]).max() <= TOL


def test_sb3_vecnormalize_is_honoured():
    """The PPO Pendulum agent was trained on VecNormalize: its references are of *raw* observations."""
    path, vn = DATA / "sb3_ppo_pendulum.zip", DATA / "sb3_ppo_pendulum_vecnormalize.pkl"
    r = refs("sb3_ppo_pendulum")
    with_stats, without = load_sb3(path, vecnormalize=vn), load_sb3(path)
    assert with_stats[0].normalized and with_stats[0].clip_obs == 5.0 and not without[0].normalized
    assert np.abs(outputs(*without[:2], r["obs"])[0] - r["mean"]).max() > 100 * TOL  # the stats matter
    # cpjax's convention for a normalising victim: params["obs_norm"] = {mean, std}, the unit of an ε budget
    from cpjax.attacks.pgd import victim_obs_scale

    std = with_stats[1]["obs_norm"]["std"]
    assert std.shape == (3,) and np.array_equal(victim_obs_scale(with_stats[1], 3), std)


@pytest.mark.parametrize("name,key", CLEANRL)
def test_cleanrl_agent_reproduces_cleanrl(name, key):
    env = PendulumSpace() if name == "cleanrl_ppo_continuous" else None
    policy, params, man = load_cleanrl(DATA / f"{name}.cleanrl_model", env)
    assert isinstance(policy, Policy) and man["source"] == "cleanrl"
    r = refs(name)
    raw, act = outputs(policy, params, r["obs"])
    if key is None:  # td3's Actor returns the action itself
        assert policy.action_space == BoxSpace(1, -2.0, 2.0)
        assert np.abs(act - r["action"]).max() <= TOL
        return
    err = np.abs(raw - r[key]).max()
    assert err <= TOL * max(1.0, np.abs(r[key]).max()) and err <= 1e-3 * r[key].std()
    if "log_std" in r:
        assert np.abs(params["log_std"] - r["log_std"][0]).max() <= TOL
    if policy.action_space.discrete:
        np.testing.assert_array_equal(act, np.argmax(r[key], -1))


def test_cleanrl_observation_statistics():
    """CleanRL's NormalizeObservation statistics, given beside the file: (obs - mean) / sqrt(var + eps), clipped."""
    mean, var = np.array([0.5, -1.0, 2.0], np.float32), np.array([4.0, 0.25, 9.0], np.float32)
    path = DATA / "cleanrl_ppo_continuous.cleanrl_model"
    plain, p0, _ = load_cleanrl(path, PendulumSpace())
    normed, p1, _ = load_cleanrl(path, PendulumSpace(), obs_norm={"mean": mean, "var": var, "clip": 1.5})
    obs = refs("cleanrl_ppo_continuous")["obs"]
    want = np.clip((obs - mean) / np.sqrt(var + 1e-8), -1.5, 1.5)
    got = jax.vmap(normed.raw, (None, 0))(p1, obs)
    np.testing.assert_allclose(got, jax.vmap(plain.raw, (None, 0))(p0, want), atol=1e-6)


# ----------------------------------------------------------------------------------- refusals
class _RunsCode:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def _torch_zip(pickled: bytes) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("archive/data.pkl", pickled)
        z.writestr("archive/byteorder", "little")
    return buf.getvalue()


def test_a_file_that_would_run_code_is_refused_unrun(tmp_path):
    marker = tmp_path / "ran"
    evil = pickle.dumps({"action_net.weight": _RunsCode(marker)})
    # an SB3 zip whose policy.pth would call os.system when torch.load-ed
    real = zipfile.ZipFile(DATA / "sb3_ppo_cartpole.zip")
    sb3 = tmp_path / "evil.zip"
    with zipfile.ZipFile(sb3, "w") as z:
        z.writestr("data", real.read("data"))
        z.writestr("policy.pth", _torch_zip(evil))
    with pytest.raises(UnsafeFileError, match=r"evil\.zip:policy\.pth: refusing to unpickle global '(posix|os)\.system'") as e:
        load_sb3(sb3)
    assert "\n" not in str(e.value)
    # the same as a CleanRL model, and as a VecNormalize file
    crl = tmp_path / "evil.cleanrl_model"
    crl.write_bytes(_torch_zip(evil))
    with pytest.raises(UnsafeFileError, match=r"evil\.cleanrl_model: refusing .*system"):
        load_cleanrl(crl)
    vn = tmp_path / "evil_vecnormalize.pkl"
    vn.write_bytes(pickle.dumps(_RunsCode(marker)))
    with pytest.raises(UnsafeFileError, match="system"):
        load_sb3(DATA / "sb3_ppo_cartpole.zip", vecnormalize=vn)
    # the real unpickler would have run it: the test's pickle is not a dud
    assert not marker.exists()
    pickle.loads(evil)
    assert marker.exists()


def test_other_globals_and_formats_are_refused(tmp_path):
    # builtins.eval through a reduce, inside an otherwise plausible state dict
    class Eval:
        def __reduce__(self):
            return eval, ("1 + 1",)

    f = tmp_path / "eval.cleanrl_model"
    f.write_bytes(_torch_zip(pickle.dumps({"w": Eval()})))
    with pytest.raises(UnsafeFileError, match="builtins.eval"):
        load_cleanrl(f)
    cyclic = []
    cyclic.append(cyclic)
    f.write_bytes(_torch_zip(pickle.dumps({"w": cyclic})))
    with pytest.raises(ImporterError, match="not a state_dict"):
        load_cleanrl(f)
    legacy = tmp_path / "legacy.cleanrl_model"  # torch's pre-1.6 format is a bare pickle: not read
    legacy.write_bytes(pickle.dumps({"w": 1}))
    with pytest.raises(CheckpointError, match="not a torch.save zip"):
        load_cleanrl(legacy)


def test_wrong_architecture_or_env_is_one_line():
    with pytest.raises(ImporterError, match=r"cleanrl_wrong_arch.cleanrl_model: not a CleanRL agent .*weight_ih_l0") as e:
        load_cleanrl(DATA / "cleanrl_wrong_arch.cleanrl_model")
    assert "\n" not in str(e.value)
    with pytest.raises(ImporterError, match=r"observes \(4,\) \(4 values\), env 'pendulum' gives obs_dim=3"):
        load_sb3(DATA / "sb3_ppo_cartpole.zip", PendulumSpace())
    with pytest.raises(ImporterError, match="holds no action bounds"):
        load_cleanrl(DATA / "cleanrl_ppo_continuous.cleanrl_model")
    with pytest.raises(ImporterError, match="not a Stable-Baselines3 save"):
        load_sb3(DATA / "cleanrl_ppo_cartpole.cleanrl_model")
    with pytest.raises(ImporterError, match=r"does not exist \(expected sb3:AGENT_FILE"):
        zoo.load_any_victim("sb3:nothing.zip", "cartpole", None)


# ------------------------------------------------------------------------ an imported victim at work
@flax.struct.dataclass
class _CartState:
    x: jax.Array  # [4] position, velocity, angle, angular velocity
    t: jax.Array


@flax.struct.dataclass
class _CartParams:
    max_steps: int = flax.struct.field(pytree_node=False, default=200)


class CartPole:
    """Gymnasium's CartPole-v1 dynamics (Euler, tau 0.02) as a pure cpjax env."""

    name, obs_dim, action_space = "cartpole", 4, DiscreteSpace(2)
    default_params = _CartParams()

    def observe(self, state, params):
        return state.x

    def reset(self, key, params):
        s = _CartState(jax.random.uniform(key, (4,), minval=-0.05, maxval=0.05), jnp.int32(0))
        return s.x, s

    def step(self, key, state, action, params):
        x, v, th, w = state.x
        force = jnp.where(action == 1, 10.0, -10.0)
        cos, sin = jnp.cos(th), jnp.sin(th)
        tmp = (force + 0.05 * w**2 * sin) / 1.1
        wacc = (9.8 * sin - cos * tmp) / (0.5 * (4.0 / 3.0 - 0.1 * cos**2 / 1.1))
        xacc = tmp - 0.05 * wacc * cos / 1.1
        s = _CartState(jnp.stack([x + 0.02 * v, v + 0.02 * xacc, th + 0.02 * w, w + 0.02 * wacc]), state.t + 1)
        fell = (jnp.abs(s.x[0]) > 2.4) | (jnp.abs(s.x[2]) > 0.2095)
        truncated = (s.t >= params.max_steps) & ~fell
        return s.x, s, jnp.float32(1.0), fell | truncated, {"crashed": fell, "truncated": truncated}


def test_sb3_ppo_cartpole_is_a_cpjax_victim(tmp_path):
    env = CartPole()
    spec = f"sb3:{DATA / 'sb3_ppo_cartpole.zip'}"
    policy, params, man = zoo.load_any_victim(spec, env.name, env)
    assert man["env"] == "cartpole" and man["head"] == "logits"
    # the trained SB3 agent balances in cpjax's episode driver (the same one every study uses)
    nat = natural_return(env, env.default_params, policy, params, seeds=4, max_steps=200)
    assert nat["return_mean"] >= 190, nat  # 200 on these seeds
    # a perturbation can flip its choice: the imported output is differentiable in the observation
    obs = jnp.array([0.0, 0.0, 0.05, 0.0])
    a = int(policy.act(params, obs))
    cw, hyper = zoo.build_perturbation(policy, env, "cw", 40, 3)
    res = cw(params, obs, jnp.int32(1 - a), hyper)
    assert bool(res.success) and int(policy.act(params, res.adv_obs)) == 1 - a
    # the run identity is the file's content; every study takes the spec as "not a checkpoint path"
    assert zoo.is_factory(spec)
    digest = zoo.victim_digest(spec, env.name)
    assert digest == spec_digest(spec)
    copy = tmp_path / "agent.zip"
    copy.write_bytes((DATA / "sb3_ppo_cartpole.zip").read_bytes() + b"\0")
    assert spec_digest(f"sb3:{copy}") != digest


def test_sb3_victim_through_the_attack_factory():
    """``--victim sb3:PATH`` as the CLI's verbs take it: the attack is assembled around the imported agent."""
    spec = f"sb3:{DATA / 'sb3_td3_driving.zip'}"
    setup = zoo.build_cp_attack("driving", victim=spec, predictor="sim", action_set_size=5)
    assert setup.victim_manifest["source"] == "sb3" and setup.victim_manifest["head"] == "squashed"
    r = refs("sb3_td3_driving")
    act = jax.vmap(setup.policy.act, (None, 0))(setup.victim_params, r["obs"])
    assert np.abs(np.asarray(act) - r["action"]).max() <= TOL


def test_the_importers_need_neither_torch_nor_the_libraries():
    import ast
    import sys

    src = Path(__file__).resolve().parents[1] / "cpjax" / "agents" / "importers"
    mods = {n.split(".")[0] for f in src.glob("*.py") for node in ast.walk(ast.parse(f.read_text()))
            for n in ([a.name for a in node.names] if isinstance(node, ast.Import) else
                      [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])}
    assert not mods & {"torch", "stable_baselines3", "cleanrl", "gymnasium", "cloudpickle"}, mods
    load_sb3(DATA / "sb3_ppo_pendulum.zip", vecnormalize=DATA / "sb3_ppo_pendulum_vecnormalize.pkl")
    assert "torch" not in sys.modules and "stable_baselines3" not in sys.modules


def test_shipped_files_are_small():
    sizes = {p.name: p.stat().st_size for p in DATA.iterdir()}
    assert all(s <= 1_000_000 for s in sizes.values()), sizes
    assert sum(sizes.values()) <= 5_000_000
