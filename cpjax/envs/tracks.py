"""Closed race tracks for ``cpjax.envs.driving``, built from straights and constant-curvature arcs.

A track is a list of segments ``(length [m], curvature [1/m])``; curvature is positive for a left
(counter-clockwise) turn.  Every track turns by exactly +360 degrees, and two straights marked
``FREE`` get their lengths solved from a 2x2 linear system so that the end pose equals the start
pose (the start is the origin, heading +x).

``build_track_table`` turns the tracks into one padded table of numpy arrays (``TrackTable``), so
that the driving env can select a track with a traced int and one compiled step serves all tracks:

* exact segment geometry (start arclength, start pose, curvature), padded with segments that start
  at +1e9 m and are therefore never selected;
* a speed-limit profile ``u2(s)`` on a 1 m grid: the largest ``v^2 / (f * mu * g)`` the built-in
  speed controller allows at ``s`` (corner limit ``1/|kappa|`` plus a braking envelope), which the
  env scales by its traced grip fraction ``f``;
* the left / right track edges as polylines with uniform spacing (about ``EDGE_SPACING`` m), padded
  by a wrap-around copy of their first ``EDGE_WRAP`` points so that a window of edge segments around
  the car is one ``dynamic_slice`` even across the start line.

All of it is plain numpy computed once (memoised); the env embeds it as jit constants.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

FREE = None  # a straight whose length is solved so that the track closes
HALF_WIDTH = 5.5  # m; every track is 11 m wide
EDGE_SPACING = 4.0  # m between edge-polyline vertices (along the axis)
EDGE_WRAP = 80  # wrap-around padding of the edge polylines, in vertices (> the env's window)
PROFILE_BRAKE = 0.6  # braking envelope of the speed profile, as a fraction of the corner grip
PROFILE_MAX_U2 = 1e5  # cap of u2 on straights (so u = sqrt(u2) stays finite)


def _straight(length):
    return ("S", length)


def _arc(radius, degrees):
    """A constant-curvature arc; positive ``degrees`` turn left."""
    return ("A", radius, degrees)


# ------------------------------------------------------------------------------------ the tracks
# Each track: its name and its segments.  Lengths in m, radii in m, turns in degrees (left > 0).
TRACK_SPECS: dict[str, list] = {
    # A speedway-style oval: two long straights, two 180-degree corners of 60 m radius.
    "oval": [
        _straight(300.0),
        _arc(60.0, 180.0),
        _straight(300.0),
        _arc(60.0, 180.0),
    ],
    # A technical circuit: a 90-degree corner, a chicane, a hairpin, a kink and a double-apex.
    "technical": [
        _straight(FREE),
        _arc(35.0, 90.0),
        _straight(120.0),
        _arc(30.0, -45.0),  # chicane ...
        _arc(30.0, 45.0),  # ... out
        _straight(80.0),
        _arc(16.0, 180.0),  # hairpin
        _straight(FREE),
        _arc(45.0, 60.0),
        _arc(80.0, -60.0),  # a right-hand kink back
        _straight(60.0),
        _arc(25.0, 90.0),  # tight corner onto the main straight
        _arc(45.0, 45.0),
        _straight(40.0),
        _arc(45.0, -45.0),
    ],
    # Fast sweepers: long large-radius arcs and esses with short straights between them.
    "sweepers": [
        _straight(FREE),
        _arc(120.0, 70.0),
        _straight(40.0),
        _arc(90.0, -50.0),
        _arc(100.0, 110.0),
        _straight(FREE),
        _arc(70.0, 80.0),
        _arc(150.0, -40.0),
        _arc(80.0, 130.0),
        _straight(60.0),
        _arc(110.0, 60.0),
    ],
}


class TrackTable(NamedTuple):
    """All tracks, stacked and padded.  ``T`` tracks, ``S`` segments, ``P`` profile points, ``E``
    edge vertices (per track ``n_edge[i] + EDGE_WRAP``, padded to the longest)."""

    names: tuple[str, ...]
    length: np.ndarray  # [T] track length, m
    half_width: float  # m
    seg_s0: np.ndarray  # [T, S] start arclength of each segment (padding: 1e9)
    seg_x0: np.ndarray  # [T, S] start position x, m
    seg_y0: np.ndarray  # [T, S] start position y, m
    seg_psi0: np.ndarray  # [T, S] start heading, rad
    seg_kappa: np.ndarray  # [T, S] curvature, 1/m (left > 0)
    profile_u2: np.ndarray  # [T, P] speed-limit profile v^2/(f mu g) on a 1 m grid, m
    n_edge: np.ndarray  # [T] number of distinct edge vertices (the polyline closes on itself)
    edge_ds: np.ndarray  # [T] axis arclength between edge vertices, m
    left: np.ndarray  # [T, E, 2] left edge vertices (x, y), wrap-padded
    right: np.ndarray  # [T, E, 2] right edge vertices (x, y), wrap-padded


def _to_lengths_curvatures(spec):
    """Segments as ``[(length or None, curvature)]``."""
    out = []
    for seg in spec:
        if seg[0] == "S":
            out.append((seg[1], 0.0))
        else:
            _, radius, degrees = seg
            out.append((abs(np.radians(degrees)) * radius, np.sign(degrees) / radius))
    return out


def _advance(x, y, psi, length, kappa):
    """Pose after driving ``length`` along an arc of curvature ``kappa`` (exact)."""
    half = 0.5 * kappa * length
    chord = length * np.sinc(half / np.pi)  # = length * sin(half)/half
    return x + chord * np.cos(psi + half), y + chord * np.sin(psi + half), psi + kappa * length


def close_segments(spec) -> list[tuple[float, float]]:
    """Solve the ``FREE`` straights so that the track ends where it starts.

    Args:
      spec: a list of ``_straight`` / ``_arc`` entries turning by +360 degrees in total, with zero or
        two ``FREE`` straights (non-parallel).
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
    if free:
        if len(free) != 2:
            raise ValueError(f"need zero or two FREE straights, got {len(free)}")
        x = y = psi = 0.0
        dirs = []
        for i, (length, k) in enumerate(segs):
            if length is None:
                dirs.append((np.cos(psi), np.sin(psi)))
            else:
                x, y, psi = _advance(x, y, psi, length, k)
        lengths = np.linalg.solve(np.array(dirs).T, -np.array([x, y]))
        if np.any(lengths < 20.0):
            raise ValueError(f"solved straights are too short ({lengths}); change the track")
        segs = list(segs)
        for i, length in zip(free, lengths):
            segs[i] = (float(length), 0.0)
    return segs


def _geometry(segs):
    """Start arclength and pose of each segment, and the track length."""
    s0, x0, y0, psi0 = [], [], [], []
    s = x = y = psi = 0.0
    for length, k in segs:
        s0.append(s), x0.append(x), y0.append(y), psi0.append(psi)
        x, y, psi = _advance(x, y, psi, length, k)
        s += length
    return np.array(s0), np.array(x0), np.array(y0), np.array(psi0), s, (x, y, psi)


def centreline(segs, s):
    """Exact centreline pose at arclengths ``s`` (numpy; ``s`` in ``[0, length]``).

    Returns:
      ``(x, y, psi, kappa)``, each shaped like ``s``.
    """
    s0, x0, y0, psi0, _, _ = _geometry(segs)
    kap = np.array([k for _, k in segs])
    i = np.clip(np.searchsorted(s0, s, side="right") - 1, 0, len(segs) - 1)
    x, y, psi = _advance(x0[i], y0[i], psi0[i], s - s0[i], kap[i])
    return x, y, psi, kap[i]


def _speed_profile(segs, length):
    """u2 on a 1 m grid: min over the corner limit 1/|kappa| and a cyclic braking envelope."""
    n = int(np.ceil(length))
    grid = np.arange(n) * (length / n)
    # the tightest curvature within each 1 m cell (so a corner entry is never missed)
    k = np.maximum(
        np.abs(centreline(segs, grid)[3]), np.abs(centreline(segs, np.minimum(grid + length / n, length - 1e-9))[3])
    )
    u2 = np.minimum(1.0 / np.maximum(k, 1e-9), PROFILE_MAX_U2)
    ds = length / n
    for _ in range(2):  # twice round the loop, so the envelope wraps past the start line
        for i in range(n - 1, -1, -1):
            u2[i] = min(u2[i], u2[(i + 1) % n] + 2.0 * PROFILE_BRAKE * ds)
    return u2


def _edges(segs, length, half_width):
    n = int(round(length / EDGE_SPACING))
    s = np.arange(n) * (length / n)
    x, y, psi, _ = centreline(segs, s)
    nx, ny = -np.sin(psi), np.cos(psi)  # left normal
    left = np.stack([x + half_width * nx, y + half_width * ny], -1)
    right = np.stack([x - half_width * nx, y - half_width * ny], -1)
    wrap = np.arange(n + EDGE_WRAP) % n
    return n, length / n, left[wrap], right[wrap]


@functools.lru_cache(maxsize=None)
def build_track_table(names: tuple[str, ...] = tuple(TRACK_SPECS)) -> TrackTable:
    """Build (once) the padded table of the named tracks.

    Args:
      names: keys of ``TRACK_SPECS``; the track id used by the env is the index in ``names``.
    Returns:
      a ``TrackTable`` of float32 numpy arrays.
    """
    tracks = [close_segments(TRACK_SPECS[n]) for n in names]
    n_seg = max(len(t) for t in tracks)
    geo = [_geometry(t) for t in tracks]
    lengths = np.array([g[4] for g in geo])
    profiles = [_speed_profile(t, g[4]) for t, g in zip(tracks, geo)]
    edges = [_edges(t, g[4], HALF_WIDTH) for t, g in zip(tracks, geo)]

    def pad(rows, width, fill):
        out = np.full((len(rows), width) + np.shape(rows[0])[1:], fill, np.float64)
        for i, r in enumerate(rows):
            out[i, : len(r)] = r
        return out.astype(np.float32)

    n_prof = max(len(p) for p in profiles)
    n_e = max(len(e[2]) for e in edges)
    return TrackTable(
        names=tuple(names),
        length=lengths.astype(np.float32),
        half_width=HALF_WIDTH,
        seg_s0=pad([g[0] for g in geo], n_seg, 1e9),
        seg_x0=pad([g[1] for g in geo], n_seg, 0.0),
        seg_y0=pad([g[2] for g in geo], n_seg, 0.0),
        seg_psi0=pad([g[3] for g in geo], n_seg, 0.0),
        seg_kappa=pad([[k for _, k in t] for t in tracks], n_seg, 0.0),
        profile_u2=pad(profiles, n_prof, PROFILE_MAX_U2),
        n_edge=np.array([e[0] for e in edges], np.int32),
        edge_ds=np.array([e[1] for e in edges], np.float32),
        left=pad([e[2] for e in edges], n_e, 0.0),
        right=pad([e[3] for e in edges], n_e, 0.0),
    )


def end_pose(name: str) -> tuple[float, float, float]:
    """The pose (x, y, heading - 2 pi) reached after one lap of track ``name``; (0, 0, 0) if closed."""
    _, _, _, _, _, (x, y, psi) = _geometry(close_segments(TRACK_SPECS[name]))
    return x, y, psi - 2 * np.pi
