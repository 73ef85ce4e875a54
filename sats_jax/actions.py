"""The shared vocabulary of SATS: actions, ACSS states and segmentation labels.

Everything else in the package indexes into these tuples, so their order is a
contract (paper, section III):

* actions ``A = G F B L R D P N``: Grip, Forward, Backward, Left, Right, Drop,
  rotate Positive 90 degrees about Y, rotate Negative 90 degrees about Y;
* segmentation labels (VSSI) ``BG=0, RA=1, FG=2``: background, robotic arm,
  foreground (the objects the arm manipulates);
* the 10 ACSS (action-conditioned semantic segmentation) states used by the
  paper's implementation (section III-E): ``BG, RA`` and one ``FG-<action>`` per
  action, in action order.  ACSS state ``FG_OFFSET + a`` is "a foreground pixel
  that action ``a`` affects".
"""

from __future__ import annotations

import numpy as np

ACTIONS: tuple[str, ...] = ("G", "F", "B", "L", "R", "D", "P", "N")
NUM_ACTIONS = len(ACTIONS)
NO_ACTION = -1  # an observed slot with no action (before a task's first step); its one-hot is zero
# The action before a task's first command, for a window with no observed step (min_context = 0):
# every task ends with its drop, so "the previous action" of a fresh task is D.  Only the current
# ACSS state uses it (acss(seg, START_ACTION)); the observed slots stay NO_ACTION.
START_ACTION = 5  # ACTION_INDEX["D"], checked below
ACTION_INDEX: dict[str, int] = {a: i for i, a in enumerate(ACTIONS)}
assert ACTION_INDEX["D"] == START_ACTION
ACTION_NAMES: dict[str, str] = {
    "G": "grip",
    "F": "forward",
    "B": "backward",
    "L": "left",
    "R": "right",
    "D": "drop",
    "P": "rotate +90",
    "N": "rotate -90",
}

LABELS: tuple[str, ...] = ("BG", "RA", "FG")
LABEL_INDEX: dict[str, int] = {name: i for i, name in enumerate(LABELS)}
BG, RA, FG = 0, 1, 2

ACSS_STATES: tuple[str, ...] = ("BG", "RA") + tuple(f"FG-{a}" for a in ACTIONS)
NUM_ACSS = len(ACSS_STATES)
FG_OFFSET = 2  # ACSS index of FG-G; FG-<a> is FG_OFFSET + ACTION_INDEX[a]


def parse_actions(script: str | list[str]) -> list[int]:
  """Parses an action script (``"G,R,R,D"``, ``"GRRD"`` or a list) into indices.

  Args:
    script: comma-separated letters, a string of letters, or a list of letters.

  Returns:
    The action indices, in order.

  Raises:
    ValueError: naming the first unknown letter and its position, or when the
      script is empty.
  """
  if isinstance(script, str):
    letters = [s.strip() for s in script.split(",")] if "," in script else list(script.strip())
  else:
    letters = [str(s).strip() for s in script]
  letters = [s for s in letters if s]
  if not letters:
    raise ValueError("empty action script: give letters from " + " ".join(ACTIONS))
  indices = []
  for pos, letter in enumerate(letters):
    key = letter.upper()
    if key not in ACTION_INDEX:
      raise ValueError(
          f"unknown action {letter!r} at position {pos} of the script; "
          f"valid actions are {' '.join(ACTIONS)}"
      )
    indices.append(ACTION_INDEX[key])
  return indices


def one_hot(indices, num: int = NUM_ACTIONS, dtype=np.float32) -> np.ndarray:
  """NumPy one-hot of integer indices along a new last axis."""
  indices = np.asarray(indices)
  return (indices[..., None] == np.arange(num)).astype(dtype)


def acss_state(label, action):
  """ACSS state of a pixel with segmentation ``label`` under ``action``.

  Works on NumPy and JAX arrays alike (only comparisons and ``where``).
  BG pixels map to ACSS BG, RA pixels to ACSS RA, FG pixels to FG-<action>.
  """
  xp = _array_module(label)
  return xp.where(label == FG, FG_OFFSET + action, xp.where(label == RA, 1, 0))


def _array_module(x):
  if type(x).__module__.startswith("jax"):
    import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
    return jnp
  return np
