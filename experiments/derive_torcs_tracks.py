"""Rebuild the shipped centreline tables of TORCS's road tracks (``cpjax/envs/data/torcs_tracks.json``).

    python experiments/derive_torcs_tracks.py                     # the five default TORCS tracks
    python experiments/derive_torcs_tracks.py --tracks g-track-1 --no-torcs

Reads TORCS's own track XML (Debian's torcs-data) and, unless ``--no-torcs``, the lap length the
real TORCS reports for each track through the bridge robot.  See cpjax.envs.torcs_tracks.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cpjax.checkpoint import atomic_write_text
from cpjax.envs.torcs import DEFAULT_TRACKS, TORCS_TRACKS, TorcsError
from cpjax.envs.torcs_tracks import SYSTEM_TRACKS, TrackXMLError, derive_tables
from cpjax.envs.tracks import TORCS_TABLE_FILE


def dumps(table: dict) -> str:
    """The table as JSON with one piece per line (readable diffs, a small file)."""
    text = json.dumps({**table, "tracks": {n: {**t, "pieces": "@"} for n, t in table["tracks"].items()}}, indent=1)
    for t in table["tracks"].values():
        text = text.replace('"@"', "[\n" + ",\n".join(f"  [{a!r}, {b!r}]" for a, b in t["pieces"]) + "\n ]", 1)
    return text + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tracks", nargs="+", default=list(DEFAULT_TRACKS), help="TORCS road tracks")
    ap.add_argument("--data", default=str(SYSTEM_TRACKS), help="TORCS's tracks folder")
    ap.add_argument("--no-torcs", action="store_true", help="do not ask the real TORCS for its lap lengths")
    ap.add_argument("--out", default=str(TORCS_TABLE_FILE), help="the JSON to write")
    args = ap.parse_args(argv)
    bad = [t for t in args.tracks if t not in TORCS_TRACKS]
    if bad:
        print(f"error: unknown TORCS road tracks {bad}; allowed: {', '.join(TORCS_TRACKS)}", file=sys.stderr)
        return 2
    try:
        table = derive_tables(args.tracks, Path(args.data), with_torcs=not args.no_torcs)
    except (OSError, TrackXMLError, TorcsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    atomic_write_text(Path(args.out), dumps(table))
    for name, t in table["tracks"].items():
        print(f"{name}: {t['length']:.2f} m ({len(t['pieces'])} pieces), TORCS reports {t['torcs_length']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
