"""TORCS's own road tracks in the JAX driving env: read from TORCS's XML, lengths as TORCS reports."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpjax.envs.driving import DrivingEnv, reference_controller
from cpjax.envs.torcs_tracks import TrackXMLError, read_track, track_file
from cpjax.envs.tracks import TORCS_TRACK_NAMES, _geometry, build_track_table, torcs_tables, track_pieces

XML = """<?xml version="1.0"?>
<!DOCTYPE params SYSTEM "params.dtd" [
<!ENTITY default-surfaces SYSTEM "surfaces.xml">
]>
<params name="test">
 &default-surfaces;
 <section name="Main Track">
  <attnum name="width" unit="m" val="12"/>
  <attnum name="profil steps length" unit="m" val="{step}"/>
  <section name="Track Segments">
   <section name="a"><attstr name="type" val="str"/><attnum name="lg" unit="m" val="100"/></section>
   <section name="b"><attstr name="type" val="lft"/><attnum name="radius" unit="m" val="50"/>
    <attnum name="end radius" unit="m" val="{end}"/><attnum name="arc" unit="deg" val="90"/>
    <section name="Right Side"><attnum name="radius" unit="m" val="999"/></section></section>
   <section name="c"><attstr name="type" val="rgt"/><attnum name="radius" unit="m" val="40"/>
    <attnum name="arc" unit="deg" val="45"/><attstr name="profil" val="linear"/></section>
  </section>
 </section>
</params>
"""


def _write(tmp_path, **kw):
    path = tmp_path / "t.xml"
    path.write_text(XML.format(**{"step": 0, "end": 50, **kw}))
    return path


def test_reader_follows_torcs_track4_on_hand_made_segments(tmp_path):
    t = read_track(_write(tmp_path))  # constant radii: exact arcs
    assert t["width"] == 12.0
    np.testing.assert_allclose(t["pieces"], [[100, 0], [50 * np.pi / 2, 1 / 50], [40 * np.pi / 4, -1 / 40]])
    # a changing radius split into steps (profil steps length 10 m): radii 50 ... 30 evenly, turning 90 degrees
    t = read_track(_write(tmp_path, step=10, end=30))
    turn = np.array(t["pieces"][1:-1])
    steps = int(40 * np.pi / 2 / 10) + 1
    assert len(turn) == steps and np.allclose(1 / turn[:, 1], np.linspace(50, 30, steps))
    np.testing.assert_allclose(np.sum(turn[:, 0] * turn[:, 1]), np.pi / 2)  # the arc TORCS asks for
    # one step of a changing radius: TORCS keeps the mean-radius length and turns by it over the first radius
    t = read_track(_write(tmp_path, end=30))
    np.testing.assert_allclose(t["pieces"][1], [40 * np.pi / 2, 1 / 50])


def test_reader_rejects_what_it_cannot_use(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<params><section name='Main Track'/></params>")
    with pytest.raises(TrackXMLError, match="Track Segments"):
        read_track(bad)
    bad.write_text(XML.format(step=0, end=50).replace('val="lft"', 'val="spiral"'))
    with pytest.raises(TrackXMLError, match="allowed: str, lft, rgt"):
        read_track(bad)
    bad.write_text("not xml <")
    with pytest.raises(TrackXMLError, match="not a TORCS track file"):
        read_track(bad)


@pytest.mark.parametrize("name", TORCS_TRACK_NAMES)
def test_shipped_tables_have_the_length_torcs_reports_and_close(name):
    t = torcs_tables()[name]
    pieces, half_width = track_pieces(name)
    *_, length, (x, y, psi) = _geometry(pieces)
    assert t["torcs_length"] is not None
    assert length == pytest.approx(t["torcs_length"], rel=1e-5)  # TORCS sums its pieces in float32
    assert np.hypot(x, y) < 0.5 and abs(np.sin(psi)) < 1e-3 and np.cos(psi) > 0.999  # the lap closes
    assert half_width == 0.5 * t["width"] and 8.0 <= t["width"] <= 16.0
    if track_file(name).exists():  # TORCS installed here: the table is what its XML gives today
        assert read_track(track_file(name))["pieces"] == t["pieces"]


def test_the_jax_env_drives_a_torcs_track():
    names = ("g-track-1", "aalborg")  # the fastest and the twistiest (12 m radius hairpin) of the five
    env = DrivingEnv(tracks=names)
    assert np.allclose(env.table.half_width, [7.5, 5.0])
    assert np.allclose(env.table.length, [torcs_tables()[n]["torcs_length"] for n in names], rtol=1e-5)
    params = env.default_params.replace(max_steps=150)

    def drive(key, track):
        _, st = env.reset(key, params.replace(track_id=track))

        def body(st, k):
            _, st, _, _, info = env.step(k, st, reference_controller(env, st, params), params)
            return st, (info["crashed"], st.d / env.half_width(st.track))

        _, (crashed, pos) = jax.lax.scan(body, st, jax.random.split(key, 150))
        return crashed.any(), jnp.abs(pos).max()

    crashed, pos = jax.jit(jax.vmap(drive))(jax.random.split(jax.random.key(0), 4), jnp.array([0, 0, 1, 1]))
    assert not np.any(crashed) and np.all(pos < 0.6), (crashed, pos)
    with pytest.raises(ValueError, match="unknown track"):
        build_track_table(("g-track-1", "nowhere"))
