"""A toy world for tests and CPU demos: a square object that the actions move, without MuJoCo.

Frames are ``size x size``: a grey background, a red arm (a column from the top
edge down to the object) and a green 3x3 object.  F / B move the object up /
down one pixel, L / R left / right; G, D, P, N leave it in place.  Episodes
follow a few fixed sequence types (a grip, two runs of moves, a drop), so the
future actions are predictable from the observed ones, as in the autopilot's
data.  ``toy_episodes`` gives episode dicts in the store's layout (``actions``
[T], ``rgb`` [T+1, H, W, 3], ``seg`` [T+1, H, W]); ``toy_examples`` windows
them with ``sats_jax.data.windows.windows_reference`` into stacked examples.
"""

from __future__ import annotations

import numpy as np

from sats_jax.actions import ACTION_INDEX, FG, RA
from sats_jax.data import windows as W

SEQUENCE_TYPES = ("GRRRFFFD", "GLLLBBBD", "GFFFRRRD", "GBBBLLLD")
_MOVES = {"F": (-1, 0), "B": (1, 0), "L": (0, -1), "R": (0, 1)}
_COLORS = np.array([[128, 128, 128], [220, 60, 50], [60, 200, 80]], np.uint8)  # BG, RA, FG


def _draw(size: int, row: int, col: int) -> np.ndarray:
  seg = np.zeros((size, size), np.uint8)
  seg[:max(row - 1, 0), col] = RA
  seg[max(row - 1, 0):row + 2, max(col - 1, 0):col + 2] = FG
  return seg


def toy_episode(sequence_type: str, size: int = 16, start: tuple[int, int] | None = None,
                repeats: int = 2) -> dict:
  """One episode: ``sequence_type`` repeated ``repeats`` times, the object starting at ``start``."""
  letters = sequence_type * repeats
  row, col = start if start is not None else (size // 2, size // 2)
  segs = [_draw(size, row, col)]
  for letter in letters:
    dr, dc = _MOVES.get(letter, (0, 0))
    row, col = int(np.clip(row + dr, 2, size - 3)), int(np.clip(col + dc, 1, size - 2))
    segs.append(_draw(size, row, col))
  seg = np.stack(segs)
  return {"actions": np.array([ACTION_INDEX[a] for a in letters], np.int8), "rgb": _COLORS[seg], "seg": seg}


def toy_episodes(n: int, size: int = 16, seed: int = 0, repeats: int = 2) -> list[dict]:
  """``n`` episodes cycling through the sequence types, from random start positions."""
  if size < 8:
    raise ValueError(f"toy frames must be at least 8x8, got {size}")
  rng = np.random.default_rng(seed)
  lo, hi = 3, size - 3  # inside the clipping box of toy_episode, with a margin
  return [toy_episode(SEQUENCE_TYPES[k % len(SEQUENCE_TYPES)], size,
                      (int(rng.integers(lo, hi)), int(rng.integers(lo, hi))), repeats)
          for k in range(n)]


def toy_examples(n_episodes: int, size: int = 16, context: int = 3, future: int = 4, seed: int = 0,
                 repeats: int = 2) -> dict[str, np.ndarray]:
  """Every window of ``toy_episodes`` as stacked examples (with ``episode``), for ``train_and_evaluate``."""
  episodes = toy_episodes(n_episodes, size, seed, repeats)
  index = W.window_index([len(ep["actions"]) for ep in episodes], context=context)
  windows = W.windows_reference(episodes, index, context=context, future=future)
  return {k: np.asarray(getattr(windows, k)) for k in W.Windows._fields if k != "t"}
