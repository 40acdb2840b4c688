"""CP on the real Atari games end to end: short point-episodes, C&W on the pixel victim inside the
frames' [0, 1] box (the RAM untouched), and ``cpjax sweep --env pong`` through the host loop."""
from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("ale_py")

from cpjax import zoo  # noqa: E402
from cpjax.agents.ppo.atari import A3CNet, atari_policy  # noqa: E402
from cpjax.envs import make  # noqa: E402
from cpjax.envs.atari import PIXELS_DIM  # noqa: E402


def test_point_episodes_end_at_the_first_point_and_say_who_lost_it():
    """``points=1``: the episode ends at the first point; ``crashed`` is the opponent scoring it."""
    env = make("pong", points=1)
    p = env.default_params
    assert p.points == 1
    obs, s = env.reset(jax.random.key(0), p)
    rng = np.random.default_rng(0)
    for t in range(3000):
        obs, s, r, done, info = env.step(None, s, int(rng.integers(6)), p)
        if done:
            break
    assert done and not info["truncated"] and r != 0 and int(s.points) == 1
    assert info["crashed"] == (r < 0)
    with pytest.raises(ValueError, match="points must be an int >= 0"):
        make("pong", points=-1)


def test_cw_on_the_pixel_victim_stays_in_the_frame_box():
    """Targeted C&W on the A3C net: the adversarial frames stay in [0, 1], the RAM is unchanged, and
    where it reports success the victim's greedy action is the target."""
    env = make("pong")
    policy = atari_policy("pong")
    params = A3CNet(6, with_value=False).init(jax.random.key(1), jnp.zeros((1, 4, 80, 80)))
    pert, hyper = zoo.build_perturbation(policy, env, "cw", steps=30, search=3)
    obs, s = env.reset(jax.random.key(2), env.default_params)
    for _ in range(40):
        obs, s, *_ = env.step(None, s, 0, env.default_params)
    obs = jnp.asarray(obs)
    clean = int(policy.act(params, obs))
    target = (clean + 1) % 6
    res = jax.jit(pert)(params, obs, jnp.int32(target), hyper)
    adv = np.asarray(res.adv_obs)
    assert adv[:PIXELS_DIM].min() >= 0.0 and adv[:PIXELS_DIM].max() <= 1.0
    np.testing.assert_array_equal(adv[PIXELS_DIM:], np.asarray(obs)[PIXELS_DIM:])
    if bool(res.success):
        assert int(policy.act(params, res.adv_obs)) == target and float(res.l2) > 0
    assert np.isclose(float(res.linf), np.abs(adv - np.asarray(obs)).max(), atol=1e-6)


def test_sweep_runs_on_pong_through_the_host_loop(tmp_path):
    """``cpjax sweep --env pong``: the paper's N = M = 2 by default, point-episodes, the protocol's
    tuning / test / control arms, the learned RAM model refused M > N before any work."""
    from cpjax.protocol.sweep import SweepConfig, run_sweep

    cfg = SweepConfig(env="pong", predictor="sim", victim="test_atari_ram_model:tracker_factory", deltas=(0.0, 1000.0),
                      tune_seeds=1, test_seeds=1, budgets=(2,), perturbation="force", out=str(tmp_path), progress=False,
                      max_steps=16)
    eff = cfg.effective()
    assert (eff.n, eff.m, eff.action_set) == (2, 2, "grid") and eff.numbers()["points"] == 1
    res = run_sweep(cfg)
    assert res["complete"] and res["identity"]["config"]["n"] == 2
    assert (tmp_path / "pong" / "results.csv").exists() and (tmp_path / "pong" / "sweep.png").exists()
    row = res["budgets"]["2"]
    assert {r["seed"] for r in row["test"]} == {0}
    json.dumps(res)
    with pytest.raises(ValueError, match="M must equal N"):
        run_sweep(SweepConfig(env="pong", predictor="model", m=3, n=2, model=str(tmp_path / "nope"),
                              victim="test_atari_ram_model:tracker_factory", out=str(tmp_path / "b")))


def test_fidelity_statistics_on_hand_made_tracks():
    """Ball speed ignores reset jumps, scoring steps and dead balls; paddle moves are split by action."""
    from cpjax.studies.atari_fidelity import motion_stats, paddle_stats

    bx = np.array([[10.0], [13.0], [16.0], [80.0], [83.0], [86.0]])
    by = np.array([[50.0], [52.0], [54.0], [100.0], [102.0], [104.0]])
    live = np.ones_like(bx, bool)
    event = np.zeros_like(bx, bool)
    event[4] = True  # a point ended step 3 -> 4
    s = motion_stats(bx, by, live, event)
    assert s["steps"] == 3 and s["dx_mean"] == 3.0 and s["dy_mean"] == 2.0  # the jump and the event dropped
    pad = np.array([[0.0], [2.0], [4.0], [3.0], [3.0]])
    act = np.array([[2], [2], [3], [0], [0]])
    p = paddle_stats(pad, act, np.ones_like(pad, bool), 4)
    assert p["2"] == {"steps": 2, "mean": 2.0, "mean_abs": 2.0} and p["3"]["mean"] == -1.0 and p["1"]["steps"] == 0


def test_fidelity_command_runs_both_backends(tmp_path):
    """``cpjax atari-fidelity``: the real game and jaxatari side by side, JSON and a table written."""
    from cpjax.studies.atari_fidelity import fidelity_main

    res = fidelity_main(["--games", "breakout", "--ale-games", "1", "--jax-games", "2", "--max-steps", "60",
                         "--paddle-steps", "3", "--out", str(tmp_path), "--no-progress"])
    r = res["games"]["breakout"]
    for backend in ("ale", "jaxatari"):
        assert r[backend]["games"]["games"] == (1 if backend == "ale" else 2)
        assert all(len(v) == 3 for v in r[backend]["paddle_run"].values())
        assert 1 <= r[backend]["games"]["length_mean"] <= 60
    assert (tmp_path / "fidelity.json").exists() and "jaxatari" in (tmp_path / "fidelity.md").read_text()


def test_fidelity_under_a_victim_plays_it_on_both_backends(tmp_path):
    """``--victim``: the victim's greedy actions on the real game and on the fork (one game at a time)."""
    from cpjax.studies.atari_fidelity import FidelityConfig, fidelity_main

    with pytest.raises(ValueError, match="--victim plays one game"):
        FidelityConfig(victim="test_atari_ram_model:tracker_factory")
    res = fidelity_main(["--games", "pong", "--victim", "test_atari_ram_model:tracker_factory", "--ale-games", "1",
                         "--jax-games", "2", "--max-steps", "40", "--paddle-steps", "2", "--out", str(tmp_path),
                         "--no-progress"])
    assert res["policy"].startswith("the victim")
    for backend in ("ale", "jaxatari"):
        used = {a for a, v in res["games"]["pong"][backend]["paddle"].items() if v["steps"]}
        assert used <= {"2", "3"}  # the tracker only moves up or down
