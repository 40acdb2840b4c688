"""jaxatari's Pong and Breakout behind the Env protocol (cpjax.envs.jaxatari_fork): the real games'
preprocessing, the synthetic RAM read by the same divergences, forks under vmap, CP on the fork."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("ale_py")

from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint  # noqa: E402
from cpjax.divergences import get_divergence  # noqa: E402
from cpjax.envs import make  # noqa: E402
from cpjax.envs.atari import preprocess  # noqa: E402
from cpjax.envs.atari_ram import POSITIONS  # noqa: E402
from cpjax.envs.jaxatari_fork import gray_frame  # noqa: E402
from cpjax.models.dynamics import SimulatorPredictor  # noqa: E402
from cpjax.planners.enumerate import Enumerate  # noqa: E402
from cpjax.types import DiscreteSpace  # noqa: E402


class Still:
    """A victim that always plays NOOP (what it does after the forced steps does not matter at M = N)."""

    action_space = DiscreteSpace(6)

    def output(self, params, obs):
        return jax.nn.one_hot(0, 6)

    def act(self, params, obs):
        return jnp.int32(0)


def _play(env, steps, seed=0):
    p = env.default_params
    obs, s = jax.jit(env.reset)(jax.random.key(seed), p)
    step = jax.jit(env.step)
    rng = np.random.default_rng(seed)
    for t in range(steps):
        obs, s, *_ = step(None, s, jnp.int32(1 if t % 15 == 0 else rng.integers(env.action_space.n)), p)
    return obs, s


def test_grayscale_pipeline_matches_the_real_games():
    """Luma of ALE's RGB screen, cropped and pooled, is exactly the real env's preprocessed frame."""
    env = make("pong")
    p = env.default_params
    _, s = env.reset(jax.random.key(0), p)
    for _ in range(30):
        _, s, *_ = env.step(None, s, 2, p)
    np.testing.assert_array_equal(np.asarray(gray_frame(jnp.asarray(env.ale.getScreenRGB()))),
                                  preprocess(env.ale.getScreenGrayscale()))


def test_synthetic_ram_decodes_to_the_rendered_ball_and_paddle():
    """Pong: the decoded ball and paddle centres are the centroids of their pixels in jaxatari's render."""
    env = make("pong-jax")
    obs, s = _play(env, 40)
    pos = POSITIONS["pong"](obs[-128:])
    rgb = np.asarray(env.env.render(s.game))
    ball = (rgb == np.array(env.env.consts.BALL_COLOR)).all(-1)
    ball[:34], ball[194:], ball[:, :20] = False, False, False  # walls and the score
    pad = (rgb == np.array(env.env.consts.PLAYER_COLOR)).all(-1)
    pad[:34], pad[194:] = False, False
    (by, bx), (py, px) = (np.argwhere(ball).mean(0), np.argwhere(pad).mean(0))
    assert ball.sum() == 8 and abs(float(pos.ball_x) - bx) < 0.01 and abs(float(pos.ball_y) - by) < 0.01
    assert abs(float(pos.paddle_x) - px) < 0.01
    if pad.sum() == 64:  # fully visible (not under the top wall)
        assert abs(float(pos.paddle_y) - py) < 0.01


@pytest.mark.parametrize("game", ["pong-jax", "breakout-jax"])
def test_forks_under_vmap_reproduce_stepping_by_hand(game):
    """K forks of one state stepped under vmap equal each sequence stepped by hand; obs in the box."""
    env = make(game)
    p = env.default_params
    obs0, s0 = _play(env, 12, seed=3)
    k, h = 4, 3
    seqs = jax.random.randint(jax.random.key(5), (k, h), 0, env.action_space.n)
    pred = SimulatorPredictor(env)

    def roll(seq):
        return jax.lax.scan(lambda z, a: (pred.step(p, z, a), None), s0, seq)[0]

    forked = jax.jit(jax.vmap(roll))(seqs)
    step = jax.jit(env.step)
    for i in range(k):
        st = s0
        for a in np.asarray(seqs[i]):
            _, st, *_ = step(None, st, jnp.int32(a), p)
        for x, y in zip(jax.tree.leaves(st), jax.tree.leaves(forked)):
            x, y = (jax.random.key_data(v) if jnp.issubdtype(v.dtype, jax.dtypes.prng_key) else v for v in (x, y))
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y)[i])
    assert float(obs0[:25600].min()) >= 0 and float(obs0[:25600].max()) <= 1


def test_cp_scores_every_sequence_on_the_fork():
    """CP with N = M = 2 on the Pong fork: all 36 sequences, each DAM the hand-stepped |T' - T|."""
    env = make("pong-jax")
    p = env.default_params
    obs, s = _play(env, 25, seed=1)
    div = get_divergence("pong-jax")
    cp = CriticalPoint(CPConfig(horizon_n=2, horizon_m=2), SimulatorPredictor(env), Still(), div,
                       Enumerate(np.arange(6), 2))
    dams = np.asarray(jax.jit(lambda z, o: cp.damage_map(CPParams(delta=jnp.float32(0.0), predictor=p),
                                                         jax.random.key(0), z, o, None))(s, obs))
    assert dams.size == 36

    def t_after(a, b):
        st = s
        for x in (a, b):
            o, st, *_ = env.step(None, st, jnp.int32(x), p)
        return float(div(o))

    base = t_after(0, 0)
    for i, (a, b) in enumerate([(0, 0), (2, 3), (5, 1)]):
        idx = a * 6 + b
        assert abs(dams.reshape(-1)[idx] - abs(t_after(a, b) - base)) < 1e-4, (a, b)


def test_point_episodes_under_jit():
    """``points=1`` ends the episode at the first point; crashed says the opponent scored it."""
    env = make("pong-jax", points=1)
    p = env.default_params
    obs, s = env.reset(jax.random.key(0), p)
    step = jax.jit(env.step)
    for _ in range(400):
        obs, s, r, done, info = step(None, s, jnp.int32(0), p)
        if bool(done):
            break
    assert bool(done) and float(r) != 0 and bool(info["crashed"]) == (float(r) < 0)


def test_sweep_runs_jitted_on_the_fork(tmp_path):
    """``cpjax sweep --env pong-jax``: the jitted protocol study (not the host loop) on the fork."""
    from cpjax.protocol.study import select_best
    from cpjax.protocol.sweep import SweepConfig, run_sweep

    res = run_sweep(SweepConfig(env="pong-jax", predictor="sim", victim="test_atari_ram_model:tracker_factory",
                                deltas=(0.0, 1000.0), tune_seeds=2, test_seeds=2, budgets=(2,), perturbation="force",
                                out=str(tmp_path), progress=False, max_steps=16))
    assert res["complete"] and (res["identity"]["config"]["n"], res["identity"]["config"]["m"]) == (2, 2)
    b = res["budgets"]["2"]
    assert b["chosen"] == [0.0, 1000.0][select_best([t["summary"] for t in b["tuning"]])] and len(b["test"]) == 2


def test_train_model_on_the_fork_records_only_the_ram(tmp_path):
    """``cpjax train-model --env pong-jax``: RAM transitions collected in one jitted scan, a RAM model saved."""
    from cpjax import zoo
    from cpjax.models.ram import RAMModel
    from cpjax.studies.training import train_model_main

    out = tmp_path / "model"
    errors = train_model_main(["--env", "pong-jax", "--victim", "test_atari_ram_model:tracker_factory", "--num-envs", "5",
                               "--steps", "60", "--epochs", "2", "--batch-size", "64", "--out", str(out)])
    assert {"mse_1", "rel_1", "mse_2", "rel_2"} <= set(errors)
    model, _, manifest = zoo.load_model(out, make("pong-jax"))
    assert isinstance(model, RAMModel) and manifest["collected_on"] == "jaxatari's fork" and manifest["transitions"] == 300


def test_baselines_run_on_the_fork(tmp_path):
    """``cpjax baselines --env pong-jax``: CP beside the strategically-timed attack (discrete victims),
    each with its matched control, N = M = 2 by default; the figure handles negative returns."""
    from cpjax.studies.baselines import CompareBaselinesConfig, run_baselines

    res = run_baselines(CompareBaselinesConfig(
        env="pong-jax", predictor="sim", victim="test_atari_ram_model:tracker_factory", methods=("cp", "strategically_timed"),
        tune_seeds=1, test_seeds=1, max_steps=16, deltas=(0.0,), betas=(0.0,), cw_steps=2, cw_search=1,
        out=str(tmp_path), progress=False))
    assert res["methods"] == ["cp", "strategically_timed"] and not res["skipped"]
    assert res["results"]["cp"]["test"][0]["attacked"] <= 2 and (tmp_path / "pong-jax" / "baselines.png").exists()


def test_antagonist_trains_and_is_measured_on_the_fork(tmp_path):
    """``cpjax antagonists --env pong-jax``: PPO in vmapped fork envs (one-point episodes), then the
    antagonist beside its matched control; the budget is respected."""
    from cpjax.studies.antagonist import budgets_main

    res = budgets_main(["--env", "pong-jax", "--victim", "test_atari_ram_model:tracker_factory", "--budgets", "1",
                        "--total-steps", "512", "--set", "num_envs=4", "rollout_len=32", "minibatches=2",
                        "iters_per_call=4", "--eval-steps", "16", "--test-seeds", "2", "--evaluations", "force",
                        "--out", str(tmp_path), "--run-dir", str(tmp_path / "runs"), "--no-progress"])
    (row,) = [r for r in res["table"] if r["budget"] == 1 and r["evaluation"] == "force"]
    assert row["seeds"] == 2 and row["attacked_mean"] <= 1 and row["control_attacked_matches"] == 2
    assert (tmp_path / "pong-jax" / "results.json").exists()
