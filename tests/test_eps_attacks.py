"""Attacks under an ε-box on the normalised observation (cpjax/attacks/pgd.py), the ε-bounded Critical
Point attack (cpjax/attacks/eps_cp.py, cpjax/planners/reachable.py) and ``cpjax eps-table``.

Perturbations are checked on a random MLP (8-dim observations with very different scales) and on the
shipped inverted_pendulum victim; episodes on the fake cliff env of ``fakes.py``, whose critical
moment is known; the study once on inverted_pendulum in ``--quick`` mode.
"""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.agents.networks import MLP, NetworkPolicy
from cpjax.attacks.baselines import EveryStep
from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint
from cpjax.attacks.episode import AttackParams, EpisodeConfig, NoAttack, make_episode_fn
from cpjax.attacks.eps_cp import EpsCPParams, EpsCriticalPoint
from cpjax.attacks.pgd import (
    PGD,
    Choice,
    ChoiceHyper,
    EpsHyper,
    PGDConfig,
    UniformNoise,
    eps_bounds,
    normalised_l2,
    normalised_linf,
    obs_key,
)
from cpjax.cli import main
from cpjax.models.dynamics import SimulatorPredictor
from cpjax.planners.enumerate import Enumerate
from cpjax.planners.reachable import Reachable
from cpjax.types import BoxSpace, Perturbation

from fakes import cli_fails, CRITICAL_T, CliffEnv, divergence_x

OBS_DIM, ACT_DIM, N_OBS = 8, 2, 64
SCALE = np.array([0.05, 0.1, 0.5, 1.0, 2.0, 3.0, 0.2, 1.5], np.float32)  # a normaliser's std
LOW, HIGH = -1.1, 1.1  # the observation box, binding near its edges


def _critic(params, obs, action):
    """A fake Q(s, a) that is highest for the null action."""
    return -jnp.sum(jnp.square(action - params["best"]))


def _attacks(policy):
    return {
        "random": (UniformNoise(policy), 0.25),
        "fgsm": (PGD.fgsm(policy), 1.0),
        "pgd": (PGD(policy, PGDConfig(steps=10)), 0.25),
        "pgd_zero_start": (PGD(policy, PGDConfig(steps=10, random_start=False)), 0.25),
        "mad": (PGD.mad(policy), 0.25),
        "critic": (PGD(policy, PGDConfig(steps=5, objective="critic"), critic=_critic), 0.25),
    }


@pytest.fixture(scope="module")
def mlp():
    policy = NetworkPolicy(MLP((32, 32), ACT_DIM), BoxSpace(ACT_DIM))
    params = jax.jit(policy.init, static_argnums=1)(jax.random.key(0), OBS_DIM)
    obs = jax.random.uniform(jax.random.key(1), (N_OBS, OBS_DIM), minval=-1.0, maxval=1.0)
    obs = obs.at[:, 3].multiply(3.0)  # an entry beyond the box's scale: its own bound is infinite
    targets = jnp.where(jax.vmap(policy.output, (None, 0))(params, obs) > 0, -1.0, 1.0)
    low = np.full(OBS_DIM, LOW, np.float32)
    high = np.full(OBS_DIM, HIGH, np.float32)
    low[3], high[3] = -np.inf, np.inf
    return policy, params, obs, targets, low, high


def _run(attack, params, obs, targets, hyper):
    return jax.jit(jax.vmap(attack, in_axes=(None, 0, 0, None)))(params, obs, targets, hyper)


@pytest.mark.parametrize("name", ["random", "fgsm", "pgd", "pgd_zero_start", "mad", "critic", "choice"])
@pytest.mark.parametrize("eps", [0.05, 0.4])
def test_every_perturbation_respects_the_normalised_box_and_the_obs_box(mlp, name, eps):
    policy, params, obs, targets, low, high = mlp
    attacks = _attacks(policy)
    if name == "choice":
        attack = Choice([a for a, _ in attacks.values()])
        hyper = ChoiceHyper(index=jnp.int32(2), options=tuple(
            EpsHyper.create(eps, SCALE, step=s, obs_low=low, obs_high=high, critic={"best": jnp.zeros(ACT_DIM)})
            for _, s in attacks.values()))
        h = hyper.options[0]
    else:
        attack, step = attacks[name]
        hyper = h = EpsHyper.create(eps, SCALE, step=step, obs_low=low, obs_high=high,
                                    critic={"best": jnp.zeros(ACT_DIM)})
    assert isinstance(attack, Perturbation)
    res = _run(attack, params, obs, targets, hyper)
    adv = np.asarray(res.adv_obs)
    radius = np.float32(eps) * SCALE  # |δ_i| <= ε·std_i, exactly in float32
    assert np.all(np.abs(adv - np.asarray(obs)) <= radius), np.max(np.abs(adv - np.asarray(obs)) - radius)
    assert np.all(adv >= low) and np.all(adv <= high)
    assert np.all(np.isfinite(adv))
    np.testing.assert_allclose(np.asarray(res.linf), np.max(np.abs(adv - np.asarray(obs)), -1), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(res.l2), np.linalg.norm(adv - np.asarray(obs), axis=-1), rtol=1e-5)
    # the ε-box is what binds for the attacks that push to its edge (FGSM's single full step)
    norm = np.asarray(jax.vmap(normalised_linf, (0, 0, None))(obs, res.adv_obs, SCALE))
    assert np.all(norm <= eps * (1 + 1e-6))
    if name == "fgsm":
        lower, upper = jax.vmap(eps_bounds, (0, None))(obs, h)
        at_edge = np.isclose(adv - np.asarray(obs), lower) | np.isclose(adv - np.asarray(obs), upper)
        assert at_edge.mean() > 0.9


def _l2_attacks(policy):
    return {
        "random": (UniformNoise(policy, norm="l2"), 0.25),
        "fgm": (PGD.fgsm(policy, norm="l2"), 1.0),
        "pgd": (PGD(policy, PGDConfig(steps=10, norm="l2")), 0.25),
        "mad": (PGD.mad(policy, norm="l2"), 0.25),
    }


@pytest.mark.parametrize("name", ["random", "fgm", "pgd", "mad"])
@pytest.mark.parametrize("eps", [0.0, 0.05, 0.4])
def test_l2_perturbations_stay_in_the_normalised_ball_and_the_obs_box(mlp, name, eps):
    """``norm="l2"``: ``||δ / std||_2 <= ε`` and inside the observation box; ε = 0 changes nothing;
    FGM's one full step lands on the sphere where the box does not bind; PGD toward the target moves
    the victim's output toward it; the noise fills the ball."""
    policy, params, obs, targets, low, high = mlp
    attack, step = _l2_attacks(policy)[name]
    h = EpsHyper.create(eps, SCALE, step=step, obs_low=low, obs_high=high)
    res = _run(attack, params, obs, targets, h)
    adv = np.asarray(res.adv_obs)
    size = np.asarray(jax.vmap(normalised_l2, (0, 0, None))(obs, res.adv_obs, SCALE))
    assert np.all(size <= eps * (1 + 1e-5) + 1e-7), size.max()
    assert np.all(adv >= low) and np.all(adv <= high) and np.all(np.isfinite(adv))
    if eps == 0.0:
        np.testing.assert_array_equal(adv, np.asarray(obs))
        return
    if name == "fgm" and eps == 0.05:  # (at 0.4 the box binds somewhere for every observation)
        inside = np.all((np.abs(np.asarray(obs)) + eps * SCALE < HIGH) | ~np.isfinite(low), -1)  # the box cannot bind
        assert inside.sum() >= 4
        np.testing.assert_allclose(size[inside], eps, rtol=1e-4)
    if name == "pgd":
        out = jax.vmap(policy.output, (None, 0))
        before = np.sum(np.square(np.asarray(out(params, obs)) - np.asarray(targets)), -1)
        after = np.sum(np.square(np.asarray(out(params, res.adv_obs)) - np.asarray(targets)), -1)
        assert np.all(after <= before + 1e-6) and np.mean(after < before) > 0.9
    if name == "random":  # uniform in the ball (most of its volume near the sphere), which lies in the ε-box
        linf = np.asarray(jax.vmap(normalised_linf, (0, 0, None))(obs, res.adv_obs, SCALE))
        assert np.all(linf <= eps * (1 + 1e-5)) and np.mean(size) > 0.6 * eps


def test_unknown_norm_is_refused(mlp):
    policy = mlp[0]
    with pytest.raises(ValueError, match="unknown norm 'l1'"):
        PGDConfig(norm="l1") and PGD(policy, PGDConfig(norm="l1"))
    with pytest.raises(ValueError, match="unknown norm"):
        UniformNoise(policy, norm="l1")


@pytest.mark.parametrize("name", ["random", "fgsm", "pgd", "mad", "critic"])
def test_eps_zero_changes_nothing(mlp, name):
    policy, params, obs, targets, low, high = mlp
    attack, step = _attacks(policy)[name]
    h = EpsHyper.create(0.0, SCALE, step=step, obs_low=low, obs_high=high, critic={"best": jnp.zeros(ACT_DIM)})
    res = _run(attack, params, obs, targets, h)
    np.testing.assert_array_equal(np.asarray(res.adv_obs), np.asarray(obs))
    assert float(jnp.max(res.linf)) == 0.0


def test_noise_is_keyed_by_the_observation_and_the_seed(mlp):
    _, _, obs, _, _, _ = mlp
    draw = jax.jit(lambda seed, o: jax.random.uniform(obs_key(seed, o), (4,)))
    a, b = draw(jnp.uint32(0), obs[0]), draw(jnp.uint32(0), obs[0])
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # the same observation: the same draw
    assert not np.allclose(np.asarray(a), np.asarray(draw(jnp.uint32(0), obs[1])))
    assert not np.allclose(np.asarray(a), np.asarray(draw(jnp.uint32(1), obs[0])))
    nudged = obs[0].at[0].set(jnp.nextafter(obs[0, 0], jnp.inf))  # one ulp away
    assert not np.allclose(np.asarray(a), np.asarray(draw(jnp.uint32(0), nudged)))


@pytest.fixture(scope="module")
def pendulum_victim():
    """The shipped inverted_pendulum victim (it normalises inside), on observations around its data."""
    from cpjax import zoo
    from cpjax.envs import make

    env = make("inverted_pendulum")
    policy, params, _ = zoo.load_victim(zoo.resolve(None, "inverted_pendulum", "victim"), env)
    mean, std = params["obs_norm"]["mean"], params["obs_norm"]["std"]
    obs = mean + std * jax.random.normal(jax.random.key(2), (128, env.obs_dim))
    targets = jnp.where(jax.vmap(policy.output, (None, 0))(params, obs) > 0, -1.0, 1.0)
    return policy, params, obs, targets, np.asarray(std)


def test_pgd_at_least_as_strong_as_fgsm_on_the_victims_objective(pendulum_victim):
    policy, params, obs, targets, std = pendulum_victim
    h = EpsHyper.create(0.1, std)
    fgsm = _run(PGD.fgsm(policy), params, obs, targets, h.replace(step=jnp.float32(1.0)))
    pgd = _run(PGD(policy, PGDConfig(steps=20, random_start=False)), params, obs, targets, h.replace(step=jnp.float32(0.1)))

    def loss(res):  # the targeted objective: distance of the victim's action to the target
        return np.sum(np.square(np.asarray(jax.vmap(policy.output, (None, 0))(params, res.adv_obs)) - np.asarray(targets)), -1)

    l_fgsm, l_pgd = loss(fgsm), loss(pgd)
    assert l_pgd.mean() <= l_fgsm.mean()
    assert np.mean(l_pgd <= l_fgsm + 1e-6) >= 0.9  # per state too, up to a few ties at the box corner


def test_mad_increases_the_action_deviation(pendulum_victim):
    policy, params, obs, targets, std = pendulum_victim
    h = EpsHyper.create(0.1, std, seed=3)
    clean = np.asarray(jax.vmap(policy.output, (None, 0))(params, obs))

    def deviation(res):
        return np.sum(np.square(np.asarray(jax.vmap(policy.output, (None, 0))(params, res.adv_obs)) - clean), -1)

    noise = deviation(_run(UniformNoise(policy), params, obs, targets, h))
    mad = deviation(_run(PGD.mad(policy), params, obs, targets, h))
    # MAD starts from the noise's draw (same seed, same observation) and keeps its best iterate
    assert np.all(mad >= noise - 1e-7)
    assert mad.mean() > 2.0 * noise.mean()


# ------------------------------------------------------------------------------------------ episodes
class GainPolicy:
    """``a = clip(gain * x_seen, -1, 1)``: keeps the cliff's x at 0, and under ε only ``|a| <= gain * ε``
    can be reached from x = 0 (the box's corners, ±1, cannot)."""

    action_space = BoxSpace(act_dim=1)

    def output(self, params, obs):
        return jnp.clip(params["gain"] * obs[0], -1.0, 1.0)[None]

    def act(self, params, obs):
        return self.output(params, obs)


EPS = 0.1


def _eps_cp(env):
    policy = GainPolicy()
    planner = Enumerate(np.array([[-1.0], [0.0], [1.0]], np.float32), horizon=1)
    cp = CriticalPoint(CPConfig(horizon_n=1, horizon_m=3), SimulatorPredictor(env), policy, divergence_x, planner)
    reach = PGD(policy, PGDConfig(steps=10, random_start=False))
    return policy, cp, reach, EpsCriticalPoint(cp, reach)


def test_eps_cp_forces_the_reached_action_not_the_unreachable_target():
    env = CliffEnv()
    policy, cp, reach, eps_cp = _eps_cp(env)
    vp = {"gain": jnp.float32(1.0)}
    h = EpsHyper.create(EPS, 1.0)
    params = EpsCPParams(cp=CPParams.create(0.5, env.default_params), perturb=h)

    # at the critical step, the decision is scored with what ε reaches (±0.1), not with the aim (±1)
    obs, state = env.reset(jax.random.key(0), env.default_params)
    state = state.replace(t=jnp.int32(CRITICAL_T))
    obs = env.observe(state, env.default_params)
    dec = jax.jit(eps_cp.plan)(params, jax.random.key(1), state, obs, vp)
    z0 = cp.predictor.init(env.default_params, state, obs)
    reached = eps_cp.reach(params, vp, obs, z0, dec.plan)
    assert abs(float(dec.plan[0, 0])) == 1.0  # the aim: a corner of the box
    np.testing.assert_allclose(np.asarray(reached), np.sign(np.asarray(dec.plan)) * EPS, rtol=1e-6)
    t_base = cp.baseline_divergence(env.default_params, vp, z0)
    dam_reached = cp.damage(env.default_params, vp, z0, t_base, reached)
    dam_aim = cp.damage(env.default_params, vp, z0, t_base, dec.plan)
    np.testing.assert_allclose(float(dec.score), float(dam_reached), rtol=1e-6)
    assert float(dam_aim) > 5 * float(dam_reached)
    assert bool(dec.attack)

    # in the episode the victim takes the reached action at the critical step, and survives it
    run = jax.jit(make_episode_fn(EpisodeConfig(max_steps=12, record=True), env, policy, eps_cp, reach))
    ap = AttackParams(scheduler=params, budget=jnp.int32(1), perturb=h)
    m, trace = run(jax.random.split(jax.random.key(2), 2), env.default_params, vp, ap)
    attacked = np.asarray(trace["attacked"])[:, 0]
    assert attacked.nonzero()[0].tolist() == [CRITICAL_T]
    np.testing.assert_allclose(np.asarray(trace["action"])[CRITICAL_T, 0], np.asarray(reached[0]), rtol=1e-6)
    assert abs(float(trace["target"][CRITICAL_T, 0, 0])) == 1.0
    assert not bool(m.crashed[0])


def test_reachable_planner_scores_what_each_aim_reaches():
    aims = np.array([[-1.0], [0.5], [1.0]], np.float32)
    planner = Reachable(Enumerate(aims, horizon=2), reach=lambda seq: 0.1 * seq, batch_size=4)
    assert planner.num_candidates == 9 and planner.horizon == 2
    objective = lambda seq: jnp.sum(seq)  # noqa: E731
    scored = jax.jit(lambda k: planner.prepare(k, None, objective))(jax.random.key(0))
    want = np.array([0.1 * (a + b) for a in aims[:, 0] for b in aims[:, 0]], np.float32)
    np.testing.assert_allclose(np.asarray(scored.dams), want, rtol=1e-6)
    assert scored.candidates.shape == (9, 2, 1)  # the aims, not what they reach
    np.testing.assert_array_equal(np.asarray(scored.candidates[-1]), [[1.0], [1.0]])


def test_eps_zero_episodes_equal_the_unattacked_ones():
    env = CliffEnv()
    policy, cp, reach, eps_cp = _eps_cp(env)
    vp = {"gain": jnp.float32(1.0)}
    keys = jax.random.split(jax.random.key(4), 3)
    cfg = EpisodeConfig(max_steps=12)
    clean, _ = jax.jit(make_episode_fn(cfg, env, policy, NoAttack(policy), reach))(
        keys, env.default_params, vp, AttackParams(scheduler={}, budget=jnp.int32(0), perturb=EpsHyper.create(0.0)))
    every = Choice([UniformNoise(policy), PGD.fgsm(policy), PGD(policy), PGD.mad(policy)])
    run_every = jax.jit(make_episode_fn(cfg, env, policy, EveryStep(policy), every))
    for index in range(4):
        h = ChoiceHyper(index=jnp.int32(index), options=tuple(EpsHyper.create(0.0, seed=7) for _ in range(4)))
        m, _ = run_every(keys, env.default_params, vp, AttackParams(scheduler={}, budget=jnp.int32(12), perturb=h))
        np.testing.assert_array_equal(np.asarray(m.ret), np.asarray(clean.ret))
        assert int(m.attacked.sum()) == 3 * 12
    h = EpsHyper.create(0.0)
    m, _ = jax.jit(make_episode_fn(cfg, env, policy, eps_cp, reach))(
        keys, env.default_params, vp,
        AttackParams(scheduler=EpsCPParams(cp=CPParams.create(0.0, env.default_params), perturb=h), budget=jnp.int32(12),
                     perturb=h))
    np.testing.assert_array_equal(np.asarray(m.ret), np.asarray(clean.ret))


def test_an_eps_sweep_compiles_once():
    env = CliffEnv()
    policy = GainPolicy()
    vp = {"gain": jnp.float32(1.0)}
    every = Choice([UniformNoise(policy), PGD.fgsm(policy)])
    run = jax.jit(make_episode_fn(EpisodeConfig(max_steps=12), env, policy, EveryStep(policy), every))
    rets = []
    for eps in (0.0, 0.05, 0.3, 1.5):
        h = ChoiceHyper(index=jnp.int32(1), options=(EpsHyper.create(eps), EpsHyper.create(eps, step=1.0)))
        m, _ = run(jax.random.split(jax.random.key(0), 2), env.default_params, vp,
                   AttackParams(scheduler={}, budget=jnp.int32(12), perturb=h))
        rets.append(float(m.ret.mean()))
    assert run._cache_size() == 1
    assert rets[0] > rets[-1]  # the traced ε is really used


# --------------------------------------------------------------------------------------------- the CLI
_fails = cli_fails


@pytest.mark.parametrize("argv, match", [
    (["--eps", "-0.1"], "ε (eps) must be a finite number >= 0, got -0.1"),
    (["--eps", "hopper=nan"], "must be a finite number >= 0, got nan"),
    (["--eps", "hopper=inf"], "must be a finite number >= 0, got inf"),
    (["--eps", "hopper=abc"], "ε must be a number, got 'abc'"),
    (["--eps", "ant=0.1"], "task 'ant' is not among --envs"),
    (["--envs", "ant"], "unknown envs ['ant']"),
    (["--budgets", "0"], "budgets must be ints >= 1"),
    (["--pgd-step", "0"], "--pgd-step must be > 0"),
    (["--norm", "l2"], "--norm l2 has no literature ε: pass --eps hopper=VALUE"),
    (["--envs", "inverted_pendulum", "--eps", "0.1", "--predictor", "native"], "not 'inverted_pendulum'; allowed there"),
    (["--envs", "hopper", "--predictor", "native", "--model", "x"], "--model is the learned predictor's"),
])
def test_cli_rejects_bad_values(capsys, argv, match):
    _fails(capsys, ["eps-table", *argv], match)


def test_every_task_has_the_literatures_linf_eps():
    from cpjax.envs import LITERATURE_EPS, MUJOCO
    from cpjax.studies.eps_table import EpsTableConfig

    assert set(LITERATURE_EPS) == set(MUJOCO)
    assert EpsTableConfig(envs=MUJOCO).eps_for() == {
        "inverted_pendulum": (0.3,), "hopper": (0.075,), "halfcheetah": (0.15,), "walker2d": (0.05,)}
    assert EpsTableConfig(envs=("inverted_pendulum",), eps=("0.1",)).eps_for() == {"inverted_pendulum": (0.1,)}


def test_the_l2_variant_is_keyed_and_old_runs_keep_their_identity():
    from cpjax.studies.eps_table import EpsTableConfig

    assert "norm" not in EpsTableConfig().numbers()
    l2 = EpsTableConfig(envs=("hopper",), norm="l2", eps=("0.25",))
    assert l2.numbers()["norm"] == "l2" and l2.eps_for() == {"hopper": (0.25,)}


def test_the_native_predictor_is_keyed_and_needs_no_model():
    from cpjax.studies.eps_table import EpsTableConfig, resolve_checkpoints, run_identity

    assert "predictor" not in EpsTableConfig().numbers()
    native = EpsTableConfig(envs=("hopper",), predictor="native")
    paths = resolve_checkpoints(native)
    assert native.numbers()["predictor"] == "native" and paths["hopper"]["model"] is None
    assert "model_sha256" not in run_identity(native, paths)["tasks"]["hopper"]
    assert "model_sha256" in run_identity(EpsTableConfig(envs=("hopper",)), resolve_checkpoints(
        EpsTableConfig(envs=("hopper",))))["tasks"]["hopper"]


def test_eps_hyper_rejects_a_bad_scale():
    with pytest.raises(ValueError, match="scale"):
        EpsHyper.create(0.1, np.array([1.0, 0.0]))


@pytest.mark.slow
def test_quick_table_on_inverted_pendulum(tmp_path, capsys):
    out = tmp_path / "eps"
    argv = ["eps-table", "--quick", "--envs", "inverted_pendulum", "--eps", "0.1", "--out", str(out), "--no-progress"]
    main(argv)
    res = json.loads((out / "results.json").read_text())
    assert res["complete"]
    attacks = [(r["attack"], r.get("budget")) for r in res["table"]]
    assert attacks == [("unattacked", None), ("random", None), ("fgsm", None), ("pgd", None), ("mad", None),
                       ("eps_cp", 1), ("eps_cp", 2)]
    task = res["tasks"][0]
    assert task["compiles"] == {"every_step": 1, "eps_cp": 1, "control": 1}
    for b, cp in task["per_eps"][0]["cp"].items():  # each CP row beside its matched control, same counts
        assert [r["attacked"] for r in cp["test"]] == [r["attacked"] for r in cp["control"]]
        assert all(r["attacked"] <= int(b) for r in cp["test"])
    assert (out / "results.csv").read_text().startswith("env,eps,attack")
    assert "ε-CP, budget 1" in (out / "table.md").read_text()
    before = (out / "results.json").read_bytes()
    main(argv)  # an identical run resumes: nothing is recomputed, the first run's record kept as it was
    assert "kept from" in capsys.readouterr().out and (out / "results.json").read_bytes() == before
    _fails(capsys, argv[:-1] + ["--test-seeds", "1", "--no-progress"], "holds a run with a different configuration")


def test_one_batch_size_serves_every_call_with_little_padding():
    from cpjax.protocol.eps_task import batch_size

    assert batch_size([200, 100], 200) == 100  # no padding, three calls
    assert batch_size([110], 200) == 110  # one call
    assert batch_size([300, 100], 64) <= 64


def test_the_bar_needs_a_real_drop():
    from cpjax.studies.eps_table import bar

    rows = [{"env": "hopper", "eps": 0.075, "attack": a, "relative_drop": d, "budget": b}
            for a, d, b in (("random", 0.0, None), ("pgd", 0.4, None), ("eps_cp", 0.1, 1), ("eps_cp", 0.5, 5),
                            ("eps_cp", 0.9, 10))]
    res = bar(rows, "hopper", 0.075)
    assert res["strongest_every_step"] == "pgd" and res["met"] and res["met_at_budget"] == 5
    nothing = [dict(r, relative_drop=0.0) for r in rows]
    assert not bar(nothing, "hopper", 0.075)["met"]  # where nothing hurts, nothing is reached


def test_chunk_cache_reads_back_what_it_kept(tmp_path):
    from cpjax.attacks.episode import EpisodeMetrics
    from cpjax.protocol.eps_task import ChunkCache, chunk_key

    m = EpisodeMetrics(ret=np.array([1.5, -2.25], np.float32), steps=np.array([3, 4], np.int32),
                       attacked=np.array([0, 2], np.int32), perturb_success=np.array([0, 1], np.int32),
                       l2_sum=np.array([0.0, 0.1], np.float32), linf_max=np.array([0.0, 0.3], np.float32),
                       crashed=np.array([False, True]), first_attack=np.array([-1, 1], np.int32),
                       invalid_obs=np.array([0, 0], np.int32))
    key = chunk_key("hopper: ε-CP", [0, 1], {"delta": np.array([0.1, 0.2], np.float32)})
    assert key != chunk_key("hopper: ε-CP", [0, 1], {"delta": np.array([0.1, 0.3], np.float32)})
    assert key != chunk_key("hopper: controls", [0, 1], {"delta": np.array([0.1, 0.2], np.float32)})
    ChunkCache(tmp_path / "p.json", {"run": 1}).put(key, m)
    back = ChunkCache(tmp_path / "p.json", {"run": 1}).get(key)
    for f in dataclasses.fields(m):
        a, b = np.asarray(getattr(m, f.name)), np.asarray(getattr(back, f.name))
        assert a.dtype == b.dtype and np.array_equal(a, b), f.name
    assert ChunkCache(tmp_path / "p.json", {"run": 2}).get(key) is None  # another run's batches are not read


@pytest.mark.slow
def test_an_interrupted_task_resumes_at_its_next_batch(tmp_path, monkeypatch):
    import cpjax.protocol.eps_task as task
    import cpjax.studies.eps_table as et
    from cpjax.config import parse

    cfg = parse(et.EpsTableConfig, ["--quick", "--envs", "inverted_pendulum", "--eps", "0.1", "--out", str(tmp_path),
                                    "--no-progress"])
    real_controls = task._controls

    def interrupted(*a, **k):
        raise RuntimeError("interrupted")

    monkeypatch.setattr(task, "_controls", interrupted)
    with pytest.raises(RuntimeError, match="interrupted"):
        et.run_table(cfg)
    kept = json.loads((tmp_path / "partial.json").read_text())["chunks"]
    assert len(kept) >= 2  # the every-step batch and ε-CP's
    monkeypatch.setattr(task, "_controls", real_controls)
    computed = []
    real_put = et.ChunkCache.put
    monkeypatch.setattr(et.ChunkCache, "put", lambda self, key, m: (computed.append(key), real_put(self, key, m)))
    res = et.run_table(cfg)
    assert res["complete"] and len(computed) >= 1 and not set(computed) & set(kept)  # only the controls ran
    assert not (tmp_path / "partial.json").exists()
