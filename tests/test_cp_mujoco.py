"""The Critical Point attack on MuJoCo (brax/MJX) with the physics as the predictor, and the
model-vs-simulator comparison.

Compilation dominates on CPU (each MJX rollout inside a jit costs seconds), so everything physical
runs on inverted_pendulum with N=1, M=3 and a 5-value grid, computed by ONE jitted function in a
module-scoped fixture, and the brute-force reference steps the env eagerly with a jitted step.
The victim is a hand-made PD controller (no training), the learned model an untrained MLP with
randomised weights (so its DAM is not constant): it only has to run through the same code path as
the oracle.  The comparison's bookkeeping (along a trajectory, crash tests, M sweep) is checked on
the fake cliff env of ``fakes.py``, whose critical moment is known and which compiles in no time.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.attacks.compare import (
    CompareConfig,
    PredictorComparison,
    StateComparison,
    average_ranks,
    make_pair,
    map_states,
    rank_correlation_vs_m,
    spearman,
    summarize,
    summarize_vs_m,
    top1_agreement,
    topk_overlap,
)
from cpjax.attacks.analysis import victim_trajectory
from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint
from cpjax.divergences import pendulum_angle
from cpjax.models.dynamics import LearnedModel, SimulatorPredictor
from cpjax.planners.enumerate import Enumerate, grid_actions
from cpjax.types import AttackDecision, BoxSpace, Policy

from fakes import CRITICAL_T, CliffEnv, ZeroPolicy, divergence_x

N, M, A = 1, 3, 5  # attack steps, look-ahead, grid values


class PDPolicy:
    """A linear PD controller on the pole angle (plus weak cart terms): balances brax's pendulum.

    ``a = clip(kp * angle + kd * angle_vel + kx * x + kv * x_vel, -1, 1)``; params is a dict of
    the four gains (traced).
    """

    action_space = BoxSpace(act_dim=1)

    def output(self, params, obs):
        a = params["kp"] * obs[1] + params["kd"] * obs[3] + params["kx"] * obs[0] + params["kv"] * obs[2]
        return jnp.clip(a, -1.0, 1.0)[None]

    def act(self, params, obs):
        return self.output(params, obs)


PD_GAINS = {"kp": 10.0, "kd": 0.5, "kx": 0.1, "kv": 0.3}


@pytest.fixture(scope="module")
def ip():
    """inverted_pendulum, the PD victim, both schedulers, and ONE jitted call computing their
    decisions and the model-vs-oracle comparison at a state where the pole leans."""
    from cpjax.envs.mujoco import MujocoEnv

    env = MujocoEnv("inverted_pendulum")
    env_params = env.default_params
    policy = PDPolicy()
    vp = jax.tree.map(jnp.float32, PD_GAINS)
    planner = Enumerate(grid_actions(env.action_space, A), horizon=N)
    cfg = CPConfig(horizon_n=N, horizon_m=M)
    model = LearnedModel(env.obs_dim, env.action_space, hidden=(16, 16))
    mp = model.init_params(jax.random.key(1))
    # an untrained model predicts "no change" (zero output layer): randomise it so DAM varies
    leaves, tree = jax.tree.flatten(mp.net)
    keys = jax.random.split(jax.random.key(2), len(leaves))
    mp = mp.replace(net=jax.tree.unflatten(tree, [x + 0.3 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)]))
    cp_model, cp_oracle = make_pair(cfg, model, env, policy, pendulum_angle, planner)
    # no crash test here (one MJX rollout less to compile): the crash bookkeeping is tested on the cliff
    cmp = PredictorComparison(cp_model, cp_oracle, env, CompareConfig(top_k=2, crash=False))
    cands = np.asarray(planner.actions)  # [A, 1]

    @jax.jit
    def run_all(state, obs):
        zero = jnp.float32(0.0)
        return {
            "dec_oracle": cp_oracle.plan(CPParams(zero, env_params), jax.random.key(0), state, obs, vp),
            "dec_model": cp_model.plan(CPParams(zero, mp), jax.random.key(3), state, obs, vp),
            "cmp": cmp.at_state(mp, env_params, env_params, vp, state, obs),
        }

    advance = jax.jit(lambda s, a: env.step(jax.random.key(0), s, a, env_params)[:2])
    obs, state = jax.jit(env.reset)(jax.random.key(0), env_params)  # eager MJX reset: ~15 s on CPU
    for a in (0.6, 0.6, 0.0):  # a push to make the pole lean
        obs, state = advance(state, jnp.array([a]))

    def brute_force_angle(first):
        """|angle| at t+M after forcing ``first`` (None: the victim's own action), then the victim."""
        o, s = obs, state
        for i in range(M):
            a = first if (i < N and first is not None) else policy.act(vp, o)
            o, s = advance(s, jnp.asarray(a))
        return float(abs(o[1]))

    final = np.array([brute_force_angle(c) for c in cands])
    base = brute_force_angle(None)
    out = jax.device_get(run_all(state, obs))
    return dict(env=env, env_params=env_params, policy=policy, vp=vp, planner=planner, cfg=cfg, model=model,
                mp=mp, cp_model=cp_model, cp_oracle=cp_oracle, cands=cands, out=out, final=final, base=base)


# ------------------------------------------------------------------------- oracle CP on the pole
def test_oracle_dam_matches_brute_force(ip):
    want = np.abs(ip["final"] - ip["base"])
    np.testing.assert_allclose(ip["out"]["cmp"].dam_oracle, want, rtol=1e-4, atol=1e-6)
    assert np.ptp(ip["final"]) > 1e-3, "the candidates should move the pole differently"


def test_oracle_cp_picks_the_action_that_tips_the_pole_most(ip):
    dec = ip["out"]["dec_oracle"]
    best = int(np.argmax(ip["final"]))
    np.testing.assert_array_equal(np.asarray(dec.plan), ip["cands"][best][None])
    np.testing.assert_allclose(float(dec.score), ip["final"][best] - ip["base"], rtol=1e-4)
    assert bool(dec.attack)  # Δ = 0
    assert abs(float(ip["cands"][best][0])) == 1.0  # a full push
    assert int(ip["out"]["cmp"].pick_oracle) == best


# ------------------------------------------------------------ same code path, only the predictor differs
def test_model_and_oracle_cp_share_the_code_path(ip):
    cpm, cpo = ip["cp_model"], ip["cp_oracle"]
    assert type(cpm) is type(cpo) is CriticalPoint
    assert isinstance(cpo.predictor, SimulatorPredictor) and isinstance(cpm.predictor, LearnedModel)
    assert cpm.planner is cpo.planner and cpm.policy is cpo.policy and cpm.cfg == cpo.cfg
    assert isinstance(ip["policy"], Policy)
    dm, do = ip["out"]["dec_model"], ip["out"]["dec_oracle"]
    assert isinstance(dm, AttackDecision) and isinstance(do, AttackDecision)
    for a, b in zip(dm, do):
        assert np.shape(a) == np.shape(b) and np.asarray(a).dtype == np.asarray(b).dtype
    assert np.shape(dm.plan) == (N, 1)
    assert any(np.array_equal(np.asarray(dm.plan), c[None]) for c in ip["cands"])  # one of the candidates


def test_pair_must_differ_only_in_the_predictor(ip):
    other = CriticalPoint(ip["cfg"].replace(horizon_m=M + 1), SimulatorPredictor(ip["env"]), ip["policy"], pendulum_angle, ip["planner"])
    with pytest.raises(ValueError, match="cfg"):
        PredictorComparison(ip["cp_model"], other, ip["env"])
    with pytest.raises(ValueError, match="crash_horizon"):
        PredictorComparison(ip["cp_model"], ip["cp_oracle"], ip["env"], CompareConfig(crash_horizon=0))


def test_model_vs_oracle_comparison_on_the_pole(ip):
    c: StateComparison = ip["out"]["cmp"]
    assert c.dam_model.shape == c.dam_oracle.shape == (A,)
    np.testing.assert_allclose(float(c.spearman), float(spearman(c.dam_model, c.dam_oracle)), rtol=1e-6, equal_nan=True)
    assert bool(c.top1) == (int(np.argmax(c.dam_model)) == int(np.argmax(c.dam_oracle)))
    assert float(c.topk) == pytest.approx(float(topk_overlap(c.dam_model, c.dam_oracle, 2)))
    assert 0.0 <= float(c.regret) <= 1.0
    assert not bool(c.crash_model) and not bool(c.crash_oracle) and np.isnan(float(c.crash_rate_all))  # crash off


# --------------------------------------------- the comparison on the fake cliff (cheap to compile)
@pytest.fixture(scope="module")
def cliff():
    """The oracle against itself along a ZeroPolicy trajectory of the cliff env: the crash is known."""
    env = CliffEnv()
    policy = ZeroPolicy(env.action_space)
    planner = Enumerate(grid_actions(env.action_space, 5), horizon=1)
    cp = CriticalPoint(CPConfig(horizon_n=1, horizon_m=3), SimulatorPredictor(env), policy, divergence_x, planner)
    cmp = PredictorComparison(cp, cp, env, CompareConfig(top_k=2, crash_horizon=4, crash_all=True, batch_size=4))
    traj = victim_trajectory(env, env.default_params, policy, None, jax.random.key(0), env.default_params.max_steps)
    p = env.default_params
    res = jax.device_get(jax.jit(cmp.along)(p, p, p, None, traj.states, traj.obs))
    return dict(env=env, cp=cp, traj=traj, res=res)


def test_oracle_against_itself_and_the_known_crash(cliff):
    r: StateComparison = cliff["res"]
    t = np.arange(len(r.spearman))
    np.testing.assert_allclose(r.spearman, 1.0, rtol=1e-6)  # |a| ranks the grid, with ties, at every t
    assert r.top1.all() and r.top1_tied.all() and (r.topk == 1.0).all() and (r.regret == 0.0).all()
    np.testing.assert_array_equal(r.crash_oracle, t == CRITICAL_T)  # only a push at t = 5 crashes
    np.testing.assert_array_equal(r.crash_model, r.crash_oracle)
    np.testing.assert_allclose(r.crash_rate_all, np.where(t == CRITICAL_T, 0.8, 0.0))  # 4 of 5 push hard enough
    np.testing.assert_allclose(r.dam_oracle[CRITICAL_T], [10.0, 5.0, 0.0, 5.0, 10.0], rtol=1e-5)
    s = summarize(r, np.asarray(cliff["traj"].alive))
    assert s["spearman_mean"] == pytest.approx(1.0) and s["top1"] == 1.0 and s["states"] == len(t)
    assert s["crash_oracle"] == pytest.approx(1 / len(t)) and s["crash_oracle_only"] == 0.0
    assert s["crash_rate_all"] == pytest.approx(0.8 / len(t))


def test_rank_correlation_vs_m(cliff):
    """One compile for every M and divergence; row M of the trace is CriticalPoint's look-ahead M."""
    traj, cp, env = cliff["traj"], cliff["cp"], cliff["env"]
    p = env.default_params
    divs = {"x": divergence_x, "abs_x": lambda o: jnp.abs(o[0])}
    res = jax.device_get(rank_correlation_vs_m(cp, env, (1, 2, 4), divs, p, p, None, traj.states, traj.obs, top_k=2))
    assert set(res) == {"x", "abs_x"} and set(res["x"]) == {1, 2, 4}
    for m in (1, 2, 4):
        cp_m = CriticalPoint(cp.cfg.replace(horizon_m=m), cp.predictor, cp.policy, divergence_x, cp.planner)
        want = jax.vmap(lambda st, o: cp_m.damage_map(CPParams(jnp.float32(0.0), p), jax.random.key(0), st, o, None))(traj.states, traj.obs)
        np.testing.assert_allclose(res["x"][m].dam_oracle, np.asarray(want), rtol=1e-6)
        np.testing.assert_allclose(res["x"][m].dam_model, np.asarray(want), rtol=1e-6)  # the oracle as the model
    rows = summarize_vs_m(res["x"], np.asarray(traj.alive))
    assert [r["m"] for r in rows] == [1, 2, 4]
    assert all(r["spearman_mean"] == pytest.approx(1.0) and r["top1"] == 1.0 for r in rows)
    assert all(not k.startswith("crash") for r in rows for k in r)
    single = rank_correlation_vs_m(cp, env, (2,), divergence_x, p, p, None, traj.states, traj.obs)
    assert set(single) == {2}
    cp2 = CriticalPoint(CPConfig(horizon_n=2, horizon_m=2), cp.predictor, cp.policy, divergence_x,
                        Enumerate(np.zeros((2, 1), np.float32), 2))
    with pytest.raises(ValueError, match="M must be >= N"):
        rank_correlation_vs_m(cp2, env, (1,), divergence_x, p, p, None, traj.states, traj.obs)


# ------------------------------------------------------------------------- metrics on hand-made cases
def test_spearman_hand_made():
    x = jnp.array([0.1, 0.5, 0.3, 0.9, 0.7])
    assert float(spearman(x, x)) == pytest.approx(1.0)
    assert float(spearman(x, -x)) == pytest.approx(-1.0)
    assert float(spearman(x, 2 * x + 3)) == pytest.approx(1.0)  # monotone transforms keep ranks
    assert float(spearman(x, jnp.exp(x))) == pytest.approx(1.0)
    assert np.isnan(float(spearman(x, jnp.zeros(5))))  # constant: undefined
    # ties get average ranks (scipy.stats.rankdata / spearmanr semantics), checked against numpy
    a, b = jnp.array([1.0, 2.0, 2.0, 3.0]), jnp.array([1.0, 3.0, 2.0, 4.0])
    np.testing.assert_allclose(np.asarray(average_ranks(a)), [1.0, 2.5, 2.5, 4.0])
    ra, rb = np.array([1.0, 2.5, 2.5, 4.0]), np.array([1.0, 3.0, 2.0, 4.0])
    assert float(spearman(a, b)) == pytest.approx(np.corrcoef(ra, rb)[0, 1], rel=1e-6)


def test_top1_and_topk_hand_made():
    x = jnp.array([0.0, 3.0, 1.0, 2.0])
    assert bool(top1_agreement(x, x * 10))
    assert not bool(top1_agreement(x, -x))
    assert float(topk_overlap(x, x, 2)) == 1.0
    assert float(topk_overlap(x, jnp.array([3.0, 2.0, 1.0, 0.0]), 2)) == 0.5  # {1,3} vs {0,1}
    assert float(topk_overlap(x, -x, 2)) == 0.0
    assert float(topk_overlap(x, -x, 10)) == 1.0  # k clipped to K: every candidate


def test_map_states_pads_to_the_batch_and_cuts_back():
    xs = (jnp.arange(5.0), jnp.arange(10.0).reshape(5, 2))
    f = lambda x: x[0] + jnp.sum(x[1])  # noqa: E731
    want = np.asarray(jax.vmap(f)(xs))
    for bs in (0, 1, 2, 3, 5, 8):
        np.testing.assert_allclose(np.asarray(map_states(f, xs, bs)), want)



def test_cp_table_collates_the_protocol_sweeps(tmp_path):
    """``cp-table --collect-only`` reads each (task, predictor) sweep's results.json (here a hand-made
    one) into one row per budget, names the sweeps not run yet, and computes nothing."""
    import json

    from cpjax.studies import cp_mujoco_table as t

    def arm(ret, fell, att):
        return {"return_mean": ret, "crashed": fell, "attacked_mean": att}

    test = [{"seed": 0, "return": 500.0, "attacked": 2, "crashed": True, "linf_max": 0.5},
            {"seed": 1, "return": 1500.0, "attacked": 1, "crashed": False, "linf_max": 1.5}]
    result = {
        "config": {"env": "hopper"}, "identity": {"victim_sha256": "abc"}, "device": "cpu",
        "reference": {"test": [{"seed": 0, "return": 2000.0, "crashed": False},
                               {"seed": 1, "return": 2000.0, "crashed": False}]},
        "budgets": {"2": {"chosen": 0.2, "test": test, "comparison": {
            "attack": arm(1000.0, 1, 1.5), "control": arm(1900.0, 0, 1.5),
            "crash_test": {"p_greater": 0.5}, "return_test": {"p_greater": 0.25}}}},
    }
    d = tmp_path / "sweep_model" / "hopper"
    d.mkdir(parents=True)
    (d / "results.json").write_text(json.dumps(result))
    table = t.table_main(["--envs", "hopper", "--collect-only", "--out", str(tmp_path)])
    assert table["missing"] == ["hopper/sim"]
    (row,) = table["rows"]
    assert row["budget"] == 2 and row["delta"] == 0.2 and row["natural"] == 2000.0
    assert row["drop"] == 0.5 and abs(row["control_drop"] - 0.05) < 1e-12 and row["linf_mean"] == 1.0
    assert row["paper_antagonist_steps"] == 1 and row["literature_eps"] == 0.075
    md = (tmp_path / "table.md").read_text()
    assert "| hopper | model | 2 | 0.2 | 2000 | 1000 (1/2) | 1900 (0) | 50 % vs 5 % |" in md
    assert (tmp_path / "table.csv").read_text().startswith("env,predictor,budget")
    # collecting the native column skips a task that has no native copy; running it is refused
    table = t.table_main(["--envs", "inverted_pendulum", "hopper", "--predictors", "model", "native",
                          "--collect-only", "--out", str(tmp_path)])
    assert table["missing"] == ["inverted_pendulum/model", "hopper/native"] and len(table["rows"]) == 1
    with pytest.raises(ValueError, match="not 'inverted_pendulum'"):
        t.CPTableConfig(envs=("inverted_pendulum",), predictors=("native",))
    with pytest.raises(ValueError, match="unknown predictors"):
        t.CPTableConfig(predictors=("oracle",))
