"""Closed race tracks for ``cpjax.envs.driving``, built from straights and constant-curvature arcs.

A track is a list of straights and arcs; curvature is positive for a left (counter-clockwise)
turn.  Each arc gets short entry / exit ramps of stepped curvature (a piecewise-constant clothoid),
so the geometry stays exact (every piece is a straight or an arc) while a car is never asked for a
step in yaw rate.  Every track turns by exactly +360 degrees, and two straights marked ``FREE`` get
their lengths solved from a 2x2 linear system so that the end pose equals the start pose (the
start is the origin, heading +x).

``build_track_table`` turns the tracks into one padded table of numpy arrays (``TrackTable``), so
that the driving env can select a track with a traced int and one compiled step serves all tracks:

* exact segment geometry (start arclength, start pose, curvature), padded with segments that start
  at +1e9 m and are therefore never selected;
* a speed-limit profile ``u2(s)`` on a 1 m grid (cell ``i`` covers ``[i, i + 1)`` m): the largest
  ``v^2 / (f * mu * g)`` the built-in speed controller allows at ``s`` (corner limit ``1/|kappa|``
  under a braking envelope), which the env scales by its traced grip fraction ``f``;
* the left and right track edges as polylines with uniform spacing (about ``EDGE_SPACING`` m),
  padded by a wrap-around copy of their first ``EDGE_WRAP`` vertices so that a window of edge
  segments around the car is one ``dynamic_slice`` even across the start line.

All of it is plain numpy computed once (memoised); the env embeds it as jit constants.

Besides the three tracks of ``TRACK_SPECS`` (11 m wide), the table can hold TORCS's own road tracks
(``TORCS_TRACK_NAMES``: ``g-track-1``, ``alpine-1``, ...), whose centreline pieces and width were read
from TORCS's track XML by ``cpjax.envs.torcs_tracks`` and ship in ``data/torcs_tracks.json``: they are
used as TORCS builds them (no curvature ramps: TORCS's turns start with a step in curvature), flat.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import NamedTuple

import numpy as np

FREE = None  # a straight whose length is solved so that the track closes
HALF_WIDTH = 5.5  # m; every track is 11 m wide
EDGE_SPACING = 4.0  # m between edge-polyline vertices (along the axis)
EDGE_WRAP = 80  # wrap-around padding of the edge polylines, in vertices (> the env's window)
TRANSITION = 12.0  # m of curvature ramp at each end of an arc (at most a quarter of the arc)
TRANSITION_STEPS = 4  # the ramp is approximated by this many short arcs of stepped curvature
PROFILE_BRAKE = 0.6  # braking envelope of the speed profile, as a fraction of the corner grip
PROFILE_MAX_U2 = 1e5  # cap of u2 on straights (so u = sqrt(u2) stays finite)
TORCS_TABLE_FILE = Path(__file__).parent / "data" / "torcs_tracks.json"  # derived from TORCS's track XML


def _straight(length):
    return ("S", length)


def _arc(radius, degrees):
    """A constant-curvature arc; positive ``degrees`` turn left."""
    return ("A", radius, degrees)


# ------------------------------------------------------------------------------------ the tracks
# Each track: its name and its segments.  Lengths in m, radii in m, turns in degrees (left > 0).
TRACK_SPECS: dict[str, list] = {
    # A speedway-style oval: two 300 m straights, two 180-degree corners of 60 m radius.
    "oval": [
        _straight(300.0),
        _arc(60.0, 180.0),
        _straight(300.0),
        _arc(60.0, 180.0),
    ],
    # A technical circuit: two 90-degree corners, a chicane, then a serpentine of three hairpins.
    "technical": [
        _straight(FREE),
        _arc(35.0, 90.0),
        _straight(FREE),
        _arc(25.0, 90.0),
        _straight(100.0),
        _arc(30.0, 40.0),  # chicane ...
        _arc(30.0, -40.0),  # ... out
        _straight(40.0),
        _arc(16.0, 180.0),  # hairpin
        _straight(120.0),
        _arc(22.0, -180.0),  # right-hand hairpin
        _straight(160.0),
        _arc(40.0, 180.0),  # wide hairpin onto the main straight
    ],
    # Fast sweepers: long large-radius arcs (70-130 m) and esses.
    "sweepers": [
        _straight(FREE),
        _arc(100.0, 60.0),
        _arc(80.0, -40.0),  # ess
        _arc(90.0, 110.0),
        _straight(FREE),
        _arc(110.0, 90.0),
        _arc(130.0, -30.0),  # ess
        _arc(100.0, 90.0),
        _straight(150.0),
        _arc(110.0, 80.0),
    ],
}


class TrackTable(NamedTuple):
    """All tracks, stacked and padded.

    ``T`` tracks, ``S`` segments (padded), ``P`` profile cells, ``E`` edge vertices (per track
    ``n_edge + EDGE_WRAP``, padded to the longest).
    """

    names: tuple[str, ...]
    length: np.ndarray  # [T] track length, m
    half_width: np.ndarray  # [T] half the track's width, m
    seg_s0: np.ndarray  # [T, S] start arclength of each segment (padding: 1e9, never selected)
    seg_x0: np.ndarray  # [T, S] start position x, m
    seg_y0: np.ndarray  # [T, S] start position y, m
    seg_psi0: np.ndarray  # [T, S] start heading, rad
    seg_kappa: np.ndarray  # [T, S] curvature, 1/m (left > 0)
    profile_u2: np.ndarray  # [T, P] speed-limit profile v^2 / (f mu g), m
    n_edge: np.ndarray  # [T] int32, distinct edge vertices (the polyline closes on itself)
    edge_ds: np.ndarray  # [T] axis arclength between edge vertices, m
    edges: np.ndarray  # [T, 2, E, 2] (left, right) edge vertices (x, y), wrap-padded


def _to_lengths_curvatures(spec):
    """Segments as ``[(length or None, curvature)]``; each arc gets stepped entry / exit ramps.

    A ramp of length ``T`` steps the curvature through ``(i + 1/2) / TRANSITION_STEPS`` of the
    arc's.  The two ramps turn by ``k T`` together, so the constant part is shortened by ``T``:
    the arc keeps its total turn (and grows by ``T`` in length).
    """
    out = []
    for seg in spec:
        if seg[0] == "S":
            out.append((seg[1], 0.0))
            continue
        _, radius, degrees = seg
        k, length = np.sign(degrees) / radius, abs(np.radians(degrees)) * radius
        ramp = min(TRANSITION, 0.25 * length)
        n = TRANSITION_STEPS
        steps = [(ramp / n, k * (i + 0.5) / n) for i in range(n)]
        out += steps + [(length - ramp, k)] + steps[::-1]
    return out


def _advance(x, y, psi, length, kappa):
    """Pose after driving ``length`` along an arc of curvature ``kappa`` (exact; numpy ok)."""
    half = 0.5 * kappa * length
    chord = length * np.sinc(half / np.pi)  # = length * sin(half) / half
    return x + chord * np.cos(psi + half), y + chord * np.sin(psi + half), psi + kappa * length


def close_segments(spec) -> list[tuple[float, float]]:
    """Solve the ``FREE`` straights so that the track ends where it starts.

    Args:
      spec: ``_straight`` / ``_arc`` entries turning by +360 degrees in total, with zero or two
        (non-parallel) ``FREE`` straights.
    Returns:
      ``[(length, curvature)]`` of a closed track.
    Raises:
      ValueError: if the turns do not add up to 360 degrees, or a solved straight is too short.
    """
    segs = _to_lengths_curvatures(spec)
    turn = sum(length * k for length, k in segs if length is not None)
    if abs(turn - 2 * np.pi) > 1e-9:
        raise ValueError(f"a track must turn by 360 degrees, got {np.degrees(turn):.3f}")
    free = [i for i, (length, _) in enumerate(segs) if length is None]
    if not free:
        return segs
    if len(free) != 2:
        raise ValueError(f"need zero or two FREE straights, got {len(free)}")
    x = y = psi = 0.0
    dirs = []
    for length, k in segs:
        if length is None:
            dirs.append((np.cos(psi), np.sin(psi)))
        else:
            x, y, psi = _advance(x, y, psi, length, k)
    lengths = np.linalg.solve(np.array(dirs).T, -np.array([x, y]))
    if np.any(lengths < 20.0):
        raise ValueError(f"solved FREE straights are too short ({lengths}); change the track")
    segs = list(segs)
    for i, length in zip(free, lengths):
        segs[i] = (float(length), 0.0)
    return segs


def _geometry(segs):
    """Start arclength and pose of each segment, the track length and the end pose."""
    s0, x0, y0, psi0 = [], [], [], []
    s = x = y = psi = 0.0
    for length, k in segs:
        s0.append(s), x0.append(x), y0.append(y), psi0.append(psi)
        x, y, psi = _advance(x, y, psi, length, k)
        s += length
    return np.array(s0), np.array(x0), np.array(y0), np.array(psi0), s, (x, y, psi)


def centreline(segs, s):
    """Exact axis pose at arclengths ``s`` (numpy, any shape, values in ``[0, length]``).

    Returns:
      ``(x, y, psi, kappa)``, each shaped like ``s``.
    """
    s0, x0, y0, psi0, _, _ = _geometry(segs)
    kap = np.array([k for _, k in segs])
    i = np.clip(np.searchsorted(s0, s, side="right") - 1, 0, len(segs) - 1)
    x, y, psi = _advance(x0[i], y0[i], psi0[i], s - s0[i], kap[i])
    return x, y, psi, kap[i]


def _speed_profile(segs, length):
    """u2 on a 1 m grid: the corner limit 1/|kappa| under a cyclic braking envelope."""
    n = int(np.ceil(length))
    lo = np.arange(n, dtype=np.float64)
    hi = np.minimum(lo + 1.0, length - 1e-9)
    # the tightest curvature at either end of each cell (segments are >= 1 m, so none is missed)
    k = np.maximum(np.abs(centreline(segs, lo)[3]), np.abs(centreline(segs, hi)[3]))
    u2 = np.minimum(1.0 / np.maximum(k, 1e-9), PROFILE_MAX_U2)
    for _ in range(2):  # twice round the loop, so the envelope wraps past the start line
        for i in range(n - 1, -1, -1):
            u2[i] = min(u2[i], u2[(i + 1) % n] + 2.0 * PROFILE_BRAKE)
    return u2


def _edges(segs, length, half_width):
    """Left and right edge polylines ``[2, n + EDGE_WRAP, 2]`` with uniform spacing."""
    n = int(round(length / EDGE_SPACING))
    x, y, psi, _ = centreline(segs, np.arange(n) * (length / n))
    nx, ny = -np.sin(psi), np.cos(psi)  # left normal
    left = np.stack([x + half_width * nx, y + half_width * ny], -1)
    right = np.stack([x - half_width * nx, y - half_width * ny], -1)
    wrap = np.arange(n + EDGE_WRAP) % n
    return n, length / n, np.stack([left[wrap], right[wrap]])


@functools.lru_cache(maxsize=None)
def torcs_tables() -> dict:
    """The shipped TORCS tracks, ``{name: {"width", "length", "torcs_length", "pieces"}}``."""
    return json.loads(TORCS_TABLE_FILE.read_text())["tracks"]


TORCS_TRACK_NAMES: tuple[str, ...] = tuple(torcs_tables())


def track_pieces(name: str) -> tuple[list[tuple[float, float]], float]:
    """``([(length, curvature)], half_width)`` of a track of ``TRACK_SPECS`` or ``TORCS_TRACK_NAMES``.

    Raises:
      ValueError: for an unknown name.
    """
    if name in TRACK_SPECS:
        return close_segments(TRACK_SPECS[name]), HALF_WIDTH
    if name in TORCS_TRACK_NAMES:
        t = torcs_tables()[name]
        return [(float(length), float(k)) for length, k in t["pieces"]], 0.5 * float(t["width"])
    raise ValueError(f"unknown track {name!r}; allowed: {', '.join(TRACK_SPECS + TORCS_TRACK_NAMES)}")


@functools.lru_cache(maxsize=None)
def build_track_table(names: tuple[str, ...] = tuple(TRACK_SPECS)) -> TrackTable:
    """Build (once) the padded table of the named tracks.

    Args:
      names: keys of ``TRACK_SPECS`` or ``TORCS_TRACK_NAMES``; the env's track id is the index in ``names``.
    Returns:
      a ``TrackTable`` of float32 (and int32) numpy arrays.
    Raises:
      ValueError: for an unknown track name.
    """
    allowed = tuple(TRACK_SPECS) + TORCS_TRACK_NAMES
    unknown = [n for n in names if n not in allowed]
    if unknown or not names:
        raise ValueError(f"unknown tracks {unknown}; allowed: {', '.join(allowed)}")
    tracks, half_widths = zip(*(track_pieces(n) for n in names))
    geo = [_geometry(t) for t in tracks]
    lengths = [g[4] for g in geo]
    profiles = [_speed_profile(t, length) for t, length in zip(tracks, lengths)]
    edges = [_edges(t, length, hw) for t, length, hw in zip(tracks, lengths, half_widths)]

    def pad(rows, axis_len, fill, axis=0):
        row_shape = np.shape(rows[0])
        shape = (len(rows),) + tuple(axis_len if a == axis else d for a, d in enumerate(row_shape))
        out = np.full(shape, fill, np.float64)
        for i, r in enumerate(rows):
            out[(i,) + (slice(None),) * axis + (slice(0, np.shape(r)[axis]),)] = r
        return out.astype(np.float32)

    n_seg = max(len(t) for t in tracks)
    return TrackTable(
        names=tuple(names),
        length=np.array(lengths, np.float32),
        half_width=np.array(half_widths, np.float32),
        seg_s0=pad([g[0] for g in geo], n_seg, 1e9),
        seg_x0=pad([g[1] for g in geo], n_seg, 0.0),
        seg_y0=pad([g[2] for g in geo], n_seg, 0.0),
        seg_psi0=pad([g[3] for g in geo], n_seg, 0.0),
        seg_kappa=pad([[k for _, k in t] for t in tracks], n_seg, 0.0),
        profile_u2=pad(profiles, max(len(p) for p in profiles), PROFILE_MAX_U2),
        n_edge=np.array([e[0] for e in edges], np.int32),
        edge_ds=np.array([e[1] for e in edges], np.float32),
        edges=pad([e[2] for e in edges], max(e[2].shape[1] for e in edges), 0.0, axis=1),
    )


def end_pose(name: str) -> tuple[float, float, float]:
    """``(x, y, heading - 2 pi)`` after one lap of track ``name``: ``(0, 0, 0)`` when it closes."""
    _, _, _, _, _, (x, y, psi) = _geometry(close_segments(TRACK_SPECS[name]))
    return float(x), float(y), float(psi - 2 * np.pi)
