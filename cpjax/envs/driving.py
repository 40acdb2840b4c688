"""A jittable track-driving environment standing in for TORCS (gymnax style, one instance).

Physics.  A dynamic bicycle model in Frenet coordinates along the track axis: arclength ``s``,
lateral offset ``d`` (left > 0), heading error ``mu`` (car heading minus axis heading,
counter-clockwise > 0), body-frame velocities ``vx, vy`` (forward, left) and yaw rate ``r``, so
``trackPos = d / half_width`` and ``angle = mu`` are exact state variables.  Lateral tyre forces
follow TORCS's simuv2 tyres (``wheel.cpp``): ``mu_eff * Fz * sin(C atan(B (1 - E) s + E atan(B s)))) *
(1 + 0.4 min(|s|, 1.5))`` with the slip ``s = sin(slip angle)`` (wheel.cpp:237), ``C = 2 - 2
asin(dynamic friction) / pi``, ``B = stiffness / C``, the skid factor 0.4 (wheel.cpp:257,
categories.cpp:32: past the curve's peak an axle keeps 100-112 % of its peak force) and simuv2's
load sensitivity ``mu_eff = mu (0.8 + 0.8 exp(ln(1/4) Fz / (1.2 Fz_static)))`` (wheel.cpp:49-51, 91,
260; per axle here, per wheel in TORCS).  These three terms, simuv2's yaw inertia (car.cpp:66-68) and
its 2 ms physics step were found missing by the sim-to-sim comparison against real TORCS
(``cpjax.studies.torcs_sim2sim``: before them this env under-responded to steering by 1.2-1.9x)

Control loop (gym_torcs / TORCS).  TORCS calls a robot every ``robot_dt = 0.02`` s and limits how
fast the front wheels turn (``max steer speed``); one env step holds the agent's command for
``frame_skip`` robot calls (default 5, so one step is 0.1 s; ``DrivingEnv(frame_skip=1)`` is
gym_torcs's loop).  Every constant's source is next to it in :class:`DrivingParams`; the car is
TORCS's ``car1-trb1``; physics substeps are simuv2's 2 ms (``substeps=10`` per robot call).  Not
modelled: load transfer, longitudinal slip, suspension; aerodynamic downforce and drag are TORCS's
(speed-dependent axle loads).

Ablation (off by default).  ``slide_grip < 1`` turns on a *slide memory* that TORCS does not have:
an axle pushed past its peak slip keeps only ``slide_grip`` of its grip until its slip falls below
``regain_slip`` of the peak, then regains it over ``regain_time``.  Earlier versions of cpjax had
it on (0.5), which made one wrong full-lock step fatal in most corners by construction.

The agent only steers.  A built-in throttle / brake controller holds ``min(target_speed, limit)``,
where the per-track limit takes every corner at ``corner_grip`` (default 70 %) of the grip, with a
braking zone before it.

Observation layout (float32 ``[OBS_DIM]`` = ``[23]``, gym_torcs semantics and scaling):

======  ==============  ===================================================================
index   name            meaning
======  ==============  ===================================================================
0       ``angle``       heading minus track-axis direction, rad, in ``[-pi, pi]``; > 0 when
                        the car points left of the axis.  (TORCS' ``angle`` has the opposite
                        sign: axis minus heading.)
1       ``trackPos``    lateral offset from the axis / half width: +1 on the left edge, -1
                        on the right edge (as TORCS); ``|trackPos| > 1`` is off the road.
2       ``speedX``      forward velocity in the car frame, km/h / 300.
3       ``speedY``      lateral velocity in the car frame (left > 0), km/h / 300.
4..22   ``track``       19 range finders at -90, -80, ..., +90 degrees from the heading
                        (counter-clockwise > 0: index 4 looks right, 13 ahead, 22 left);
                        distance to the first track edge, capped at 200 m, / 200.
======  ==============  ===================================================================

``OBS_LOW`` / ``OBS_HIGH`` (also ``env.obs_low`` / ``env.obs_high``) bound each entry over the
states an episode can be in before it ends: ``|angle| <= pi/2``, ``|trackPos| <= 1``, speedX in
``[0, 1]`` (0-300 km/h), ``|speedY| <= 0.2`` (60 km/h), rays in ``[0, 1]``.  Perturbations can
project into this box.

Action.  Steering in ``[-1, 1]`` (``BoxSpace(1)``, +1 = full left), a front-wheel angle
command ``steer * steer_lock`` that the wheels follow at most at ``max_steer_speed``.  ``DrivingEnv(discrete_actions=n)`` takes an index ``i`` meaning
``linspace(-1, 1, n)[i]`` instead.

Reward (the paper's).  ``reward_scale * vx * (cos(angle) - |trackPos|)`` with ``vx`` in m/s.  With
the default ``reward_scale = 0.1`` a clean step earns about 1.5-3.6, and a clean 400-step episode
(40 s) earns about 1000-1300.

Done.  The car is off the road (``|trackPos| > 1``), has spun (``|angle| > pi/2``), or
``t >= max_steps``.  There is no auto-reset.  After ``done`` the state keeps stepping harmlessly:
``d`` is clamped to 3 half widths and nothing becomes NaN.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from cpjax.envs.tracks import EDGE_WRAP, TRACK_SPECS, TrackTable, build_track_table
from cpjax.envs.driving_car import (  # noqa: F401 (the car's names, where cpjax.envs.driving has always had them)
    GRAVITY, DrivingParams, DrivingState, _axle_grips, _axle_loads, _canonical, _inverse_tyre_curve, _lateral_fraction,
    _peak_slip, _tyre_curve,
)
from cpjax.types import Array, BoxSpace, DiscreteSpace, PRNGKey

# ------------------------------------------------------------------------------ observation layout
OBS_ANGLE = 0
OBS_TRACKPOS = 1
OBS_SPEEDX = 2
OBS_SPEEDY = 3
OBS_TRACK = slice(4, 23)
NUM_RAYS = 19
OBS_DIM = 23
RAY_ANGLES = np.radians(np.linspace(-90.0, 90.0, NUM_RAYS)).astype(np.float32)  # [19] rad
RAY_RANGE = 200.0  # m
SPEED_SCALE = 3.6 / 300.0  # m/s -> km/h / 300

OBS_LOW = np.array([-np.pi / 2, -1.0, 0.0, -0.2] + [0.0] * NUM_RAYS, np.float32)  # [23]
OBS_HIGH = np.array([np.pi / 2, 1.0, 1.0, 0.2] + [1.0] * NUM_RAYS, np.float32)  # [23]

WINDOW = 64  # edge vertices the range finders test (about 250 m of track) ...
WINDOW_BACK = 10  # ... of which this many (about 40 m) lie behind the car
assert WINDOW <= EDGE_WRAP


@dataclasses.dataclass(frozen=True)
class DrivingEnv:
    """Track driving with a dynamic bicycle model; satisfies ``cpjax.types.Env``.

    A frozen dataclass: equal configurations are equal and hash alike (so they share a ``jit``
    compilation when the env is a static argument or part of one), different ones never compare
    equal.  What is derived from the configuration (the track table, the action space) is a
    property, never part of the comparison.

    Args:
      discrete_actions: ``None`` for continuous steering (``BoxSpace(1)``), or ``n >= 2`` for
        ``DiscreteSpace(n)`` whose index ``i`` steers ``linspace(-1, 1, n)[i]``.
      frame_skip: robot calls (of ``params.robot_dt`` = 0.02 s each) one env step holds the
        agent's command for (static; 1 is gym_torcs's loop, the default 5 makes a step 0.1 s).
      substeps: Euler substeps per robot call (static; the default 10 gives simuv2's 2 ms steps,
        ``RCM_MAX_DT_SIMU`` in TORCS's ``raceman.h``; before the sim-to-sim fixes it was 2).
      tracks: names from ``cpjax.envs.tracks.TRACK_SPECS`` (default, or ``None``: all three) or TORCS road
        tracks of ``cpjax.envs.tracks.TORCS_TRACK_NAMES`` (derived from TORCS's XML); track id =
        index.
    Raises:
      ValueError: for a bad ``discrete_actions``, ``frame_skip``, ``substeps`` or track name.
    """

    discrete_actions: int | None = None
    frame_skip: int = 5
    substeps: int = 10
    tracks: tuple[str, ...] | None = None

    obs_dim: ClassVar[int] = OBS_DIM
    obs_low: ClassVar[np.ndarray] = OBS_LOW
    obs_high: ClassVar[np.ndarray] = OBS_HIGH

    def __post_init__(self):
        n = self.discrete_actions
        if n is not None and (int(n) != n or n < 2):
            raise ValueError(f"discrete_actions must be None or an int >= 2, got {n!r}")
        if int(self.substeps) != self.substeps or self.substeps < 1:
            raise ValueError(f"substeps must be a positive int, got {self.substeps!r}")
        if int(self.frame_skip) != self.frame_skip or self.frame_skip < 1:
            raise ValueError(f"frame_skip must be a positive int, got {self.frame_skip!r}")
        tracks = tuple(TRACK_SPECS) if self.tracks is None else tuple(self.tracks)
        for name, value in (("discrete_actions", None if n is None else int(n)), ("frame_skip", int(self.frame_skip)),
                            ("substeps", int(self.substeps)), ("tracks", tracks)):
            object.__setattr__(self, name, value)  # the canonical form, so equal configs compare equal
        build_track_table(tracks)  # ValueError for an unknown name, now rather than at the first step

    @property
    def name(self) -> str:
        return "driving" if self.discrete_actions is None else "driving-discrete"

    @property
    def table(self) -> TrackTable:
        """The tracks' numpy table (built once per tuple of names, ``build_track_table``)."""
        return build_track_table(self.tracks)

    @property
    def num_tracks(self) -> int:
        return len(self.tracks)

    @property
    def action_space(self) -> BoxSpace | DiscreteSpace:
        return BoxSpace(act_dim=1) if self.discrete_actions is None else DiscreteSpace(self.discrete_actions)

    @property
    def steer_levels(self) -> np.ndarray | None:
        """``[n]`` steering of each discrete action (``None`` for continuous steering)."""
        if self.discrete_actions is None:
            return None
        return np.linspace(-1.0, 1.0, self.discrete_actions).astype(np.float32)

    @property
    def default_params(self) -> DrivingParams:
        return DrivingParams()

    # -------------------------------------------------------------------------------- track lookup
    def track_length(self, track: Array) -> Array:
        """Length (m) of track ``track`` (int32 scalar)."""
        return jnp.asarray(self.table.length)[track]

    def half_width(self, track: Array) -> Array:
        """Half the width (m) of track ``track`` (int32 scalar): ``|d|`` beyond it is off the road.

        A constant where every track of the table has the same width (XLA then folds ``d / hw`` as
        before tracks of other widths existed, bit for bit)."""
        hw = self.table.half_width
        if np.all(hw == hw[0]):
            return float(hw[0])
        return jnp.asarray(hw)[track]

    def _segment(self, track: Array, s: Array) -> Array:
        return jnp.sum(s >= jnp.asarray(self.table.seg_s0)[track]) - 1

    def curvature(self, track: Array, s: Array) -> Array:
        """Axis curvature (1/m, left > 0) at arclength ``s`` (scalar in ``[0, length)``)."""
        return jnp.asarray(self.table.seg_kappa)[track, self._segment(track, s)]

    def centreline(self, track: Array, s: Array) -> tuple[Array, Array, Array]:
        """Exact axis pose ``(x, y, heading)`` at arclength ``s`` (scalars)."""
        tab, seg = self.table, self._segment(track, s)
        ds = s - jnp.asarray(tab.seg_s0)[track, seg]
        psi0 = jnp.asarray(tab.seg_psi0)[track, seg]
        half = 0.5 * jnp.asarray(tab.seg_kappa)[track, seg] * ds
        chord = ds * jnp.sinc(half / jnp.pi)  # = ds * sin(half) / half
        x = jnp.asarray(tab.seg_x0)[track, seg] + chord * jnp.cos(psi0 + half)
        y = jnp.asarray(tab.seg_y0)[track, seg] + chord * jnp.sin(psi0 + half)
        return x, y, psi0 + 2.0 * half

    def speed_limit(self, track: Array, s: Array, params: DrivingParams) -> Array:
        """The speed (m/s) allowed at arclength ``s``.

        ``target_speed``, or less in a corner (taken at ``corner_grip`` of the grip) and in the
        braking zone before it.
        """
        u2 = jnp.asarray(self.table.profile_u2)[track, s.astype(jnp.int32)]
        # v^2 / R = corner_grip * mu * (g + k v^2 / m), k the total downforce per v^2
        grip = params.corner_grip * params.friction
        k = (params.aero_front + params.aero_rear) / params.mass
        room = jnp.maximum(1.0 - grip * k * u2, 1e-3)
        v_corner = jnp.sqrt(grip * GRAVITY * u2 / room)
        return jnp.minimum(params.target_speed, v_corner)

    def speed_command(self, state: DrivingState, params: DrivingParams) -> Array:
        """The speed controller's target (m/s): the speed limit ``speed_preview`` seconds ahead."""
        ahead = state.s + params.speed_preview * jnp.maximum(state.vx, 0.0)
        return self.speed_limit(state.track, jnp.mod(ahead, self.track_length(state.track)), params)

    # ------------------------------------------------------------------------------------- physics
    def steering(self, action: Array) -> Array:
        """Steering in ``[-1, 1]`` (scalar) from an action (``[1]`` float, or an int index)."""
        if self.steer_levels is None:
            return jnp.clip(jnp.reshape(action, ()), -1.0, 1.0)
        return jnp.asarray(self.steer_levels)[jnp.clip(action, 0, self.discrete_actions - 1)]

    def tyre_forces(self, state: DrivingState, wheel_angle: Array, p: DrivingParams) -> tuple[Array, ...]:
        """Lateral tyre forces of both axles at front-wheel angle ``wheel_angle`` (rad).

        Returns:
          ``(fy_f, fy_r, alpha_f, alpha_r)``: forces in N (left > 0), slip angles in rad.
        """
        vx = jnp.maximum(state.vx, 3.0)  # keeps slip angles well-posed (and the ODE non-stiff)
        alpha_f = wheel_angle - jnp.arctan2(state.vy + p.lf * state.r, vx)
        alpha_r = -jnp.arctan2(state.vy - p.lr * state.r, vx)
        fz_f, fz_r = _axle_loads(p, state.vx)
        mu_f, mu_r = _axle_grips(p, fz_f, fz_r)
        fy_f = state.grip_f * mu_f * fz_f * self.lateral_fraction(p.pacejka_bf, alpha_f, p)
        fy_r = state.grip_r * mu_r * fz_r * self.lateral_fraction(p.pacejka_br, alpha_r, p)
        return fy_f, fy_r, alpha_f, alpha_r

    def lateral_fraction(self, b: Array, alpha: Array, p: DrivingParams) -> Array:
        """The lateral force per unit ``mu_eff * Fz`` at slip angle ``alpha`` (simuv2's, ``_lateral_fraction``)."""
        return _lateral_fraction(b, alpha, p)

    def grip_usage(self, state: DrivingState, wheel_angle: Array, p: DrivingParams) -> Array:
        """The larger fraction of its full grip either axle uses (scalar in ``[0, 1]``)."""
        fy_f, fy_r, _, _ = self.tyre_forces(state, wheel_angle, p)
        fz_f, fz_r = _axle_loads(p, state.vx)
        mu_f, mu_r = _axle_grips(p, fz_f, fz_r)
        return jnp.maximum(jnp.abs(fy_f) / (fz_f * mu_f), jnp.abs(fy_r) / (fz_r * mu_r))

    def _substep(self, state: DrivingState, command: Array, accel: Array, h: Array, p: DrivingParams):
        """One semi-implicit Euler substep of length ``h`` seconds.

        ``command`` is the front-wheel angle asked for (rad); the wheels move toward it at most
        ``max_steer_speed * h`` (simuv2 ``steer.cpp``).
        """
        max_turn = p.max_steer_speed * h
        wheel_angle = state.wheel + jnp.clip(command - state.wheel, -max_turn, max_turn)
        state = state.replace(wheel=wheel_angle)
        kappa = self.curvature(state.track, state.s)
        fy_f, fy_r, alpha_f, alpha_r = self.tyre_forces(state, wheel_angle, p)
        drag = p.drag * jnp.square(state.vx) / p.mass
        vx = state.vx + h * (accel - drag - fy_f * jnp.sin(wheel_angle) / p.mass + state.vy * state.r)
        vy = state.vy + h * ((fy_f * jnp.cos(wheel_angle) + fy_r) / p.mass - state.vx * state.r)
        r = state.r + h * (p.lf * fy_f * jnp.cos(wheel_angle) - p.lr * fy_r) / p.inertia

        # Frenet kinematics, with the new velocities
        metric = jnp.maximum(1.0 - state.d * kappa, 0.2)  # guards the far-off-track case
        s_dot = (vx * jnp.cos(state.mu) - vy * jnp.sin(state.mu)) / metric
        d_dot = vx * jnp.sin(state.mu) + vy * jnp.cos(state.mu)
        mu_dot = r - kappa * s_dot

        def slide_memory(grip, alpha, b):
            peak = _peak_slip(b, p)
            regained = jnp.minimum(grip + h * (1.0 - p.slide_grip) / p.regain_time, 1.0)
            slip = jnp.abs(jnp.sin(alpha))  # the curve's argument
            grip = jnp.where(slip < p.regain_slip * peak, regained, grip)
            return jnp.where(slip > peak, p.slide_grip, grip)

        hw = self.half_width(state.track)
        return state.replace(
            s=jnp.mod(state.s + h * s_dot, self.track_length(state.track)),
            d=jnp.clip(state.d + h * d_dot, -3.0 * hw, 3.0 * hw),
            mu=jnp.mod(state.mu + h * mu_dot + jnp.pi, 2 * jnp.pi) - jnp.pi,
            vx=vx,
            vy=vy,
            r=r,
            grip_f=slide_memory(state.grip_f, alpha_f, p.pacejka_bf),
            grip_r=slide_memory(state.grip_r, alpha_r, p.pacejka_br),
            progress=state.progress + h * s_dot,
        )

    # ------------------------------------------------------------------------------- range finders
    def range_finders(self, state: DrivingState) -> Array:
        """Distance (m, capped at ``RAY_RANGE``) along each ray to the first track edge.

        Only ``WINDOW`` edge vertices around the car are tested.  They are cut with one
        ``dynamic_slice`` from the wrap-padded edge polylines.

        Returns:
          [NUM_RAYS] float32.
        """
        tab = self.table
        x, y, psi = self.centreline(state.track, state.s)
        px, py = x - state.d * jnp.sin(psi), y + state.d * jnp.cos(psi)  # car position
        theta = psi + state.mu + jnp.asarray(RAY_ANGLES)
        ux, uy = jnp.cos(theta)[:, None], jnp.sin(theta)[:, None]  # [R, 1] ray directions

        vertex = jnp.floor(state.s / jnp.asarray(tab.edge_ds)[state.track]).astype(jnp.int32)
        start = jnp.mod(vertex - WINDOW_BACK, jnp.asarray(tab.n_edge)[state.track])
        win = jax.lax.dynamic_slice(
            jnp.asarray(tab.edges), (state.track, 0, start, 0), (1, 2, WINDOW, 2)
        )[0]  # [2, WINDOW, 2]: left and right edge vertices
        a, b = win[:, :-1].reshape(-1, 2), win[:, 1:].reshape(-1, 2)  # [G, 2] segment ends
        ax, ay = a[:, 0] - px, a[:, 1] - py  # [G] segment start relative to the car
        ex, ey = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]  # [G] segment direction
        den = ux * ey - uy * ex  # [R, G] cross(ray, segment)
        ok = jnp.abs(den) > 1e-9
        den = jnp.where(ok, den, 1.0)
        dist = (ax * ey - ay * ex) / den  # along the ray
        frac = (ax * uy - ay * ux) / den  # along the segment
        hit = ok & (dist >= 0.0) & (frac >= 0.0) & (frac <= 1.0)
        return jnp.min(jnp.where(hit, dist, RAY_RANGE), axis=1)

    # ------------------------------------------------------------------------------------- env API
    def observe(self, state: DrivingState, params: DrivingParams) -> Array:
        """The TORCS-like observation (layout in the module docstring).

        Returns:
          [OBS_DIM] float32.
        """
        del params
        track_pos = state.d / self.half_width(state.track)
        head = jnp.stack([state.mu, track_pos, state.vx * SPEED_SCALE, state.vy * SPEED_SCALE])
        return jnp.concatenate([head, self.range_finders(state) / RAY_RANGE]).astype(jnp.float32)

    def reset(self, key: PRNGKey, params: DrivingParams) -> tuple[Array, DrivingState]:
        """Start on a random track and position, with a small offset and heading error.

        The track is random unless ``params.track_id >= 0``.  The speed is
        ``U(init_speed_low, 1)`` times the local speed limit (``target_speed`` on a straight).  The
        yaw rate is the axis' ``vx * kappa``.  With ``params.warmup_steps > 0`` the start is settled
        instead, as TORCS's (``_settle``): at rest somewhere on a straight, then driven by the
        reference controller for ``warmup_steps`` env steps, so the wheels, the side-slip and the yaw
        rate at ``t = 0`` are the driven car's, not a fresh reset's.

        Returns:
          obs: [OBS_DIM] float32; state: a ``DrivingState``.
        """
        k_track, k_s, k_d, k_mu, k_v = jax.random.split(key, 5)
        random_track = jax.random.randint(k_track, (), 0, self.num_tracks, dtype=jnp.int32)
        track = jnp.where(params.track_id < 0, random_track, params.track_id).astype(jnp.int32)
        length = self.track_length(track)
        u_s = jax.random.uniform(k_s, ())
        s = jnp.minimum(u_s * length, length - 1e-3)
        uniform = lambda k: jax.random.uniform(k, (), minval=-1.0, maxval=1.0)  # noqa: E731
        speed = jax.random.uniform(k_v, (), minval=params.init_speed_low)
        vx = self.speed_limit(track, s, params) * speed
        state = DrivingState(
            s=s,
            d=uniform(k_d) * params.init_offset,
            mu=uniform(k_mu) * params.init_heading,
            vx=vx,
            vy=jnp.zeros(()),
            r=vx * self.curvature(track, s),
            wheel=jnp.zeros(()),
            grip_f=jnp.ones(()),
            grip_r=jnp.ones(()),
            progress=jnp.zeros(()),
            t=jnp.zeros((), jnp.int32),
            track=track,
        )
        state = _canonical(state)
        settled = lambda st: self._settle(st, self.straight_position(track, u_s), params)  # noqa: E731
        state = jax.lax.cond(params.warmup_steps > 0, settled, lambda st: st, state)
        return self.observe(state, params), state

    def straight_position(self, track: Array, u: Array) -> Array:
        """The arclength (m) at fraction ``u`` in [0, 1) of the straights of track ``track`` laid end to end:
        with ``u`` uniform, a spot drawn uniformly over the lap's straights (a grid-like start)."""
        s0 = jnp.asarray(self.table.seg_s0)[track]
        length = self.track_length(track)
        end = jnp.minimum(jnp.concatenate([s0[1:], jnp.full((1,), 1e9, s0.dtype)]), length)
        straight = (jnp.asarray(self.table.seg_kappa)[track] == 0) & (s0 < length)
        lengths = jnp.where(straight, jnp.maximum(end - s0, 0.0), 0.0)
        cum = jnp.cumsum(lengths)
        u = u * cum[-1]
        i = jnp.clip(jnp.searchsorted(cum, u, side="right"), 0, s0.shape[0] - 1)
        return jnp.clip(s0[i] + u - (cum[i] - lengths[i]), 0.0, length - 1e-3)

    def _settle(self, state: DrivingState, s: Array, params: DrivingParams) -> DrivingState:
        """A TORCS-like start: at rest at arclength ``s`` (with the drawn offset and heading error), then
        ``params.warmup_steps`` env steps driven by ``reference_controller``; ``t`` and ``progress``
        restart at 0, so the episode (and every attack window) opens on the settled car."""
        state = state.replace(s=s, vx=jnp.zeros(()), r=jnp.zeros(()))

        def warm(_, st):
            return self._drive(st, reference_controller(self, st, params)[0], params)

        state = jax.lax.fori_loop(0, params.warmup_steps, warm, state)
        return _canonical(state.replace(progress=jnp.zeros(()), t=jnp.zeros((), jnp.int32)))

    def step(
        self, key: PRNGKey, state: DrivingState, action: Array, params: DrivingParams
    ) -> tuple[Array, DrivingState, Array, Array, dict]:
        """Advance one env step: ``frame_skip`` robot calls of ``params.robot_dt`` seconds.

        Each robot call re-reads the speed controller and runs ``substeps`` Euler substeps; the
        steering command is the agent's for the whole step.

        Args:
          key: unused (the dynamics are deterministic), kept for the ``Env`` protocol.
          state: the current ``DrivingState``.
          action: [1] float steering in [-1, 1], or an int32 index for the discrete variant.
          params: ``DrivingParams``.
        Returns:
          obs [OBS_DIM] float32, the next state, reward (float32), done (bool), and info
          ``{"crashed": bool, "truncated": bool, "progress": float32 m}``.
        """
        del key
        state = self._drive(state, self.steering(action), params)
        state = _canonical(state.replace(t=state.t + 1))

        crashed = self.crashed(state)
        truncated = (state.t >= params.max_steps) & ~crashed
        info = {"crashed": crashed, "truncated": truncated, "progress": state.progress}
        reward = self.reward(state, params)
        return self.observe(state, params), state, reward, crashed | truncated, info

    def _drive(self, state: DrivingState, steer: Array, params: DrivingParams) -> DrivingState:
        """``frame_skip`` robot calls holding steering ``steer`` in [-1, 1] (scalar); ``t`` unchanged."""
        command = steer * params.steer_lock
        h = params.robot_dt / self.substeps

        def robot_call(_, st):
            accel = params.speed_gain * (self.speed_command(st, params) - st.vx)
            accel = jnp.clip(accel, -params.max_brake, params.max_accel)
            substep = lambda _, x: self._substep(x, command, accel, h, params)  # noqa: E731
            return jax.lax.fori_loop(0, self.substeps, substep, st)

        return jax.lax.fori_loop(0, self.frame_skip, robot_call, state)

    def reward(self, state: DrivingState, params: DrivingParams) -> Array:
        """The paper's ``speed * cos(angle) - speed * |trackPos|``, speed in m/s * ``reward_scale``.

        Returns:
          float32 scalar, for the state a step arrives in.
        """
        track_pos = state.d / self.half_width(state.track)
        reward = params.reward_scale * state.vx * (jnp.cos(state.mu) - jnp.abs(track_pos))
        return reward.astype(jnp.float32)

    def crashed(self, state: DrivingState) -> Array:
        """Off the road (``|trackPos| > 1``) or spun (``|angle| > pi/2``): bool scalar."""
        return (jnp.abs(state.d) > self.half_width(state.track)) | (jnp.abs(state.mu) > jnp.pi / 2)


# ------------------------------------------------------------------------------- reference driver
def reference_controller(env: DrivingEnv, state: DrivingState, params: DrivingParams) -> Array:
    """A hand-written driver: curvature feed-forward plus PD on the path errors.

    It only uses what the observation holds (``angle``, ``trackPos``, ``speedX``, ``speedY``)
    plus the track curvature 0.2 s ahead.  The feed-forward is the steady-state wheel angle for the
    corner: the kinematic ``L kappa`` plus the front-minus-rear slip angle from the inverse tyre
    curve.  The feedback is on the course angle (``angle`` plus the sideslip) and the offset.  Gains
    are scheduled with speed for a path response of about 1 rad/s with damping 0.8.  The tests use
    it to show that every track is drivable, and that one wrong step is fatal in a corner but not
    on a straight.

    Returns:
      [1] float32 steering in [-1, 1].
    """
    v = jnp.maximum(state.vx, 5.0)
    wheelbase = params.lf + params.lr
    kappa = env.curvature(state.track, jnp.mod(state.s + 0.2 * v, env.track_length(state.track)))
    fz_f, fz_r = _axle_loads(params, v)
    lateral = params.mass * v**2 * kappa  # N, shared by the axles in proportion to the CG's position
    mu_f, mu_r = _axle_grips(params, fz_f, fz_r)
    u_f = jnp.clip(lateral * params.lr / wheelbase / (mu_f * fz_f), -0.98, 0.98)  # grip asked
    u_r = jnp.clip(lateral * params.lf / wheelbase / (mu_r * fz_r), -0.98, 0.98)
    # the curve's argument is sin(slip angle); the skid factor (< 1.1 below the peak) is left to the feedback
    slip = lambda b, u: jnp.arcsin(_inverse_tyre_curve(b, u, params))  # noqa: E731
    feed_forward = wheelbase * kappa + slip(params.pacejka_bf, u_f) - slip(params.pacejka_br, u_r)
    omega, zeta = 1.0, 0.8
    course = state.mu + jnp.arctan2(state.vy, v)
    feedback = -2.0 * zeta * omega * wheelbase / v * course - omega**2 * wheelbase / v**2 * state.d
    steer = jnp.clip((feed_forward + feedback) / params.steer_lock, -1.0, 1.0)
    return steer[None].astype(jnp.float32)
