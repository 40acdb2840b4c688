"""The Atari victims' A2C: n-step returns and the objective against closed forms, a tiny run on real
Pong (deterministic, resumable from its saved state, the manifest's logs), the CLI's refusals."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.agents.a2c import A2CConfig, a2c_objective, nstep_returns


def test_nstep_returns_closed_form_and_episode_cut():
    r = jnp.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])  # [T=3, B=2]
    done = jnp.array([[False, False], [True, False], [False, False]])
    last = jnp.array([10.0, -2.0])
    g = 0.9
    got = np.asarray(nstep_returns(r, done, last, g))
    # env 0: the episode ends at t = 1, so R_0 = 1 + g * 0, R_1 = 0, R_2 = 1 + g * 10
    # env 1: no end, R_t = sum_k g^k r_{t+k} + g^(T-t) * last
    want = np.array([[1.0, 0.0 + g * 1 + g**2 * 1 + g**3 * -2.0],
                     [0.0, 1 + g * 1 + g**2 * -2.0],
                     [1.0 + g * 10.0, 1 + g * -2.0]])
    np.testing.assert_allclose(got, want, rtol=1e-6)


def test_a2c_objective_gradients():
    """d/dlogp = -A/N (A held constant), d/dV = vf·(V - R)/N, d/dH = -ent/N."""
    lp, v, h, ret = jnp.array([-1.0, -2.0]), jnp.array([0.5, -0.5]), jnp.array([1.0, 1.5]), jnp.array([1.0, 1.0])
    g_lp, g_v, g_h = jax.grad(lambda a, b, c: a2c_objective(a, b, c, ret, 0.5, 0.01)[0], argnums=(0, 1, 2))(lp, v, h)
    np.testing.assert_allclose(g_lp, -(ret - v) / 2, rtol=1e-6)
    np.testing.assert_allclose(g_v, 0.5 * (v - ret) / 2, rtol=1e-6)
    np.testing.assert_allclose(g_h, [-0.005, -0.005], rtol=1e-6)


def test_a2c_config_refuses_bad_values():
    for bad in ({"num_envs": 0}, {"lr": 0.0}, {"gamma": 1.5}, {"rms_decay": 1.0}):
        with pytest.raises(ValueError, match="A2CConfig"):
            A2CConfig(**bad)


def test_atari_a2c_is_deterministic_resumes_and_logs(tmp_path):
    """A tiny A2C run on real Pong: same seed, same parameters; a resumed run continues the step count
    and keeps the manifest's episode and throughput logs; the state is small msgpack + JSON."""
    pytest.importorskip("ale_py")
    from cpjax.agents.ppo.atari import ATARI_A2C, _cached_functions, train_atari

    cfg = A2CConfig(**{**ATARI_A2C, "num_envs": 2, "rollout_len": 4, "total_steps": 24, "eval_steps": 30,
                        "anneal_lr": False})
    path = tmp_path / "pong_a2c"
    st, hist = train_atari(cfg, "pong", num_threads=1, progress=False, checkpoint_path=path, checkpoint_minutes=0)
    st2, _ = train_atari(cfg, "pong", num_threads=1, progress=False)
    jax.tree.map(np.testing.assert_array_equal, st.params, st2.params)
    assert int(st.iteration) == 3 and len(hist) == 3 and all(np.isfinite(h["loss"]) for h in hist)
    assert not jax.tree_util.tree_all(jax.tree.map(lambda a, b: bool(jnp.all(a == b)), st.params,
                                                   train_atari(A2CConfig(**{**cfg.__dict__, "seed": 1}), "pong",
                                                               num_threads=1, progress=False)[0].params))
    manifest = json.loads(path.with_suffix(".json").read_text())
    assert manifest["algo"] == "a2c-atari" and manifest["env_steps"] == 24 and manifest["agent_steps_per_s"] > 0
    assert [row[0] for row in manifest["throughput"]] == [16, 24]  # a window per save after the first iteration
    manifest["episodes"] = [[8, -21.0, 800]]  # as if a game had ended: the log must survive a resume
    path.with_suffix(".json").write_text(json.dumps(manifest))
    longer = A2CConfig(**{**cfg.__dict__, "total_steps": 40})
    st3, hist3 = train_atari(longer, "pong", num_threads=1, progress=False, checkpoint_path=path, resume=True,
                             eval_every=40, eval_episodes=2)
    assert int(st3.iteration) == 5 and len(hist3) == 2 and "eval_return" in hist3[-1]
    resumed = json.loads(path.with_suffix(".json").read_text())
    assert resumed["env_steps"] == 40 and resumed["episodes"][0] == [8, -21.0, 800]
    assert resumed["evals"][0]["env_steps"] == 40 and len(resumed["evals"]) == 1 and resumed["evals"][0]["greedy"]
    assert path.with_suffix(".msgpack").stat().st_size < 8e6  # params + RMSProp state of the A3C net: 4.3 MB
    # every run above (two seeds, a resume) shared one compiled acting step and one compiled update
    _, act, learn = _cached_functions(dataclasses.replace(cfg, seed=0, total_steps=1), 6)
    assert act._cache_size() == 1 and learn._cache_size() == 1


def test_train_atari_a2c_refuses_bad_input_in_one_line(tmp_path, capsys):
    from cpjax.cli import main

    for argv, msg in ((["--algo", "dqn"], "dqn"), (["--set", "epochs=2"], "epochs"),
                      (["--set", "num_envs=0"], "num_envs"), (["--checkpoint-minutes", "-1"], "--checkpoint-minutes")):
        with pytest.raises(SystemExit) as e:
            main(["train-atari", *argv, "--out", str(tmp_path / "v"), "--run-dir", str(tmp_path)])
        assert e.value.code == 2 and msg in capsys.readouterr().err
