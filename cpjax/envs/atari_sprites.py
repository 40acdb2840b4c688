"""jaxatari's Pong and Breakout with sprites we draw ourselves, so they run offline.

jaxatari 0.2.0 (MIT) refuses to build an environment until a sprite pack sits in its data dir
(``platformdirs.user_data_dir("jaxtari")``, i.e. ``$XDG_DATA_HOME/jaxtari``, default
``~/.local/share/jaxtari``), and its installer downloads that pack from a host this project cannot
reach.  The sprites are only read by the renderers, as ``.npy`` RGBA arrays (``loadFrame``); the
game logic never touches them.  ``ensure_sprites`` writes flat-colour sprites from each game's own
size and colour constants (``PongConstants``, ``BreakoutConstants``) into that data dir, together
with the "alternative sprites" marker and the pack version jaxatari checks, on first use and only
where files are missing: a real pack that is already installed is never touched.  Score digits are
a 3×5 pixel font scaled ×4 in the score colour.  ``make(game)`` does that, then ``jaxtari.make``.

The renderings are therefore not pixel-identical to ALE's (no score-digit shapes, flat walls); the
game dynamics are jaxatari's own.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

GAMES = ("pong", "breakout")

# 3×5 bitmaps of the digits 0-9, rows top to bottom
_FONT = {
    0: ("111", "101", "101", "101", "111"), 1: ("010", "110", "010", "010", "111"),
    2: ("111", "001", "111", "100", "111"), 3: ("111", "001", "111", "001", "111"),
    4: ("101", "101", "111", "001", "001"), 5: ("111", "100", "111", "001", "111"),
    6: ("111", "100", "111", "101", "111"), 7: ("111", "001", "001", "001", "001"),
    8: ("111", "101", "111", "101", "111"), 9: ("111", "101", "111", "001", "111"),
}  # fmt: skip
DIGIT_SCALE = 4  # 12×20 px digits


def _rect(height: int, width: int, rgb) -> np.ndarray:
    """An opaque ``[height, width, 4]`` uint8 block of one colour."""
    out = np.empty((height, width, 4), np.uint8)
    out[..., :3] = rgb
    out[..., 3] = 255
    return out


def _digit(d: int, rgb) -> np.ndarray:
    """Digit ``d`` in ``rgb`` on a transparent ``[20, 12, 4]`` tile."""
    mask = np.array([[c == "1" for c in row] for row in _FONT[d]])
    mask = np.kron(mask, np.ones((DIGIT_SCALE, DIGIT_SCALE), bool))
    out = np.zeros(mask.shape + (4,), np.uint8)
    out[mask, :3] = rgb
    out[mask, 3] = 255
    return out


def pong_sprites() -> dict[str, np.ndarray]:
    """File name -> RGBA array for jaxatari's Pong, from ``PongConstants``."""
    from jaxtari.games.jax_pong import PongConstants

    c = PongConstants()
    files = {
        "background.npy": _rect(c.HEIGHT, c.WIDTH, c.BACKGROUND_COLOR),
        "player.npy": _rect(c.PLAYER_SIZE[1], c.PLAYER_SIZE[0], c.PLAYER_COLOR),  # sizes are (w, h)
        "enemy.npy": _rect(c.ENEMY_SIZE[1], c.ENEMY_SIZE[0], c.ENEMY_COLOR),
        "ball.npy": _rect(c.BALL_SIZE[1], c.BALL_SIZE[0], c.BALL_COLOR),
    }
    for d in range(10):
        files[f"player_score_{d}.npy"] = _digit(d, c.PLAYER_COLOR)
        files[f"enemy_score_{d}.npy"] = _digit(d, c.ENEMY_COLOR)
    return files


def breakout_sprites() -> dict[str, np.ndarray]:
    """File name -> RGBA array for jaxatari's Breakout, from ``BreakoutConstants``."""
    from jaxtari.games.jax_breakout import BreakoutConstants

    c = BreakoutConstants()
    h, w, side = c.WINDOW_HEIGHT, c.WINDOW_WIDTH, c.WALL_SIDE_WIDTH
    bg = _rect(h, w, c.BACKGROUND_COLOR)
    wall = np.array(c.WALL_COLOR, np.uint8)
    bg[c.WALL_TOP_Y : c.WALL_TOP_Y + c.WALL_TOP_HEIGHT, :, :3] = wall  # top wall
    bg[c.WALL_TOP_Y :, :side, :3] = wall  # side walls, down to the bottom of the screen
    bg[c.WALL_TOP_Y :, w - side :, :3] = wall
    files = {
        "background.npy": bg,
        "ball.npy": _rect(c.BALL_SIZE[1], c.BALL_SIZE[0], c.BALL_COLOR),  # sizes are (w, h)
        "player.npy": _rect(c.PLAYER_SIZE[1], c.PLAYER_SIZE[0], c.PLAYER_COLOR),
    }
    for d in range(10):
        files[f"score_{d}.npy"] = _digit(d, c.WALL_COLOR)
    return files


SPRITES = {"pong": pong_sprites, "breakout": breakout_sprites}


def sprite_dir(game: str) -> Path:
    """Where jaxatari reads ``game``'s sprites (its data dir, resolved now)."""
    from jaxtari.paths import get_base_sprite_dir

    return Path(get_base_sprite_dir()) / game


def ensure_sprites(games: tuple[str, ...] = GAMES) -> list[Path]:
    """Write our flat-colour sprites for ``games`` where jaxatari has none; returns the files written.

    Also stamps the pack version jaxatari checks (``sprites/.version``) and, when no install mode
    was chosen yet, its "alternative sprites" marker, so ``jaxtari.make`` neither refuses nor asks.
    Idempotent; never overwrites an existing file.

    Raises:
      ValueError: for a game we draw no sprites for.
    """
    for game in games:
        if game not in SPRITES:
            raise ValueError(f"no sprites for jaxatari game {game!r}; allowed: {', '.join(SPRITES)}")
    from jaxtari import paths

    written = []
    for game in games:
        folder = sprite_dir(game)
        folder.mkdir(parents=True, exist_ok=True)
        for name, data in SPRITES[game]().items():
            path = folder / name
            if not path.exists():
                tmp = path.with_suffix(".tmp.npy")
                np.save(tmp, data)
                tmp.replace(path)  # atomic: a concurrent reader never sees half a file
                written.append(path)
    storage = paths.get_storage_dir()
    if paths.read_installed_sprite_version(storage) is None:
        paths.write_sprite_version(storage)
    if not paths.ownership_or_alt_markers_present():
        (storage / paths.ALT_SPRITES_MARKER_NAME).touch()
    return written


def make(game: str, **kwargs):
    """``jaxtari.make(game, **kwargs)`` after ``ensure_sprites((game,))``: offline, no prompt."""
    ensure_sprites((game,))
    import jaxtari

    return jaxtari.make(game, **kwargs)
