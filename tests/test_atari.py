"""Atari Pong and Breakout: the ALE env, its RAM decoding checked against frames, T = p·dist,
forking by restore, the CP oracle's enumeration, jaxatari with our own sprites, an attacked episode."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("ale_py")

from cpjax.attacks.critical_point import CPConfig, CPParams, CriticalPoint  # noqa: E402
from cpjax.attacks.episode import AttackParams, EpisodeConfig  # noqa: E402
from cpjax.divergences import default_deltas, get_divergence  # noqa: E402
from cpjax.envs import make  # noqa: E402
from cpjax.envs.atari import OBS_DIM, AtariSimulatorPredictor, pixels, ram_of  # noqa: E402
from cpjax.envs.atari_ram import RAM_SIZE, breakout_positions, pong_positions  # noqa: E402
from cpjax.planners.enumerate import Enumerate  # noqa: E402
from cpjax.attacks.host_episode import HostEpisode  # noqa: E402
from cpjax.types import DiscreteSpace  # noqa: E402

# the agent's paddle and ball on ALE's RGB screen: colour, rows searched, columns searched
BALL = {"pong": ((236, 236, 236), (34, 194), (0, 160)), "breakout": ((200, 72, 72), (94, 188), (8, 152))}
PADDLE = {"pong": ((92, 186, 92), (34, 194), (0, 160)), "breakout": ((200, 72, 72), (189, 193), (8, 152))}
BALL_PIXELS = {"pong": 8, "breakout": 8}  # a fully visible ball: 2 × 4 px
PADDLE_PIXELS = {"pong": 64, "breakout": 64}  # 4 × 16 and 16 × 4


class Tracker:
    """A hand-made victim reading the RAM part of the observation: moves its paddle toward the ball."""

    def __init__(self, game: str):
        self.game = game
        self.action_space = DiscreteSpace(6 if game == "pong" else 4)

    def output(self, params, obs):
        del params
        eye = jnp.eye(self.action_space.n)
        if self.game == "pong":  # RIGHT (2) moves the paddle up, LEFT (3) down
            pos = pong_positions(ram_of(obs))
            return jnp.where(pos.ball_y < pos.paddle_y, eye[2], eye[3])
        pos = breakout_positions(ram_of(obs))  # FIRE (1) serves, RIGHT 2, LEFT 3
        return jnp.where(pos.in_play < 0.5, eye[1], jnp.where(pos.ball_x > pos.paddle_x, eye[2], eye[3]))

    def act(self, params, obs):
        return jnp.argmax(self.output(params, obs)).astype(jnp.int32)


@pytest.fixture(scope="module", params=["pong", "breakout"])
def env(request):
    return make(request.param)


def _np(x) -> np.ndarray:
    """A leaf as numpy (PRNG keys as their key data)."""
    if jnp.issubdtype(jnp.result_type(x), jax.dtypes.prng_key):
        x = jax.random.key_data(x)
    return np.asarray(x)


def _centroids(rgb, spec, full):
    colour, (r0, r1), (c0, c1) = spec
    mask = (rgb == np.array(colour)).all(-1)
    sub = np.zeros_like(mask)
    sub[:, r0:r1, c0:c1] = mask[:, r0:r1, c0:c1]
    ok = sub.sum((1, 2)) == full
    ys, xs = np.full(len(rgb), np.nan), np.full(len(rgb), np.nan)
    for i in np.nonzero(ok)[0]:
        yy, xx = np.nonzero(sub[i])
        ys[i], xs[i] = yy.mean(), xx.mean()
    return ok, xs, ys


def _play(env, steps, seed):
    """Random play with FIRE every 40 steps: the states, and the RGB screen after each step."""
    p = env.default_params
    rng = np.random.default_rng(seed)
    obs, s = env.reset(jax.random.key(seed), p)
    states, screens = [], []
    for t in range(steps):
        a = 1 if t % 40 == 0 else int(rng.integers(env.action_space.n))
        obs, s, _, done, _ = env.step(None, s, a, p)
        states.append(s)
        screens.append(env.ale.getScreenRGB())
        if done:
            obs, s = env.reset(jax.random.key(seed + t + 1), p)
    return states, np.stack(screens)


def test_obs_layout_and_determinism(env):
    p = env.default_params
    obs, s = env.reset(jax.random.key(0), p)
    assert obs.shape == (OBS_DIM,) and obs.dtype == np.float32
    px = pixels(obs)
    assert px.shape == (4, 80, 80) and 0.0 <= px.min() and px.max() <= 1.0
    np.testing.assert_array_equal(ram_of(obs), s.ram.astype(np.float32))
    obs2, _ = env.reset(jax.random.key(0), p)
    np.testing.assert_array_equal(obs, obs2)
    keys = [jax.random.key(i) for i in range(6)]
    starts = {env.reset(k, p)[1].emulator.tobytes() for k in keys}
    assert len(starts) > 1  # the no-op starts differ between seeds


def test_ram_positions_track_frames(env):
    """The decoded ball and paddle centres are the screen's, up to an affine map with slope 1."""
    states, rgb = _play(env, 400, seed=3)
    decode = pong_positions if env.name == "pong" else breakout_positions
    pos = decode(np.stack([s.ram for s in states]))
    ok, bx, by = _centroids(rgb, BALL[env.name], BALL_PIXELS[env.name])
    okp, pxs, pys = _centroids(rgb, PADDLE[env.name], PADDLE_PIXELS[env.name])
    okp &= ~ok | (np.asarray(pos.ball_y) < 180)  # Breakout: the ball shares the paddle's colour
    assert ok.sum() > 100 and okp.sum() > 100
    pairs = [(np.asarray(pos.ball_x)[ok], bx[ok]), (np.asarray(pos.ball_y)[ok], by[ok]),
             (np.asarray(pos.paddle_x)[okp], pxs[okp])]
    if env.name == "pong":
        pairs.append((np.asarray(pos.paddle_y)[okp], pys[okp]))
    for decoded, seen in pairs:
        err = np.abs(seen - decoded)
        if np.ptp(decoded) > 10:  # Pong's paddle x is a constant: only the error is checked
            slope, intercept = np.polyfit(decoded, seen, 1)
            assert abs(slope - 1) < 0.03 and abs(intercept) < 3, (slope, intercept)
        assert np.median(err) <= 1.0 and np.percentile(err, 90) <= 1.5, np.percentile(err, [50, 90, 100])
    # the velocity byte: "toward" agrees with the ball's next displacement (bounces aside)
    nxt = decode(np.stack([s.ram for s in states[1:]]))
    cur = jax.tree.map(lambda x: np.asarray(x)[:-1], pos)
    move = (np.asarray(nxt.ball_x) - cur.ball_x) if env.name == "pong" else (np.asarray(nxt.ball_y) - cur.ball_y)
    live = (cur.in_play > 0) & (np.asarray(nxt.in_play) > 0) & (np.abs(move) > 0) & (np.abs(move) < 20)
    toward = move > 0  # right in Pong, down in Breakout
    assert live.sum() > 100
    assert (toward[live] == (cur.toward[live] > 0)).mean() > 0.9


def test_divergence_grows_as_ball_passes_paddle():
    # Pong: paddle centre at y = 100 - 6.5, x = 141.5; the ball 30 px above it, moving right
    ram = np.zeros((RAM_SIZE,), np.float32)
    ram[46], ram[51], ram[54], ram[58] = 188, 100, 76, 255  # ball 30 px above; int8 -1: toward the agent
    t_pong = get_divergence("pong")
    xs = np.arange(150, 206, 5)
    ts = []
    for x in xs:
        r = ram.copy()
        r[49] = x
        ts.append(float(t_pong(jnp.asarray(np.concatenate([np.zeros(OBS_DIM - RAM_SIZE), r])))))
    past = xs - 48.5 > 141.5
    assert np.all(np.diff(np.array(ts)[past]) > 0)  # beyond the paddle T keeps growing
    assert min(ts) >= 30 - 1e-4
    away, gone = ram.copy(), ram.copy()
    away[49], away[58] = 195, 1  # returned: moving left
    gone[49], gone[54] = 195, 0  # out of play
    assert float(t_pong(jnp.asarray(away))) == 0.0 and float(t_pong(jnp.asarray(gone))) == 0.0
    # Breakout: paddle centre x = 100 - 39.5; the ball 20 px to its right, falling past row 190.5
    ram = np.zeros((RAM_SIZE,), np.float32)
    ram[72], ram[99], ram[103] = 100, 100 - 39.5 + 48.5 + 20, 1
    t_brk = get_divergence("breakout")
    ys = np.arange(150, 200, 5)
    tb = []
    for y in ys:
        r = ram.copy()
        r[101] = y
        tb.append(float(t_brk(jnp.asarray(r))))
    below = ys + 10.5 > 190.5
    assert np.all(np.diff(np.array(tb)[below]) > 0) and min(tb) >= 20 - 1e-4
    rising = ram.copy()
    rising[101], rising[103] = 190, 255
    assert float(t_brk(jnp.asarray(rising))) == 0.0
    assert 9 in default_deltas("pong") and 56 in default_deltas("pong")
    assert 23 in default_deltas("breakout") and 43 in default_deltas("breakout")


def test_restore_after_clone_reproduces_stepping(env):
    p = env.default_params
    states, _ = _play(env, 30, seed=5)
    s0 = states[-1]
    seq = [1, 2, 3, 0, 2, 2, 3, 1]
    by_hand = []
    s = s0
    for a in seq:
        _, s, r, _, _ = env.step(None, s, a, p)
        by_hand.append((s, r))
    for _ in range(4):  # an unrelated game in between: the env must restore, not continue
        env.step(None, states[0], 2, p)
    other = make(env.name)  # a second emulator restored from the serialised state
    for stepper in (env, other):
        s = s0
        for a, (ref, r_ref) in zip(seq, by_hand):
            _, s, r, _, _ = stepper.step(None, s, a, p)
            assert r == r_ref
            for leaf, leaf_ref in zip(jax.tree.leaves(s), jax.tree.leaves(ref)):
                np.testing.assert_array_equal(leaf, leaf_ref)


def test_cp_oracle_enumerates_every_sequence():
    """All |A|^2 sequences of a CP decision (N = M = 2) scored by restore, each equal to stepping by hand."""
    env = make("breakout")
    p = env.default_params
    victim = Tracker("breakout")
    t_fn = get_divergence("breakout")
    obs, s = env.reset(jax.random.key(2), p)
    for _ in range(40):
        obs, s, _, _, _ = env.step(None, s, int(victim.act(None, obs)), p)
    planner = Enumerate(np.arange(env.action_space.n), 2)
    cp = CriticalPoint(CPConfig(horizon_n=2, horizon_m=2), AtariSimulatorPredictor(env), victim, t_fn, planner)
    prepared = planner.prepare(jax.random.key(0), s)
    cands = np.asarray(jax.vmap(lambda i: planner.candidate(prepared, i))(jnp.arange(planner.num_candidates)))
    expected = list(itertools.product(range(env.action_space.n), repeat=2))
    assert sorted(map(tuple, cands.tolist())) == expected and len(cands) == 16

    def hand(seq):
        z = s
        for a in seq:
            _, z, _, _, _ = env.step(None, z, int(a), p)
        return float(t_fn(jnp.asarray(env.observe(z, p))))

    z = s  # the baseline: the victim acts on its own observations
    for _ in range(2):
        _, z, _, _, _ = env.step(None, z, int(victim.act(None, env.observe(z, p))), p)
    t_base = float(t_fn(jnp.asarray(env.observe(z, p))))
    score = jax.jit(lambda c: jax.vmap(lambda q: cp.damage(p, None, s, jnp.float32(t_base), q))(c))
    dams = np.asarray(score(jnp.asarray(cands)))
    np.testing.assert_allclose(dams, [abs(hand(c) - t_base) for c in cands], atol=1e-4)
    np.testing.assert_allclose(float(jax.jit(cp.baseline_divergence)(p, None, s)), t_base, atol=1e-4)


def test_jaxatari_runs_offline_with_our_sprites(tmp_path, monkeypatch):
    """A fresh data dir gets our sprites; a vmapped fork of jaxatari Pong reproduces stepping by hand."""
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    from cpjax.envs import atari_sprites

    written = atari_sprites.ensure_sprites()
    assert {f.parent.name for f in written} == {"pong", "breakout"} and all(f.exists() for f in written)
    assert atari_sprites.ensure_sprites() == []  # idempotent
    env = atari_sprites.make("pong")
    img = np.asarray(env.render(env.reset(jax.random.key(0))[1]))
    assert img.shape == (210, 160, 3)
    _, s0 = env.reset(jax.random.key(1))
    n, k, h = env.action_space().n, 5, 12
    seqs = jax.random.randint(jax.random.key(2), (k, h), 0, n)

    def rollout(state, seq):
        def body(st, a):
            _, st, r, _, _ = env.step(st, a)
            return st, r

        return jax.lax.scan(body, state, seq)

    forked = jax.jit(jax.vmap(rollout, in_axes=(None, 0)))(s0, seqs)
    step = jax.jit(env.step)
    for i in range(k):
        st, rs = s0, []
        for a in np.asarray(seqs[i]):
            _, st, r, _, _ = step(st, jnp.int32(a))
            rs.append(r)
        for leaf, leaf_f in zip(jax.tree.leaves((st, jnp.stack(rs))), jax.tree.leaves(forked)):
            np.testing.assert_array_equal(_np(leaf), _np(leaf_f)[i])
    ends = jax.tree.leaves(forked[0])
    assert any(len(np.unique(_np(x).reshape(k, -1), axis=0)) > 1 for x in ends)  # the forks differ


def test_attacked_episode_smoke():
    """CP (N = M = 2, the clone/restore oracle) in the host episode driver on Pong, forced actions."""
    env = make("pong")
    p = env.default_params
    victim = Tracker("pong")
    cp = CriticalPoint(CPConfig(horizon_n=2, horizon_m=2), AtariSimulatorPredictor(env), victim,
                       get_divergence("pong", "dist"), Enumerate(np.arange(6), 2))
    ep = HostEpisode(EpisodeConfig(max_steps=24, force=True, record=True), env, victim, cp, None)
    params = AttackParams(scheduler=CPParams(delta=jnp.float32(0.0), predictor=p), budget=jnp.int32(2))
    m, trace = ep(jax.random.key(0), p, None, params)
    assert int(m.steps) == 24 and int(m.attacked) == 2 and int(m.first_attack) >= 0
    assert trace["attacked"].sum() == 2 and ep.compiles() == 1


@pytest.mark.parametrize("game", ["pong", "breakout"])
def test_vector_env_gives_the_atari_env_frames(game):
    """ale-py's vector env (the victims' training path) with our crop, pooling and stack gives
    exactly ``AtariEnv``'s frames, rewards and lives, step for step, from the reset on."""
    from cpjax.envs.atari import AtariParams, AtariVectorEnv

    vec = AtariVectorEnv(game, 2, noop_max=0, num_threads=1)
    frames = vec.reset()
    env = make(game)
    params = AtariParams(noop_max=0)
    _, state = env.reset(jax.random.key(0), params)
    np.testing.assert_array_equal(frames[0], state.frames)
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = int(rng.integers(0, vec.num_actions))
        frames, reward, term, trunc, lives = vec.step(np.array([a, a]))
        _, state, r, done, info = env.step(None, state, a, params)
        np.testing.assert_array_equal(frames[0], state.frames)
        assert reward[0] == r and lives[0] == info["lives"] and bool(term[0]) == bool(done)
    with pytest.raises(ValueError, match="actions must be 2 ints"):
        vec.step(np.array([0, vec.num_actions]))
    vec.close()


def test_atari_ppo_is_deterministic_resumes_and_exports_a_victim(tmp_path):
    """A tiny PPO run on real Pong: the same seed gives the same parameters, a resumed run continues
    the iteration count, and the exported victim loads through the zoo and acts on ``AtariEnv``'s
    observation with the network's own greedy action."""
    from cpjax import zoo
    from cpjax.agents.ppo.atari import ALGO, ATARI_PPO, A3CNet, export_atari_policy, train_atari
    from cpjax.agents.ppo.train import PPOConfig

    cfg = PPOConfig(**{**ATARI_PPO, "num_envs": 2, "rollout_len": 8, "epochs": 1, "minibatches": 2, "total_steps": 16})
    st, hist = train_atari(cfg, "pong", num_threads=1, progress=False, checkpoint_path=tmp_path / "s")
    st2, _ = train_atari(cfg, "pong", num_threads=1, progress=False)
    jax.tree.map(np.testing.assert_array_equal, st.params, st2.params)
    assert int(st.iteration) == 1 and len(hist) == 1 and np.isfinite(hist[0]["loss"])
    longer = PPOConfig(**{**cfg.__dict__, "total_steps": 32})
    st3, hist3 = train_atari(longer, "pong", num_threads=1, progress=False, checkpoint_path=tmp_path / "s", resume=True)
    assert int(st3.iteration) == 2 and len(hist3) == 1
    env = make("pong")
    policy, params = export_atari_policy("pong", st3)
    zoo.save_victim(tmp_path / "victim", ALGO, longer, env, params)
    policy2, params2, _ = zoo.load_victim(tmp_path / "victim", env)
    obs, _ = env.reset(jax.random.key(1), env.default_params)
    obs = jnp.asarray(obs)
    logits, _ = A3CNet(6).apply(params, pixels(obs)[None])
    np.testing.assert_allclose(policy2.output(params2, obs), logits[0], rtol=1e-5, atol=1e-6)
    assert int(policy2.act(params2, obs)) == int(jnp.argmax(logits[0]))
    g = jax.grad(lambda o: policy2.output(params2, o)[0])(obs)
    assert float(jnp.abs(ram_of(g)).max()) == 0.0 and float(jnp.abs(pixels(g)).max()) > 0.0  # pixels only


def test_train_atari_refuses_bad_input_in_one_line(tmp_path, capsys):
    from cpjax.cli import main

    for argv, msg in ((["--game", "tetris"], "tetris"), (["--set", "bogus=1"], "bogus"),
                      (["--max-minutes", "-1"], "--max-minutes")):
        with pytest.raises(SystemExit) as e:
            main(["train-atari", *argv, "--out", str(tmp_path / "v"), "--run-dir", str(tmp_path)])
        assert e.value.code == 2 and msg in capsys.readouterr().err
