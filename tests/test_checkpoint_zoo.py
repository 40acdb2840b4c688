import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax import checkpoint, zoo
from cpjax.checkpoint import CheckpointError
from cpjax.envs import make


def test_roundtrip_and_mismatch(tmp_path):
    tree = {"a": jnp.arange(3.0), "b": {"c": jnp.ones((2, 2))}}
    checkpoint.save(tmp_path / "x", tree, {"env": "driving"})
    back, man = checkpoint.load(tmp_path / "x", tree, expect={"env": "driving"})
    np.testing.assert_array_equal(np.asarray(back["b"]["c"]), np.ones((2, 2)))
    with pytest.raises(CheckpointError, match="env='driving', expected env='hopper'"):
        checkpoint.load(tmp_path / "x", tree, expect={"env": "hopper"})
    with pytest.raises(CheckpointError, match="shape"):
        checkpoint.load(tmp_path / "x", {"a": jnp.arange(4.0), "b": {"c": jnp.ones((2, 2))}})
    with pytest.raises(CheckpointError, match="does not exist"):
        checkpoint.load(tmp_path / "nothing", tree)
    # never pickle: the blob is msgpack and the manifest is JSON
    assert json.loads((tmp_path / "x.json").read_text())["env"] == "driving"


def test_shipped_driving_victim_loads_and_rejects_other_env():
    env = make("driving")
    policy, params, man = zoo.load_victim(zoo.resolve(None, "driving", "victim"), env)
    assert man["algo"] == "ddpg" and man["env"] == "driving"
    obs, _ = env.reset(jax.random.key(0), env.default_params)
    a = policy.act(params, obs)
    assert a.shape == (1,) and bool(jnp.all(jnp.abs(a) <= 1.0))
    with pytest.raises(CheckpointError, match="not env='driving-discrete'"):
        zoo.load_victim(zoo.resolve(None, "driving", "victim"), make("driving-discrete"))


def test_shipped_model_loads():
    env = make("driving")
    model, params, man = zoo.load_model(zoo.resolve(None, "driving", "model"), env)
    assert man["env"] == "driving" and len(model.hidden) == 4
    obs, _ = env.reset(jax.random.key(0), env.default_params)
    assert model.step(params, obs, jnp.zeros((1,))).shape == obs.shape


def test_unknown_names_are_named():
    with pytest.raises(ValueError, match="unknown env 'ant'"):
        make("ant")
    with pytest.raises(ValueError, match="no shipped victim for env 'ant'"):
        zoo.resolve(None, "ant", "victim")
    with pytest.raises(ValueError, match="unknown predictor 'oracle'"):
        zoo.build_cp_attack("driving", predictor="oracle")


def test_manifests_record_paths_relative_to_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    assert zoo.recorded_path(tmp_path / "runs" / "victim") == "runs/victim"
    assert zoo.recorded_path("runs/victim") == "runs/victim"
    outside = tmp_path.parent / "elsewhere" / "victim"
    assert zoo.recorded_path(outside) == str(outside)
