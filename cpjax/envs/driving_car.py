"""The driving env's car (:mod:`cpjax.envs.driving`): its parameters (every constant's source beside
it), its state in Frenet coordinates, and simuv2's tyre model (the lateral force curve, its inverse
and peak, the axle loads and grips).
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from cpjax.types import Array

GRAVITY = 9.81


@flax.struct.dataclass
class DrivingParams:
    """Traced parameters: each can be swept without recompiling.

    Speeds in m/s, lengths in m, angles in rad, times in s.
    """

    track_id: int = -1  # track to reset on; < 0 picks one uniformly at random
    max_steps: int = 400  # episode length in env steps (the paper's episodes are 400 steps)
    robot_dt: float = 0.02  # s between robot calls (TORCS RCM_MAX_DT_ROBOTS; gym_torcs's step)
    target_speed: float = 36.0  # speed on straights (130 km/h)
    corner_grip: float = 0.7  # fraction of the lateral grip the speed limit uses in corners
    steer_lock: float = 0.3665  # front-wheel angle at |steer| = 1: car1-trb1 "steer lock" 21 deg
    max_steer_speed: float = 6.2832  # rad/s the wheels turn at most: car1-trb1 "max steer speed" 360 deg/s
    reward_scale: float = 0.1  # reward = reward_scale * vx[m/s] * (cos(angle) - |trackPos|)
    # car: TORCS car1-trb1.xml (and simuv2 where it derives a value)
    mass: float = 1150.0  # kg, "mass"
    inertia: float = 1113.0  # yaw inertia, kg m^2: simuv2 car.cpp:66-68, m (W^2 + k^2 L^2) / 12 with the
    #   "mass repartition coefficient" k = 0.62, length 4.52 m, width 1.94 m (before the sim-to-sim fixes this
    #   env used m k (L^2 + W^2) / 12 = 1437; the sim-to-sim comparison found it)
    lf: float = 1.27  # CG to front axle: axles at +1.22 / -1.42 m, "front-rear weight repartition"
    lr: float = 1.37  # 0.52 puts the CG 1.27 m behind the front axle
    friction: float = 1.6  # tyre "mu"
    pacejka_bf: float = 14.19  # B = "stiffness" 20 / C (simuv2 wheel.cpp)
    pacejka_br: float = 14.19  # rear tyres are the same
    pacejka_c: float = 1.4097  # C = 2 - 2 asin("dynamic friction" 0.8) / pi
    pacejka_e: float = 0.7  # E, simuv2's default "elasticity factor"
    skid_factor: float = 0.4  # force x (1 + skid_factor min(|s|, 1.5)): simuv2 wheel.cpp:257, categories.cpp:32
    #   simSkidFactor = {0.40, 0.35, 0.3, 0, 0}[skillLevel]; 1.3.7 never assigns skillLevel, so 0.40
    load_min: float = 0.8  # load sensitivity mu (lfMin + (lfMax - lfMin) exp(lfK Fz / opLoad)), simuv2
    load_max: float = 1.6  #   wheel.cpp:49-51 defaults lfMin 0.8, lfMax 1.6, opLoad 1.2 x the static load,
    op_load: float = 1.2  #   lfK = ln((1 - lfMin) / (lfMax - lfMin)) (wheel.cpp:91); 1, 1 turns it off
    # aerodynamics (simuv2 aero.cpp / wing.cpp, car1-trb1 "Aerodynamics", "Front Wing", "Rear Wing"):
    # body "front / rear Clift" 0.69 / 0.70 N/(m/s)^2 at the axles, plus wing downforce
    # 4 * 1.23 * 0.645 * area * sin(angle) v^2 (front 0.25 m^2 at 6 deg, x = 2.20 m; rear 0.7 m^2 at
    # 14 deg, x = -2.01 m) shared between the axles (x = 1.22 / -1.42 m) by its lever
    aero_front: float = 0.684  # downforce on the front axle per (m/s)^2, N
    aero_rear: float = 1.326  # downforce on the rear axle per (m/s)^2, N
    drag: float = 0.433  # simuv2 SCx2 = 0.645 * Cx 0.35 * front area 1.92 m^2: drag = drag * vx^2, N
    # ablation, off by default (TORCS has no such memory): see the module docstring
    slide_grip: float = 1.0  # grip fraction left to an axle that slid past its peak slip
    regain_slip: float = 0.3  # ... until its slip is below this fraction of the peak slip
    regain_time: float = 0.5  # then it regains full grip over this time
    # speed controller
    speed_gain: float = 3.0  # throttle / brake P gain, 1/s
    max_accel: float = 4.0  # m/s^2
    max_brake: float = 8.0  # m/s^2
    speed_preview: float = 0.5  # s of look-ahead when reading the speed limit
    # reset distribution
    init_offset: float = 1.0  # |d| <= init_offset
    init_heading: float = 0.05  # |mu| <= init_heading
    init_speed_low: float = 0.9  # initial speed in [init_speed_low, 1] * the local speed limit
    # settled start (TORCS's): > 0 starts at rest on a straight (uniform over the lap's straights) and lets
    # reference_controller drive this many env steps before t = 0; 0 (default): the reset above, at speed
    warmup_steps: int = 0


@flax.struct.dataclass
class DrivingState:
    """One car on one track; every field is a scalar array."""

    s: Array  # float32, arclength along the axis in [0, track length), m
    d: Array  # float32, lateral offset from the axis (left > 0), m
    mu: Array  # float32, heading minus axis heading, rad, in [-pi, pi]
    vx: Array  # float32, forward velocity (car frame), m/s
    vy: Array  # float32, lateral velocity (car frame, left > 0), m/s
    r: Array  # float32, yaw rate (counter-clockwise > 0), rad/s
    wheel: Array  # float32, front-wheel angle (rad, left > 0); follows the command rate-limited
    grip_f: Array  # float32, front slide memory in [slide_grip, 1] (1 = full grip; ablation)
    grip_r: Array  # float32, rear slide memory in [slide_grip, 1]
    progress: Array  # float32, distance driven along the axis since reset, m
    t: Array  # int32, steps since reset
    track: Array  # int32, track id


def _axle_loads(p: DrivingParams, vx: Array | float = 0.0) -> tuple[Array, Array]:
    """Normal loads (N) on the front and the rear axle at forward speed ``vx`` (m/s): static weight
    plus aerodynamic downforce ``aero_* * vx^2``."""
    weight = p.mass * GRAVITY
    v2 = jnp.square(vx)
    return (weight * p.lr / (p.lf + p.lr) + p.aero_front * v2,
            weight * p.lf / (p.lf + p.lr) + p.aero_rear * v2)


def _tyre_curve(b: Array, alpha: Array, p: DrivingParams) -> Array:
    """simuv2's lateral force fraction ``sin(C atan(B (1 - E) a + E atan(B a)))`` in [-1, 1]."""
    inner = b * (1.0 - p.pacejka_e) * alpha + p.pacejka_e * jnp.arctan(b * alpha)
    return jnp.sin(p.pacejka_c * jnp.arctan(inner))


def _lateral_fraction(b: Array, alpha: Array, p: DrivingParams) -> Array:
    """simuv2's lateral force per unit ``mu_eff * Fz`` at slip angle ``alpha`` (rad): the curve of
    ``s = sin(alpha)`` times the skid factor ``1 + skid_factor * min(|s|, 1.5)`` (wheel.cpp:237-257)."""
    slip = jnp.sin(alpha)
    return _tyre_curve(b, slip, p) * (1.0 + p.skid_factor * jnp.minimum(jnp.abs(slip), 1.5))


def _axle_grips(p: DrivingParams, fz_f: Array, fz_r: Array) -> tuple[Array, Array]:
    """simuv2's load-sensitive friction coefficients of the front and rear axle under loads
    ``fz_f, fz_r`` (N), each against its static load (``load_min = load_max = 1``: ``friction``)."""
    span = p.load_max - p.load_min
    lf_k = jnp.log(jnp.maximum(1.0 - p.load_min, 1e-12) / jnp.maximum(span, 1e-12))
    fz0_f, fz0_r = _axle_loads(p, 0.0)
    mu = lambda fz, fz0: p.friction * (p.load_min + span * jnp.exp(lf_k * fz / (p.op_load * fz0)))  # noqa: E731
    return mu(fz_f, fz0_f), mu(fz_r, fz0_r)


def _inverse_tyre_curve(b: Array, u: Array, p: DrivingParams, iters: int = 20) -> Array:
    """The argument below the peak (the slip ``sin(alpha)``) at which the tyre curve gives ``u`` in [-1, 1] (bisection)."""
    peak = _peak_slip(b, p)
    lo, hi = jnp.zeros_like(u), jnp.broadcast_to(peak, jnp.shape(u))

    def body(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        below = _tyre_curve(b, mid, p) < jnp.abs(u)
        return jnp.where(below, mid, lo), jnp.where(below, hi, mid)

    lo, hi = jax.lax.fori_loop(0, iters, body, (lo, hi))
    return jnp.sign(u) * 0.5 * (lo + hi)


def _peak_slip(b: Array, p: DrivingParams, iters: int = 30) -> Array:
    """The argument (the slip ``sin(alpha)``) at which the tyre curve peaks: its inner term reaches tan(pi / 2C)."""
    target = jnp.tan(jnp.pi / (2.0 * p.pacejka_c))
    inner = lambda a: b * (1.0 - p.pacejka_e) * a + p.pacejka_e * jnp.arctan(b * a)  # noqa: E731

    def body(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        below = inner(mid) < target
        return jnp.where(below, mid, lo), jnp.where(below, hi, mid)

    lo, hi = jax.lax.fori_loop(0, iters, body, (jnp.zeros_like(b), jnp.full_like(b, 1.5)))
    return 0.5 * (lo + hi)


def _canonical(state: DrivingState) -> DrivingState:
    """Strongly typed fields (float32; int32 for ``t`` and ``track``): every scan sees one type."""

    def cast(x):
        return jnp.asarray(x, jnp.int32 if jnp.issubdtype(x.dtype, jnp.integer) else jnp.float32)

    return jax.tree.map(cast, state)
