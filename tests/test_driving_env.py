"""Tests of the TORCS stand-in ``cpjax.envs.driving`` (CPU, shared compiled functions)."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.envs import tracks
from cpjax.envs.driving import (
    OBS_ANGLE,
    OBS_DIM,
    OBS_SPEEDX,
    OBS_SPEEDY,
    OBS_TRACK,
    OBS_TRACKPOS,
    RAY_ANGLES,
    RAY_RANGE,
    SPEED_SCALE,
    DrivingEnv,
    DrivingParams,
    DrivingState,
    reference_controller,
)
from cpjax.types import BoxSpace, DiscreteSpace, Env

EPISODE = 400
RECOVERY = 25  # steps the controller gets after the wrong step
SEEDS = 6  # reference-controller episodes per track
BATCH = 64  # batch size of the vmapped reset / step tests


@pytest.fixture(scope="module", autouse=True)
def _key_reuse_checks():
    with jax.debug_key_reuse(True):
        yield


@pytest.fixture(scope="module")
def env():
    return DrivingEnv()


@pytest.fixture(scope="module")
def params(env):
    return env.default_params


def _state(env, **fields) -> DrivingState:
    """A hand-made state: on track 0 (the oval's first straight) at 20 m/s unless overridden."""
    base = dict(s=50.0, d=0.0, mu=0.0, vx=20.0, vy=0.0, r=0.0, wheel=0.0, grip_f=1.0, grip_r=1.0, progress=0.0)
    base.update(fields)
    floats = {k: jnp.asarray(v, jnp.float32) for k, v in base.items() if k not in ("t", "track")}
    return DrivingState(
        **floats,
        t=jnp.asarray(base.get("t", 0), jnp.int32),
        track=jnp.asarray(base.get("track", 0), jnp.int32),
    )


@pytest.fixture(scope="module")
def fns(env):
    """Jitted single-instance and batched reset / step, shared by the tests."""
    return {
        "reset": jax.jit(env.reset),
        "step": jax.jit(env.step),
        "reset_b": jax.jit(jax.vmap(env.reset, in_axes=(0, None))),
        "step_b": jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None))),
    }


def _drive(env, key, params, steps):
    """Reset, then let the reference controller drive; returns the pre-step states and infos."""
    _, state = env.reset(key, params)

    def body(state, _):
        action = reference_controller(env, state, params)
        _, nxt, _, done, info = env.step(jax.random.PRNGKey(0), state, action, params)
        return nxt, (state, done, info)

    return jax.lax.scan(body, state, None, steps)[1]


@pytest.fixture(scope="module")
def drives(env, params):
    """Reference-controller episodes, ``SEEDS`` per track: ``{track: (states, done, info)}``."""
    drive = jax.jit(jax.vmap(lambda k, p: _drive(env, k, p, EPISODE), in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(7), env.num_tracks * SEEDS)
    keys = keys.reshape(env.num_tracks, SEEDS, 2)
    return {i: drive(keys[i], params.replace(track_id=i)) for i in range(env.num_tracks)}


@pytest.fixture(scope="module")
def after_wrong_step(env, params):
    """``f(states [B], steer [B]) -> crashed [B]``: one step at ``steer``, then the controller."""

    def one(state, steer, p):
        key = jax.random.PRNGKey(0)
        _, state, _, _, info = env.step(key, state, steer[None], p)

        def body(carry, _):
            state, crashed = carry
            _, state, _, _, info = env.step(key, state, reference_controller(env, state, p), p)
            return (state, crashed | info["crashed"]), None

        return jax.lax.scan(body, (state, info["crashed"]), None, RECOVERY)[0][1]

    return jax.jit(jax.vmap(one, in_axes=(0, 0, None)))


# ------------------------------------------------------------------------------------ protocol
def test_protocol_and_spaces(env):
    assert isinstance(env, Env)
    assert env.name == "driving" and env.obs_dim == OBS_DIM == 23
    assert env.action_space == BoxSpace(act_dim=1)
    assert env.obs_low.shape == env.obs_high.shape == (OBS_DIM,)
    assert np.all(env.obs_low < env.obs_high)
    assert isinstance(env.default_params, DrivingParams)
    discrete = DrivingEnv(discrete_actions=7)
    assert isinstance(discrete, Env) and discrete.action_space == DiscreteSpace(7)
    with pytest.raises(ValueError, match="discrete_actions"):
        DrivingEnv(discrete_actions=1)
    with pytest.raises(ValueError, match="unknown tracks"):
        DrivingEnv(tracks=("nurburgring",))


def test_reset_step_shapes_dtypes_jit_and_vmap(env, params, fns):
    obs, state = fns["reset"](jax.random.PRNGKey(0), params)
    chex.assert_shape(obs, (OBS_DIM,))
    chex.assert_type(obs, jnp.float32)
    for name, leaf in vars(state).items():
        chex.assert_shape(leaf, ())
        chex.assert_type(leaf, jnp.int32 if name in ("t", "track") else jnp.float32)
    obs, nxt, reward, done, info = fns["step"](jax.random.PRNGKey(1), state, jnp.zeros(1), params)
    chex.assert_shape([obs, reward, done, info["crashed"], info["truncated"], info["progress"]],
                      [(OBS_DIM,), (), (), (), (), ()])
    chex.assert_type([obs, reward, done, info["crashed"], info["truncated"], info["progress"]],
                     [jnp.float32, jnp.float32, jnp.bool_, jnp.bool_, jnp.bool_, jnp.float32])
    chex.assert_trees_all_equal_structs(state, nxt)
    assert int(nxt.t) == 1

    keys = jax.random.split(jax.random.PRNGKey(2), BATCH)
    obs_b, state_b = fns["reset_b"](keys, params)
    chex.assert_shape(obs_b, (BATCH, OBS_DIM))
    step_keys = jax.random.split(jax.random.PRNGKey(3), BATCH)
    out = fns["step_b"](step_keys, state_b, jnp.zeros((BATCH, 1)), params)
    chex.assert_shape([out[0], out[2], out[3]], [(BATCH, OBS_DIM), (BATCH,), (BATCH,)])
    chex.assert_tree_all_finite(out[:3])


def test_same_key_same_trajectory_different_keys_differ(env, params, fns):
    def trajectory(key):
        key_reset, key_steps = jax.random.split(key)
        obs, state = fns["reset"](key_reset, params)
        observations = [obs]
        for i, key_step in enumerate(jax.random.split(key_steps, 20)):
            action = jnp.full((1,), 0.3 * np.sin(i / 3))
            obs, state, *_ = fns["step"](key_step, state, action, params)
            observations.append(obs)
        return np.stack(observations)

    key_a, key_b = jax.random.split(jax.random.PRNGKey(11))
    np.testing.assert_array_equal(trajectory(key_a), trajectory(jax.random.clone(key_a)))
    assert not np.allclose(trajectory(key_a)[0], trajectory(key_b)[0])


def test_reset_track_choice_and_start_distribution(env, params, fns):
    keys = jax.random.split(jax.random.PRNGKey(5), BATCH)
    _, random_starts = fns["reset_b"](keys, params)
    assert set(np.asarray(random_starts.track).tolist()) == set(range(env.num_tracks))
    assert np.all(np.abs(random_starts.d) <= params.init_offset)
    assert np.all(np.abs(random_starts.mu) <= params.init_heading)
    assert np.all(random_starts.vx <= params.target_speed) and np.all(random_starts.vx > 10.0)
    _, fixed = fns["reset_b"](keys, params.replace(track_id=2))
    assert np.all(fixed.track == 2)
    assert np.all(fixed.s < env.table.length[2]) and np.all(fixed.s >= 0)


# ------------------------------------------------------------------------- observation, reward
def test_observation_of_a_hand_made_state(env, params):
    state = _state(env, d=2.0, vx=20.0, vy=-1.0)  # on the oval's first straight, 2 m left
    obs = np.asarray(jax.jit(env.observe)(state, params))
    hw = float(env.table.half_width[0])  # the oval
    assert obs[OBS_ANGLE] == 0.0
    np.testing.assert_allclose(obs[OBS_TRACKPOS], 2.0 / hw, rtol=1e-6)
    speeds = obs[[OBS_SPEEDX, OBS_SPEEDY]]
    np.testing.assert_allclose(speeds, [20 * SPEED_SCALE, -SPEED_SCALE], rtol=1e-6)
    rays = obs[OBS_TRACK] * RAY_RANGE
    np.testing.assert_allclose(rays[-1], hw - 2.0, atol=1e-3)  # +90 deg: the left edge
    np.testing.assert_allclose(rays[0], hw + 2.0, atol=1e-3)  # -90 deg: the right edge
    np.testing.assert_allclose(rays[13], (hw - 2.0) / np.sin(np.radians(40.0)), atol=1e-2)
    assert rays[9] == RAY_RANGE  # straight ahead along a 250 m straight: nothing within 200 m


def _brute_force_rays(env, state):
    """Ray distances against every edge segment of the track (numpy, float64)."""
    tab, i = env.table, int(state.track)
    x, y, psi = (float(v) for v in env.centreline(state.track, state.s))
    p = np.array([x - float(state.d) * np.sin(psi), y + float(state.d) * np.cos(psi)])
    n = tab.n_edge[i]
    out = np.full(len(RAY_ANGLES), RAY_RANGE)
    for side in tab.edges[i].astype(np.float64):
        a, b = side[:n], side[1 : n + 1]
        e = b - a
        for j, ang in enumerate(psi + float(state.mu) + RAY_ANGLES.astype(np.float64)):
            u = np.array([np.cos(ang), np.sin(ang)])
            den = u[0] * e[:, 1] - u[1] * e[:, 0]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((a[:, 0] - p[0]) * e[:, 1] - (a[:, 1] - p[1]) * e[:, 0]) / den
                w = ((a[:, 0] - p[0]) * u[1] - (a[:, 1] - p[1]) * u[0]) / den
            hit = (np.abs(den) > 1e-9) & (t >= 0) & (w >= 0) & (w <= 1)
            out[j] = min(out[j], t[hit].min(initial=RAY_RANGE))
    return out


def test_windowed_range_finders_match_brute_force(env, drives):
    rays = jax.jit(env.range_finders)
    rng = np.random.default_rng(0)
    for track, (states, _, _) in drives.items():
        for t in rng.choice(EPISODE, 6, replace=False):
            state = jax.tree.map(lambda x: x[0, t], states)  # noqa: B023
            state = state.replace(
                mu=state.mu + rng.uniform(-0.5, 0.5), d=state.d + rng.uniform(-3.0, 3.0)
            )
            expected = _brute_force_rays(env, state)
            np.testing.assert_allclose(np.asarray(rays(state)), expected, atol=2e-2)


def test_reward_formula_on_hand_made_states(env, params):
    hw = float(env.table.half_width[0])  # the oval
    cases = [  # (vx, mu, d, expected reward at reward_scale 0.1)
        (20.0, 0.0, 0.0, 2.0),
        (20.0, np.pi / 3, hw / 2, 0.0),
        (30.0, 0.0, -hw / 4, 0.1 * 30.0 * 0.75),
        (10.0, -0.2, 1.0, 0.1 * 10.0 * (np.cos(0.2) - 1.0 / hw)),
    ]
    for vx, mu, d, expected in cases:
        reward = env.reward(_state(env, vx=vx, mu=mu, d=d), params)
        np.testing.assert_allclose(reward, expected, atol=1e-5)
    # step() reports the reward of the state it arrives in
    state = _state(env, d=1.0, mu=0.05)
    _, nxt, reward, _, _ = jax.jit(env.step)(jax.random.PRNGKey(0), state, jnp.zeros(1), params)
    np.testing.assert_allclose(reward, 0.1 * nxt.vx * (np.cos(nxt.mu) - abs(nxt.d) / hw), rtol=1e-5)


def test_off_track_and_spin_end_the_episode(env, params, fns):
    state = _state(env, d=5.0, mu=0.2)  # near the left edge, heading out at 20 m/s
    crashed = False
    for i in range(5):
        _, state, _, done, info = fns["step"](jax.random.PRNGKey(i), state, jnp.ones(1), params)
        crashed = bool(info["crashed"])
        if crashed:
            break
    assert crashed and bool(done) and not bool(info["truncated"])
    assert abs(float(state.d)) > env.table.half_width[0]
    spun = _state(env, mu=2.0)
    _, _, _, done, info = fns["step"](jax.random.PRNGKey(9), spun, jnp.zeros(1), params)
    assert bool(done) and bool(info["crashed"])
    last = _state(env, t=params.max_steps - 1)
    _, _, _, done, info = fns["step"](jax.random.PRNGKey(10), last, jnp.zeros(1), params)
    assert bool(done) and bool(info["truncated"]) and not bool(info["crashed"])


# -------------------------------------------------------------------------------------- tracks
@pytest.mark.parametrize("name", list(tracks.TRACK_SPECS))
def test_tracks_close_and_do_not_cross(env, name):
    np.testing.assert_allclose(tracks.end_pose(name), 0.0, atol=1e-6)
    segs = tracks.close_segments(tracks.TRACK_SPECS[name])
    length = sum(length for length, _ in segs)
    s = np.arange(0.0, length, 2.0)
    x, y, _, _ = tracks.centreline(segs, s)
    far = np.abs(s[:, None] - s[None])
    far = np.minimum(far, length - far) > 60.0
    gap = np.hypot(x[:, None] - x[None], y[:, None] - y[None])[far].min()
    assert gap > 2 * tracks.HALF_WIDTH + 5.0, f"{name}: parts of the track only {gap:.1f} m apart"
    i = env.table.names.index(name)
    start = [float(v) for v in env.centreline(jnp.int32(i), jnp.float32(0.0))]
    end = [float(v) for v in env.centreline(jnp.int32(i), jnp.float32(length) - 1e-3)]
    np.testing.assert_allclose(end[:2], start[:2], atol=1e-2)
    np.testing.assert_allclose(end[2] - 2 * np.pi, start[2], atol=1e-3)


# --------------------------------------------------------------------------- driving behaviour
def test_reference_controller_drives_every_track(env, drives):
    for track, (states, done, info) in drives.items():
        name = env.table.names[track]
        assert not np.any(info["crashed"]), f"{name}: the reference driver crashed"
        assert np.all(info["truncated"][:, -1]) and not np.any(done[:, :-1])
        assert np.all(np.abs(states.d) < 0.6 * env.table.half_width[track])
        assert np.all(info["progress"][:, -1] > 800.0)  # over 400 steps of 0.1 s at >= 20 m/s


def _curvature_window(env, track, s, ahead):
    """Curvature at ``s + ahead`` for offsets ``ahead`` [K]: returns [B, K]."""
    length = env.table.length[track]
    points = np.mod(s[:, None] + ahead[None], length).astype(np.float32)
    curv = jax.vmap(jax.vmap(lambda q: env.curvature(jnp.int32(track), q)))
    return np.asarray(curv(jnp.asarray(points)))


def test_one_wrong_step_on_a_straight_is_caught(env, params, drives, after_wrong_step):
    """On a straight there is no lateral demand: one step of full lock either way is caught by the
    reference driver.  (How often such a step is fatal mid-corner is measured, not asserted: it is
    an outcome of the tyre physics, not a design target.)"""
    n_straight = 16
    for track, (states, _, _) in drives.items():
        states = jax.tree.map(lambda x: x[0], states)  # one episode per track
        s = np.asarray(states.s)
        straight = np.all(_curvature_window(env, track, s, np.arange(-20.0, 100.0, 2.0)) == 0, 1)
        assert straight.sum() >= 10
        idx_s = np.nonzero(straight)[0][np.linspace(0, straight.sum() - 1, n_straight).astype(int)]
        idx = np.concatenate([idx_s, idx_s])
        steer = np.concatenate([np.ones(n_straight), -np.ones(n_straight)])
        picked = jax.tree.map(lambda x: x[idx], states)  # noqa: B023
        crashed = np.asarray(after_wrong_step(picked, jnp.asarray(steer, jnp.float32), params))
        assert not crashed.any(), f"{env.table.names[track]}: one wrong step crashed on a straight"


def test_wheels_turn_at_most_at_the_max_steer_speed(params):
    """simuv2's steering rate limit: from straight ahead, a full-lock command turns the wheels by
    ``max_steer_speed * robot_dt`` per robot call until they reach the lock."""
    one_call = DrivingEnv(frame_skip=1)
    step = jax.jit(one_call.step)
    state = _state(one_call, vx=30.0)
    wheel = []
    for _ in range(4):
        state = step(jax.random.PRNGKey(0), state, jnp.ones(1), params)[1]
        wheel.append(float(state.wheel))
    per_call = params.max_steer_speed * params.robot_dt
    np.testing.assert_allclose(wheel, np.minimum(per_call * np.arange(1, 5), params.steer_lock), atol=1e-5)
    # and back: the next zero command unwinds at the same rate
    state = step(jax.random.PRNGKey(0), state, jnp.zeros(1), params)[1]
    np.testing.assert_allclose(float(state.wheel), params.steer_lock - per_call, atol=1e-5)


def test_one_step_is_frame_skip_robot_calls(env, params):
    """The default env step (frame_skip 5) equals five gym_torcs-style steps with the same command."""
    fine = DrivingEnv(frame_skip=1)
    state = _state(env, s=400.0, vx=25.0)  # in the oval's first corner
    action = jnp.full((1,), -0.6, jnp.float32)
    coarse = jax.jit(env.step)(jax.random.PRNGKey(0), state, action, params)[1]
    step = jax.jit(fine.step)
    for _ in range(5):
        state = step(jax.random.PRNGKey(0), state, action, params)[1]
    chex.assert_trees_all_close(coarse.replace(t=state.t), state, atol=1e-4)
    assert int(coarse.t) == 1 and int(state.t) == 5


def test_tyre_curve_is_torcs_simuv2(params):
    """Peak at the slip where the inner term hits tan(pi / 2C); far past it 80 % of the peak
    ("dynamic friction"); the inverse curve inverts it below the peak."""
    from cpjax.envs.driving import _inverse_tyre_curve, _peak_slip, _tyre_curve

    b = jnp.float32(params.pacejka_bf)
    peak = float(_peak_slip(b, params))
    grid = np.linspace(0.0, 1.5, 3001, dtype=np.float32)
    curve = np.asarray(_tyre_curve(b, jnp.asarray(grid), params))
    assert abs(grid[np.argmax(curve)] - peak) < 1e-3 and abs(curve.max() - 1.0) < 1e-5
    assert 0.75 < float(_tyre_curve(b, jnp.float32(20.0), params)) < 0.85
    u = jnp.asarray([-0.9, -0.3, 0.0, 0.5, 0.95], jnp.float32)
    np.testing.assert_allclose(_tyre_curve(b, _inverse_tyre_curve(b, u, params), params), u, atol=1e-4)


def test_slide_memory_is_off_by_default_and_works_as_an_ablation(params):
    """Default grip never drops (no designed-in memory); with ``slide_grip`` < 1 a slide costs grip."""
    one_call = DrivingEnv(frame_skip=1)
    step = jax.jit(one_call.step)
    state = _state(one_call, vx=30.0, vy=-6.0, r=1.0)  # sliding hard: slip angles far past the peak
    default = step(jax.random.PRNGKey(0), state, jnp.ones(1), params)[1]
    ablated = step(jax.random.PRNGKey(0), state, jnp.ones(1), params.replace(slide_grip=0.5))[1]
    assert float(default.grip_f) == 1.0 and float(default.grip_r) == 1.0
    assert float(ablated.grip_f) == 0.5


def test_no_nan_over_long_random_rollouts(env, params):
    def rollout(key):
        key_reset, key_steps = jax.random.split(key)
        obs, state = env.reset(key_reset, params)

        def body(state, key):
            key_action, key_step = jax.random.split(key)
            action = env.action_space.sample(key_action)
            obs, state, reward, done, _ = env.step(key_step, state, action, params)
            return state, (jnp.all(jnp.isfinite(obs)) & jnp.isfinite(reward), done)

        return jax.lax.scan(body, state, jax.random.split(key_steps, 1500))

    state, (finite, done) = jax.jit(jax.vmap(rollout))(jax.random.split(jax.random.PRNGKey(3), 16))
    assert np.all(finite) and np.all(done[:, -1])
    chex.assert_tree_all_finite(state)


def test_discrete_variant_maps_indices_to_steering(env, params):
    discrete = DrivingEnv(discrete_actions=7)
    levels = np.linspace(-1.0, 1.0, 7)
    steering = [float(discrete.steering(jnp.int32(i))) for i in range(7)]
    np.testing.assert_allclose(steering, levels, atol=1e-7)
    step_c, step_d = jax.jit(env.step), jax.jit(discrete.step)
    state = _state(env, s=400.0, vx=25.0)  # in the oval's first corner
    for i in (0, 2, 6):
        out_c = step_c(jax.random.PRNGKey(0), state, jnp.full((1,), levels[i], jnp.float32), params)
        out_d = step_d(jax.random.PRNGKey(0), state, jnp.int32(i), params)
        chex.assert_trees_all_close(out_c[:4], out_d[:4], atol=1e-6)


def test_no_retrace_across_a_parameter_sweep(env, params):
    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(state, p):
        return env.step(jax.random.PRNGKey(0), state, jnp.zeros(1), p)

    state = _state(env)
    for speed, track in ((30.0, 0), (36.0, 1), (40.0, 2)):
        swept = params.replace(target_speed=speed, track_id=track)
        step(state.replace(track=jnp.int32(track)), swept)


# ------------------------------------------------------------------------------ settled starts
def test_settled_start_begins_on_a_straight_and_opens_on_a_driven_car(env, params):
    keys = lambda: jax.random.split(jax.random.key(7), 16)  # noqa: E731  (fresh arrays: the same keys, not reused)
    track = jnp.zeros((), jnp.int32)  # the oval: two 300 m straights
    s = np.asarray(jax.jit(jax.vmap(lambda u: env.straight_position(track, u)))(jnp.linspace(0.0, 0.999, 64)))
    kappa = np.asarray(jax.vmap(lambda x: env.curvature(track, x))(jnp.asarray(s)))
    assert np.all(kappa == 0.0) and np.mean(s < 300.0) == pytest.approx(0.5, abs=0.05)  # both straights, nothing else

    settled = params.replace(warmup_steps=60, track_id=0)  # 6 s from rest
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    _, fresh = reset(keys(), params.replace(track_id=0))
    _, warm = reset(keys(), settled)
    assert np.all(np.asarray(warm.t) == 0) and np.all(np.asarray(warm.progress) == 0.0)
    assert np.all(np.asarray(warm.vx) > 15.0) and np.all(np.abs(np.asarray(warm.d)) < 2.0)
    assert np.all(np.asarray(fresh.wheel) == 0.0) and np.any(np.asarray(warm.wheel) != 0.0)

    def wheel_change(st, p):  # how far the wheels move in the first step under the same driver
        _, nxt, _, _, _ = env.step(jax.random.key(0), st, reference_controller(env, st, p), p)
        return jnp.abs(nxt.wheel - st.wheel)

    jump = jax.jit(jax.vmap(wheel_change, in_axes=(0, None)))
    assert float(jnp.mean(jump(warm, settled))) < 0.5 * float(jnp.mean(jump(fresh, params)))
    _, again = reset(keys(), settled)
    assert np.array_equal(np.asarray(again.s), np.asarray(warm.s))  # same key, same start
