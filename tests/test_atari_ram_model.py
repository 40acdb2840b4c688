"""The Atari RAM prediction model (cpjax.models.ram): trained on a policy's experience of the real
game it predicts the ball better than "nothing changes"; behind the Predictor protocol it feeds CP
with N = M = 2 (every sequence scored) and refuses M > N; its checkpoint round-trips through the zoo."""
from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("ale_py")

from test_atari import Tracker  # noqa: E402

from cpjax import zoo  # noqa: E402
from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint  # noqa: E402
from cpjax.divergences import get_divergence  # noqa: E402
from cpjax.envs import make  # noqa: E402
from cpjax.envs.atari_ram import RAM_SIZE, breakout_positions, pong_positions  # noqa: E402
from cpjax.models.ram import RAMModel, collect_ram_transitions  # noqa: E402
from cpjax.models.train import ModelTrainConfig, rollout_last, split_holdout, train_model  # noqa: E402
from cpjax.planners.enumerate import Enumerate  # noqa: E402

DECODE = {"pong": pong_positions, "breakout": breakout_positions}


def tracker_factory(env):
    """A ``module:factory`` victim for the zoo and the CLI: the RAM tracker of test_atari."""
    return Tracker(env.name.removesuffix("-jax")), None


@pytest.fixture(scope="module", params=["pong", "breakout"])
def trained(request):
    game = request.param
    env = make(game)
    data = collect_ram_transitions(0, env, Tracker(game), None, num_games=5, steps=1000, progress=False)
    train, test = split_holdout(data, 0.2)
    model = RAMModel.create(env.action_space)
    params, _ = train_model(model.model, train, ModelTrainConfig(epochs=30, batch_size=128, min_std=1.0), progress=False)
    return game, env, model, params, data, test


def test_collected_transitions_are_the_games_steps(trained):
    """Each recorded transition is the real game's: the next RAM of one step is the next step's RAM."""
    game, env, _, _, data, _ = trained
    assert data.obs.shape == (1000, 5, RAM_SIZE) and data.action.shape == (1000, 5)
    same = ~np.asarray(data.done[:-1])
    np.testing.assert_array_equal(np.asarray(data.next_obs[:-1])[same], np.asarray(data.obs[1:])[same])
    assert np.asarray(data.action).min() >= 0 and np.asarray(data.action).max() < env.action_space.n
    assert np.asarray(data.obs).min() >= 0 and np.asarray(data.obs).max() <= 255


def test_model_predicts_the_ball_better_than_persistence(trained):
    """On held-out games the 1- and 2-step predicted ball position (decoded from the predicted RAM)
    is clearly closer to the real one than the persistence prediction "the ball stays where it is"
    (median pixel error; the ball moves ~6 px per agent step)."""
    game, _, model, params, _, test = trained
    decode = DECODE[game]
    for h in (1, 2):
        t_len, b = test.obs.shape[:2]
        starts = np.arange(t_len - h + 1)
        ok = np.array([[not np.asarray(test.done[s:s + h - 1, j]).any() for j in range(b)] for s in starts])
        acts = np.stack([np.asarray(test.action[s:s + h]) for s in starts])  # [S, h, B]
        pred = jax.vmap(jax.vmap(lambda o, a: rollout_last(model.model, params, o, a), (0, 1)), (0, 0))(
            test.obs[starts], jnp.asarray(acts))
        true = np.asarray(test.next_obs)[starts + h - 1]
        start = np.asarray(test.obs)[starts]
        p, t, s0 = decode(pred), decode(jnp.asarray(true)), decode(jnp.asarray(start))
        live = ok & (np.asarray(t.in_play) > 0.5) & (np.asarray(s0.in_play) > 0.5)
        assert live.sum() > 100
        err = lambda a, c: np.median(np.hypot(*(np.asarray(x)[live] - np.asarray(y)[live] for x, y in  # noqa: E731
                                               ((a.ball_x, c.ball_x), (a.ball_y, c.ball_y)))))
        assert err(p, t) < 0.8 * err(s0, t), (game, h, err(p, t), err(s0, t))


def test_ram_model_feeds_cp_with_n_equal_m(trained):
    """CP (N = M = 2) on the RAM model scores all |A|^2 sequences; the frames stay those of time t."""
    game, env, model, params, _, _ = trained
    params_env = env.default_params
    obs, state = env.reset(jax.random.key(3), params_env)
    for _ in range(30):
        obs, state, *_ = env.step(None, state, 1, params_env)
    n = env.action_space.n
    cp = CriticalPoint(CPConfig(horizon_n=2, horizon_m=2), model, Tracker(game), get_divergence(game, "default"),
                       Enumerate(np.arange(n), 2))
    dams = np.asarray(cp.damage_map(CPParams(delta=jnp.float32(0.0), predictor=params), jax.random.key(0), state,
                                    jnp.asarray(obs), None))
    assert dams.size == n ** 2 and np.isfinite(dams).all()
    z = model.step(params, model.init(params, state, jnp.asarray(obs)), jnp.int32(0))
    np.testing.assert_array_equal(np.asarray(z[:-RAM_SIZE]), obs[:-RAM_SIZE])
    assert 0 <= float(z[-RAM_SIZE:].min()) and float(z[-RAM_SIZE:].max()) <= 255
    with pytest.raises(ValueError, match="M must equal N"):
        model.check_horizon(2, 3)


def test_ram_model_checkpoint_through_the_zoo_and_cli(trained, tmp_path, capsys):
    """Saved and loaded back it is the same predictor; ``build_cp_attack`` refuses M > N in one line;
    ``cpjax train-model --env pong`` needs a victim and says so."""
    game, env, model, params, _, _ = trained
    path = tmp_path / "ram_model"
    zoo.save_model(path, model, params, env, note="test")
    back, bparams, manifest = zoo.load_model(path, env)
    assert back == model and manifest["model"]["input"] == "atari_ram"
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(bparams)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="M must equal N"):
        zoo.build_cp_attack(game, victim="test_atari_ram_model:tracker_factory", model=str(path), n=2, m=3,
                            perturbation="force")
    setup = zoo.build_cp_attack(game, victim="test_atari_ram_model:tracker_factory", model=str(path), n=2, m=2,
                                perturbation="force")
    assert setup.scheduler.predictor == model
    from cpjax.cli import main

    with pytest.raises(SystemExit) as e:
        main(["train-model", "--env", game, "--out", str(tmp_path / "m2")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--victim is required" in err[0]
    json.dumps(manifest)  # the manifest is plain JSON
