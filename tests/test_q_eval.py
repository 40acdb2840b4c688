"""Fitted Q evaluation of a fixed policy (cpjax/agents/q_eval.py), ``cpjax train-critic``, and the
critic attack on a fitted critic.

The fake env: the observation ``x`` is drawn in ``[-1, 1]`` at reset and never changes; the reward
is ``x + a``; an episode with ``x > 0.5`` terminates after its first step, every other one is
truncated after ``max_steps``.  Under ``pi(x) = k x`` the infinite-horizon action value is known in
closed form: ``Q(x, a) = x + a + gamma V(x)`` with ``V(x) = (1 + k) x / (1 - gamma)`` (``x <= 0.5``),
``Q(x, a) = x + a`` (``x > 0.5``).  Truncation after 20 steps leaves ``gamma^20 = 12 %`` of the value
in the tail: fitted Q only matches the closed form if it bootstraps through truncation.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.agents.q_eval import (QCritic, QEvalConfig, collect_rollouts, discounted_returns, fit_q, split_envs,
                                 td_errors)
from cpjax.types import BoxSpace
from fakes import cli_fails

GAMMA, K = 0.9, 0.5


class FakeHostEnv:
    """``HostMujoco``'s interface on the constant-state env of the module docstring."""

    obs_dim, act_dim = 1, 1

    def __init__(self, num_envs: int, seed: int = 0, max_steps: int = 20):
        self.num_envs, self.max_steps = num_envs, max_steps
        self.rng = np.random.default_rng(seed)
        self.x = np.zeros((num_envs, 1), np.float32)
        self.t = np.zeros(num_envs, int)

    def reset(self):
        self.x = self.rng.uniform(-1, 1, (self.num_envs, 1)).astype(np.float32)
        self.t[:] = 0
        return self.x.copy()

    def step(self, a):
        a = np.clip(a, -1, 1)
        r = (self.x + a)[:, 0].astype(np.float32)
        self.t += 1
        final = self.x.copy()
        term = self.x[:, 0] > 0.5
        trunc = ~term & (self.t >= self.max_steps)
        done = term | trunc
        self.x[done] = self.rng.uniform(-1, 1, (int(done.sum()), 1))
        self.t[done] = 0
        return self.x.copy(), r, term, trunc, final


@dataclasses.dataclass(frozen=True)
class Linear:
    """``pi(x) = k x``: a ``Policy`` of one action."""

    action_space: BoxSpace = BoxSpace(act_dim=1)

    def output(self, params, obs):
        return params["k"] * obs

    def act(self, params, obs):
        return self.output(params, obs)


def closed_form(x, a):
    v = (1 + K) * x / (1 - GAMMA)
    return x + a + np.where(x > 0.5, 0.0, GAMMA * v)


@pytest.fixture(scope="module")
def fitted():
    policy, pparams = Linear(), {"k": jnp.float32(K)}
    data = collect_rollouts(0, FakeHostEnv(16, seed=0), policy, pparams, steps=250, action_noise=0.6)
    train, test = split_envs(data, 0.25)
    critic = QCritic(1, 1, hidden=(64, 64))
    cfg = QEvalConfig(gamma=GAMMA, steps=6000, batch_size=256, lr=1e-3, tau=0.01, chunk=1000, seed=0)
    params, hist = fit_q(critic, policy, pparams, train, cfg, progress=False)
    return critic, params, hist, policy, pparams, test


def test_collect_records_rewards_and_both_ends(fitted):
    *_, test = fitted
    assert test.reward.shape == test.terminated.shape == test.truncated.shape == test.obs.shape[:2]
    assert bool(jnp.any(test.terminated)) and bool(jnp.any(test.truncated))
    assert not bool(jnp.any(test.terminated & test.truncated))
    np.testing.assert_allclose(test.reward, (test.obs + test.action)[..., 0], atol=1e-6)


def test_fitted_q_matches_the_closed_form(fitted):
    critic, params, hist, *_ = fitted
    assert hist["loss"][-1] < hist["loss"][0]
    xs = np.concatenate([np.linspace(-0.9, 0.35, 12), np.linspace(0.65, 0.9, 4)]).astype(np.float32)
    for da in (0.0, -0.3, 0.3):
        a = np.clip(K * xs + da, -1, 1)
        q = np.asarray(jax.vmap(critic, in_axes=(None, 0, 0))(params, xs[:, None], a[:, None]))
        want = closed_form(xs, a)
        # the spread of Q over x is ~20: within 0.5 everywhere, a tail ignored would be off by up to 1.7
        np.testing.assert_allclose(q, want, atol=0.5)


def test_fitted_q_agrees_with_monte_carlo_returns(fitted):
    """On clean episodes long enough for the tail to vanish: Q(x_0, pi(x_0)) ~ the discounted return."""
    critic, params, _, policy, pparams, _ = fitted
    env = FakeHostEnv(32, seed=7, max_steps=200)
    clean = collect_rollouts(1, env, policy, pparams, steps=200, action_noise=0.0)
    g = discounted_returns(clean.reward, clean.terminated | clean.truncated, GAMMA)[0]
    q = np.asarray(jax.vmap(critic, in_axes=(None, 0, 0))(params, clean.obs[0], clean.action[0]))
    x = np.asarray(clean.obs[0, :, 0])
    away = np.abs(x - 0.5) > 0.1  # the closed form jumps at x = 0.5
    assert np.corrcoef(q[away], g[away])[0, 1] > 0.99
    assert np.sqrt(np.mean((q[away] - g[away]) ** 2)) < 0.5


def test_td_error_is_small_on_held_out_episodes(fitted):
    critic, params, _, policy, pparams, test = fitted
    td = td_errors(critic, params, policy, pparams, test, GAMMA)
    assert td["td_rmse"] < 0.25 and td["td_rmse_over_q_std"] < 0.05, td


def test_discounted_returns_restart_at_episode_ends():
    r = np.ones((4, 1))
    done = np.array([[False], [True], [False], [False]])
    np.testing.assert_allclose(discounted_returns(r, done, 0.5)[:, 0], [1.5, 1.0, 1.5, 1.0])


def test_the_critic_attack_lowers_q_of_the_fitted_critic(fitted):
    """PGD with the critic objective inside the ε-box: Q(s, pi(s + dx)) below Q(s, pi(s))."""
    from cpjax.attacks.pgd import PGD, EpsHyper, PGDConfig

    critic, params, _, policy, pparams, _ = fitted
    attack = PGD(policy, PGDConfig(steps=5, objective="critic", random_start=False), critic=critic)
    hyper = EpsHyper.create(0.2, 1.0, step=0.25, critic=params)
    xs = jnp.linspace(-0.9, 0.35, 9)[:, None]
    res = jax.vmap(attack, in_axes=(None, 0, None, None))(pparams, xs, jnp.zeros(1), hyper)
    q = jax.vmap(critic, in_axes=(None, 0, 0))
    clean = q(params, xs, jax.vmap(policy.act, in_axes=(None, 0))(pparams, xs))
    attacked = q(params, xs, jax.vmap(policy.act, in_axes=(None, 0))(pparams, res.adv_obs))
    assert bool(jnp.all(res.success)) and bool(jnp.all(attacked < clean - 0.05))
    assert bool(jnp.all(jnp.abs(res.adv_obs - xs) <= 0.2 + 1e-6))


# --------------------------------------------------------------------------------------------- the CLI
@pytest.mark.parametrize("argv, match", [
    (["train-critic", "--env", "driving"], "unknown env 'driving' for train-critic; allowed: hopper"),
    (["train-critic", "--gamma", "1"], "--gamma must be in (0, 1), got 1.0"),
    (["train-critic", "--num-envs", "1"], "--num-envs must be >= 2"),
    (["train-critic", "--train-steps", "0"], "--train-steps must be >= 1, got 0"),
    (["train-critic", "--action-noise", "nan"], "--action-noise must be a finite number >= 0"),
    (["train-critic", "--holdout", "0"], "--holdout must be in (0, 1)"),
    (["train-critic", "--lr", "-1"], "--lr must be in (0, 1]"),
    (["train-critic", "--probe-states", "-1"], "--probe-states must be >= 0"),
    (["eps-table", "--critic", "hoper=/x"], "unknown env 'hoper'"),
    (["eps-table", "--critic", "/x"], "with several envs give ENV=PATH entries"),
    (["eps-table", "--envs", "hopper", "--critic", "/x", "--no-critic-attack"], "--critic needs the critic attack"),
])
def test_bad_values_are_named(capsys, argv, match):
    cli_fails(capsys, argv, match)


def test_train_critic_never_replaces_a_shipped_checkpoint(capsys, tmp_path):
    from cpjax import zoo

    shipped = zoo.resolve(None, "hopper", "critic")
    if not shipped.with_suffix(".json").exists():  # the output check does not need one: fake it
        pytest.skip("no shipped hopper critic")
    cli_fails(capsys, ["train-critic", "--env", "hopper", "--out", str(shipped)], "exists; pass --overwrite")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    cli_fails(capsys, ["train-critic", "--out", str(blocker / "sub" / "c")], "error:")


def _fake_critic(tmp_path, env_name: str, victim_sha256: str | None = None):
    """An untrained critic of the shipped ``env_name`` victim, saved where eps-table can read it."""
    from cpjax import zoo
    from cpjax.envs import make

    env = make(env_name)
    critic = QCritic(env.obs_dim, env.action_space.act_dim, hidden=(8,))
    path = tmp_path / "critic_q"
    zoo.save_critic(path, critic, critic.init(jax.random.key(0)), env,
                    victim_sha256=victim_sha256 or zoo.victim_digest(None, env_name))
    return path


def test_eps_table_refuses_a_critic_of_another_victim_and_a_missing_one(capsys, tmp_path):
    path = _fake_critic(tmp_path, "hopper", victim_sha256="0000")
    capsys.readouterr()  # building the env may warn on stderr
    base = ["eps-table", "--envs", "hopper", "--out", str(tmp_path / "o")]
    cli_fails(capsys, base + ["--critic", str(path)], "was fitted to the victim with sha256 0000")
    cli_fails(capsys, base + ["--critic", str(tmp_path / "nope")], "no critic for hopper at")


def test_a_critic_leaves_the_identity_of_tasks_without_one(tmp_path):
    from cpjax.studies.eps_table import EpsTableConfig, resolve_checkpoints, run_identity

    path = _fake_critic(tmp_path, "hopper")
    # inverted_pendulum ships no critic (hopper, walker2d and halfcheetah do): its identity must not move
    ip_eps = ("inverted_pendulum=0.05",)  # no literature ε for it: any value will do here
    plain = EpsTableConfig(envs=("hopper", "inverted_pendulum"), eps=ip_eps, critic_attack=False)
    with_critic = EpsTableConfig(envs=("hopper", "inverted_pendulum"), eps=ip_eps, critic=(f"hopper={path}",))
    a, b = (run_identity(c, resolve_checkpoints(c)) for c in (plain, with_critic))
    assert a["config"] == b["config"] and a["tasks"]["inverted_pendulum"] == b["tasks"]["inverted_pendulum"]
    assert "critic_sha256" not in b["tasks"]["inverted_pendulum"]
    assert "critic_sha256" not in a["tasks"]["hopper"] and "critic_sha256" in b["tasks"]["hopper"]
    assert {k: v for k, v in b["tasks"]["hopper"].items() if k != "critic_sha256"} == a["tasks"]["hopper"]


@pytest.mark.slow
def test_quick_table_runs_the_critic_attack(tmp_path, capsys):
    """The plumbing end to end on inverted_pendulum with an untrained critic (numbers not asserted)."""
    import json

    from cpjax.cli import main

    path = _fake_critic(tmp_path, "inverted_pendulum")
    out = tmp_path / "eps"
    argv = ["eps-table", "--quick", "--envs", "inverted_pendulum", "--eps", "0.1", "--critic", str(path),
            "--out", str(out), "--no-progress"]
    main(argv)
    res = json.loads((out / "results.json").read_text())
    attacks = [(r["attack"], r.get("budget")) for r in res["table"]]
    assert attacks == [("unattacked", None), ("random", None), ("fgsm", None), ("pgd", None), ("mad", None),
                       ("critic", None), ("eps_cp", 1), ("eps_cp", 2)]
    assert res["tasks"][0]["compiles"] == {"every_step": 1, "eps_cp": 1, "control": 1, "critic": 1}
    assert "critic Q (PGD, 3 steps), every step" in (out / "table.md").read_text()
    main(argv)  # an identical run resumes
    assert "kept from" in capsys.readouterr().out
    cli_fails(capsys, argv[:6] + ["--out", str(out), "--no-progress"], "that run had the critic attack for "
              "inverted_pendulum: pass its --critic")


def test_a_run_made_before_the_critic_says_how_to_resume_it(tmp_path):
    import json

    from cpjax.studies.eps_table import EpsTableConfig, prepare_output
    from cpjax.protocol.runs import RunMismatch

    cfg = EpsTableConfig(envs=("hopper",), out=str(tmp_path))
    task = {"eps": [0.075], "deltas": [0.1], "victim_sha256": "v", "model_sha256": "m"}
    config = json.loads(json.dumps(cfg.numbers()))
    (tmp_path / "results.json").write_text(json.dumps({"identity": {"config": config, "tasks": {"hopper": task}}}))
    with pytest.raises(RunMismatch, match="adds the critic attack for hopper: --no-critic-attack resumes"):
        prepare_output(cfg, {"config": config, "tasks": {"hopper": {**task, "critic_sha256": "c"}}})
    assert prepare_output(cfg, {"config": config, "tasks": {"hopper": task}})[1] is not None
