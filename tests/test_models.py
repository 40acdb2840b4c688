import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.models.dynamics import LearnedModel, Normalizer, SimulatorPredictor
from cpjax.models.train import ModelTrainConfig, collect_transitions, evaluate_model, split_holdout, train_model

from fakes import CliffEnv, ZeroPolicy


@pytest.fixture(scope="module")
def cliff_data():
    env = CliffEnv()
    policy = ZeroPolicy(env.action_space)
    data = collect_transitions(jax.random.key(0), env, env.default_params, policy, None, num_envs=16, steps=64, random_prob=0.5)
    return env, data


def test_collect_shapes_and_exploration(cliff_data):
    env, data = cliff_data
    assert data.obs.shape == (64, 16, 2) and data.action.shape == (64, 16, 1) and data.done.shape == (64, 16)
    # the zero policy never moves; exploration must put other actions in the data
    assert np.mean(np.abs(np.asarray(data.action)) > 0.05) > 0.3
    # next_obs is the real successor: x' = x + gain(t) * a
    t = np.asarray(data.obs[..., 1])
    gain = np.where(t == 5, 10.0, 0.1)
    np.testing.assert_allclose(np.asarray(data.next_obs[..., 0]), np.asarray(data.obs[..., 0]) + gain * np.asarray(data.action[..., 0]), rtol=1e-5, atol=1e-5)


def test_training_beats_untrained_and_persistence(cliff_data):
    env, data = cliff_data
    train, test = split_holdout(data, 0.25)
    model = LearnedModel(env.obs_dim, env.action_space, hidden=(32, 32, 32, 32))
    untrained = model.init_params(jax.random.key(0))
    params, hist = train_model(model, train, ModelTrainConfig(epochs=40, batch_size=64, lr=3e-3), progress=False)
    assert hist["train_loss"][-1] < 0.5 * hist["train_loss"][0]
    ev = evaluate_model(model, params, test, horizons=(1, 3))
    ev0 = evaluate_model(model, untrained, test, horizons=(1,))
    assert ev["mse_1"] < ev0["mse_1"]
    assert ev["rel_1"] < 1.0  # beats "nothing changes"
    assert ev["mse_3"] >= 0.0 and np.isfinite(ev["mse_3"])


def test_learned_model_is_a_predictor_like_the_simulator():
    env = CliffEnv()
    model = LearnedModel(env.obs_dim, env.action_space)
    params = model.init_params(jax.random.key(0))
    obs, state = env.reset(jax.random.key(0), env.default_params)
    z = model.init(params, state, obs)
    z1 = model.step(params, z, jnp.ones((1,)))
    assert z1.shape == obs.shape
    sim = SimulatorPredictor(env)
    zs = sim.init(env.default_params, state, obs)
    o1 = sim.observe(env.default_params, sim.step(env.default_params, zs, jnp.ones((1,))))
    assert o1.shape == obs.shape
    # zero-initialised output layer + identity normalisers: the untrained model predicts "no change"
    np.testing.assert_allclose(np.asarray(z1), np.asarray(obs))


def test_normalizer_roundtrip():
    x = jax.random.normal(jax.random.key(1), (100, 3)) * jnp.array([1.0, 10.0, 0.0]) + 5.0
    n = Normalizer.fit(x)
    np.testing.assert_allclose(np.asarray(n.inverse(n(x))), np.asarray(x), rtol=1e-5, atol=1e-4)
    assert float(n.std[2]) > 0  # a constant feature gets the minimum std, not zero
