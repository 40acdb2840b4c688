"""TORCS's own road tracks for ``cpjax.envs.driving``: the centreline read from TORCS's track XML.

TORCS 1.3.7 builds a track from the ``Main Track / Track Segments`` list of its XML (version 4
tracks, ``src/modules/track/track4.cpp``, ``CreateSegRing``):

* a straight (``type str``) of length ``lg``;
* a turn (``lft`` / ``rgt``) of centreline ``radius``, ``end radius`` (default: ``radius``) and
  ``arc``, of length ``(radius + end radius) / 2 * arc``;
* every segment is cut into ``steps`` equal pieces (``profil steps``, or ``int(length / profil
  steps length) + 1`` with the segment's or the track's ``profil steps length``; 1 for a
  ``linear`` profile).  In a turn whose radius changes, piece ``i`` has radius ``radius + i
  (end radius - radius) / (steps - 1)`` and the piece length is scaled so the turns add up to
  ``arc``; with one step such a turn keeps the length above and turns by ``length / radius``
  (as TORCS does);
* the width is the ``Main Track``'s (constant along the lap in version 4).

Elevation, banking, sides, barriers and pits are not read: the driving env is flat, and a car off
the main track's width counts as off the road (gym_torcs's ``|trackPos| > 1``).  The result is a
list of ``(length, curvature)`` pieces (curvature > 0 for a left turn), the form
``cpjax.envs.tracks`` builds its tables from.  The derived tables of a few tracks ship with cpjax
(``cpjax/envs/data/torcs_tracks.json``, rebuilt by ``experiments/derive_torcs_tracks.py``), so the
JAX env can drive them without TORCS installed.  TORCS's track files are GPL-2+ (their headers and
Debian's ``torcs-data`` copyright file), and so is the derived data (``cpjax/envs/data/LICENSE``).
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

SYSTEM_TRACKS = Path("/usr/share/games/torcs/tracks")  # Debian's torcs-data
_UNITS = {None: 1.0, "m": 1.0, "rad": 1.0, "deg": math.pi / 180.0}


class TrackXMLError(ValueError):
    """A TORCS track file this reader cannot use (with the file and what is wrong)."""


def _num(section: ET.Element, name: str, default: float | None, path: Path) -> float | None:
    """The ``attnum`` named ``name`` directly under ``section``, in SI units (TORCS's GfParm rule)."""
    for att in section.findall("attnum"):
        if att.get("name") == name:
            unit = att.get("unit")
            if unit not in _UNITS:
                raise TrackXMLError(f"{path}: attribute {name!r} has unit {unit!r}; allowed: m, rad, deg")
            return float(att.get("val")) * _UNITS[unit]
    return default


def _str(section: ET.Element, name: str, default: str | None) -> str | None:
    for att in section.findall("attstr"):
        if att.get("name") == name:
            return att.get("val")
    return default


def _section(parent: ET.Element, name: str) -> ET.Element | None:
    for sec in parent.findall("section"):
        if sec.get("name") == name:
            return sec
    return None


def parse_xml(path: Path) -> ET.Element:
    """A TORCS parameter file as an element tree (its DOCTYPE and external entities dropped)."""
    text = Path(path).read_text(encoding="utf-8", errors="replace")
    text = re.sub(r"<!DOCTYPE.*?\]>", "", text, flags=re.S)
    text = re.sub(r"&[A-Za-z][\w.-]*;", "", text)  # &default-surfaces; and the like: not track geometry
    try:
        return ET.fromstring(text)
    except ET.ParseError as e:
        raise TrackXMLError(f"{path}: not a TORCS track file ({e})") from None


def read_track(path: str | Path) -> dict:
    """The centreline of one TORCS track file, as TORCS 1.3.7 builds it.

    Args:
      path: a track XML (e.g. ``/usr/share/games/torcs/tracks/road/g-track-1/g-track-1.xml``).
    Returns:
      ``{"name", "width" (m), "length" (m, the sum of the pieces: TORCS's ``track->length``),
      "pieces": [[length, curvature], ...]}`` with consecutive pieces of equal curvature merged.
    Raises:
      TrackXMLError: not a version-4 track with a ``Main Track / Track Segments`` list.
    """
    path = Path(path)
    root = parse_xml(path)
    main = _section(root, "Main Track")
    segs = None if main is None else _section(main, "Track Segments")
    if segs is None or not segs.findall("section"):
        raise TrackXMLError(f"{path}: no 'Main Track / Track Segments' list")
    width = _num(main, "width", None, path)
    if not width or width <= 0:
        raise TrackXMLError(f"{path}: the Main Track has no positive width")
    global_step = _num(main, "profil steps length", 0.0, path)
    pieces: list[list[float]] = []
    for seg in segs.findall("section"):
        kind = _str(seg, "type", None)
        if kind == "str":
            length, radius, radius_end, arc, sign = _num(seg, "lg", 0.0, path), 0.0, 0.0, 0.0, 0.0
        elif kind in ("lft", "rgt"):
            radius = _num(seg, "radius", 0.0, path)
            radius_end = _num(seg, "end radius", radius, path)
            arc = _num(seg, "arc", 0.0, path)
            if radius <= 0 or radius_end <= 0 or arc <= 0:
                raise TrackXMLError(f"{path}: turn {seg.get('name')!r} needs a positive radius, end radius and arc")
            length, sign = 0.5 * (radius + radius_end) * arc, 1.0 if kind == "lft" else -1.0
        else:
            raise TrackXMLError(f"{path}: segment {seg.get('name')!r} has type {kind!r}; allowed: str, lft, rgt")
        if length <= 0:
            raise TrackXMLError(f"{path}: segment {seg.get('name')!r} has no positive length")
        steps = 1
        if _str(seg, "profil", "spline") == "spline":
            steps = int(_num(seg, "profil steps", 1.0, path))
            if steps == 1:
                step_len = _num(seg, "profil steps length", global_step, path)
                steps = int(length / step_len) + 1 if step_len else 1
        piece = length / steps
        d_radius = (radius_end - radius) / steps
        if kind != "str" and radius_end != radius and steps != 1:  # track4.cpp: "the correct curLength"
            d_radius = (radius_end - radius) / (steps - 1)
            turned = sum(piece / (radius + i * d_radius) for i in range(steps))
            piece *= arc / turned
        for i in range(steps):
            kappa = 0.0 if kind == "str" else sign / (radius + i * d_radius)
            if pieces and pieces[-1][1] == kappa:
                pieces[-1][0] += piece
            else:
                pieces.append([piece, kappa])
    name = path.stem
    return {"name": name, "width": width, "length": sum(p[0] for p in pieces), "pieces": pieces}


def track_file(name: str, category: str = "road", data: Path = SYSTEM_TRACKS) -> Path:
    """Where TORCS keeps track ``name``'s XML (``<data>/<category>/<name>/<name>.xml``)."""
    return Path(data) / category / name / f"{name}.xml"


def torcs_reported_length(name: str) -> float:
    """The lap length real TORCS reports for track ``name`` (its ``track->length``, m), read through
    the bridge robot (``cpjax.envs.torcs``; needs ``bash torcs/install.sh``)."""
    import jax

    from cpjax.envs.torcs import S_TRACKLEN, TorcsEnv

    env = TorcsEnv(tracks=(name,))
    try:
        params = env.default_params.replace(warmup_low=0.02, warmup_high=0.02)
        _, state = env.reset(jax.random.key(0), params)
        return float(state.sensors[S_TRACKLEN])
    finally:
        env.close()


def derive_tables(names, data: Path = SYSTEM_TRACKS, with_torcs: bool = True) -> dict:
    """The shipped table (``cpjax/envs/data/torcs_tracks.json``) of the named road tracks.

    Args:
      names: TORCS road track names.
      data: TORCS's track folder.
      with_torcs: also record the length real TORCS reports for each (needs TORCS and our robot).
    Returns:
      ``{"source", "licence", "tracks": {name: read_track(...) + {"torcs_length"}}}``.
    """
    tracks = {}
    for name in names:
        t = read_track(track_file(name, data=data))
        t["torcs_length"] = torcs_reported_length(name) if with_torcs else None
        tracks[name] = t
    return {
        "source": "TORCS 1.3.7 track files (Debian torcs-data 1.3.7+dfsg-5), tracks/road/<name>/<name>.xml, read by "
                  "cpjax.envs.torcs_tracks.read_track; torcs_length: the track length the real TORCS reports "
                  "through the cpjax_bridge robot",
        "licence": "GPL-2.0-or-later, the licence of the TORCS track files this is derived from (cpjax/envs/data/LICENSE)",
        "tracks": tracks,
    }
