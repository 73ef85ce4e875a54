"""Model-like decoder inputs made up in NumPy, for tests, benchmarks and demos.

The decoder knows nothing of the model, so it is tested and timed on
transitions that look like a trained model's: ``moving_blob`` is one object (a
smooth FG blob) that each action would move its own way, with the
probabilities of the next actions drawn per step and varying smoothly over the
image; ``shared_rows`` has the same FG rows at every pixel (the case in which
the beam decoder is exactly the top-k).
"""

from __future__ import annotations

import numpy as np

from sats_jax.decode.suggestions import (
    ACSS_BG, ACSS_RA, FG_OFFSET, IMAGE_DIRECTION, NUM_ACSS, NUM_ACTIONS)


def _gaussian(height, width, centre, sigma):
  rows, cols = np.indices((height, width), dtype=np.float64)
  return np.exp(-((rows - centre[0]) ** 2 + (cols - centre[1]) ** 2) / (2 * sigma ** 2))


def _smooth_noise(rng, height, width, num, scale):
  """``num`` smooth fields in [0, 1] (a few random Gaussian bumps each)."""
  fields = np.zeros((num, height, width))
  for n in range(num):
    for _ in range(3):
      centre = rng.uniform([0, 0], [height, width])
      fields[n] += rng.uniform(0.3, 1.0) * _gaussian(height, width, centre, scale)
  return fields / max(fields.max(), 1e-9)


def moving_blob(rng: np.random.Generator, *, length: int, height: int, width: int,
                concentration: float = 0.3, fork_rate: float = 1.0, mixing: float = 0.7,
                arm: bool = True) -> tuple[np.ndarray, np.ndarray]:
  """Transitions of one object that each action would move differently.

  Per step ``j`` a prior over the next actions is drawn from a Dirichlet of
  ``concentration`` (small: a few likely actions) or, with probability ``1 -
  fork_rate``, made decisive (0.9 on one action); each FG state's row of
  next actions mixes its own Dirichlet draw (weight ``mixing``) with the
  prior.  A BG pixel becomes FG-a where the blob would be after action a,
  an FG-s pixel stays FG (as FG-a, with the matrix's row s, modulated by a
  smooth field so that branches whose centroids differ read different rows)
  while it stays inside that blob, and turns BG otherwise.  The nominal path
  follows the most likely action.

  Args:
    rng: NumPy random generator.
    length: number of future steps L.
    height, width: image size.
    concentration: Dirichlet concentration of the action probabilities.
    fork_rate: fraction of the steps whose prior is not decisive.
    mixing: weight of each FG state's own row against the step's prior.
    arm: whether to put a static robotic-arm band at the top of the image.

  Returns:
    ``(transitions [L, H, W, S, S], init_states [H, W, S])``, float32.
  """
  sigma = max(1.0, min(height, width) / 8)
  shift = 0.6 * sigma
  centre = rng.uniform([0.35 * height, 0.35 * width], [0.65 * height, 0.65 * width])
  last = rng.integers(NUM_ACTIONS)
  fg0 = 0.95 * _gaussian(height, width, centre, sigma)
  ra0 = np.zeros((height, width))
  if arm:
    ra0[: max(1, height // 8)] = 0.9
    fg0 = fg0 * (1 - ra0)
  init = np.zeros((height, width, NUM_ACSS))
  init[..., ACSS_RA] = ra0
  init[..., FG_OFFSET + last] = fg0
  init[..., ACSS_BG] = 1 - ra0 - fg0

  transitions = np.zeros((length, height, width, NUM_ACSS, NUM_ACSS))
  for j in range(length):
    prior = rng.dirichlet(np.full(NUM_ACTIONS, concentration))
    if rng.uniform() >= fork_rate:  # a decisive step: one action, a little noise
      prior = 0.9 * np.eye(NUM_ACTIONS)[rng.integers(NUM_ACTIONS)] + 0.1 * prior
    rows = rng.dirichlet(np.full(NUM_ACTIONS, concentration), size=NUM_ACTIONS)
    matrix = mixing * rows + (1 - mixing) * prior
    noise = _smooth_noise(rng, height, width, NUM_ACTIONS, 2 * sigma)           # [A, H, W]
    blobs = np.stack([_gaussian(height, width, centre + shift * d, sigma) for d in IMAGE_DIRECTION])
    t = transitions[j]
    t[..., ACSS_BG, FG_OFFSET:] = 0.9 * (prior[:, None, None] * blobs).transpose(1, 2, 0)
    t[..., ACSS_BG, ACSS_RA] = 0.01
    t[..., ACSS_BG, ACSS_BG] = 1 - t[..., ACSS_BG, :].sum(-1)
    t[..., ACSS_RA, ACSS_RA] = 0.95
    t[..., ACSS_RA, ACSS_BG] = 0.05
    # Row s at a pixel: the next action's distribution (matrix row s, modulated
    # by the smooth fields), times whether the pixel stays inside that blob.
    choice = matrix[None, None] * (0.5 + noise.transpose(1, 2, 0))[:, :, None, :]  # [H, W, A, A]
    choice /= choice.sum(-1, keepdims=True)
    fg_rows = 0.98 * choice * blobs.transpose(1, 2, 0)[:, :, None, :]
    t[..., FG_OFFSET:, FG_OFFSET:] = fg_rows
    t[..., FG_OFFSET:, ACSS_RA] = 0.01
    t[..., FG_OFFSET:, ACSS_BG] = 1 - t[..., FG_OFFSET:, :].sum(-1)
    centre = np.clip(centre + shift * IMAGE_DIRECTION[np.argmax(prior)], 0, [height - 1, width - 1])
  return transitions.astype(np.float32), init.astype(np.float32)


def shared_rows(rng: np.random.Generator, *, length: int, height: int, width: int,
                concentration: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
  """Identity BG and RA rows, the same random FG rows at every pixel.

  The FG region then never moves and every branch reads the same rows, so
  the beam decoder's result is the brute-force top-k.  The current state is a
  random per-pixel distribution (a mixture of FG states).

  Returns:
    ``(transitions [L, H, W, S, S], init_states [H, W, S])``, float32.
  """
  transitions = np.zeros((length, height, width, NUM_ACSS, NUM_ACSS))
  transitions[..., ACSS_BG, ACSS_BG] = 1.0
  transitions[..., ACSS_RA, ACSS_RA] = 1.0
  fg = rng.dirichlet(np.full(NUM_ACSS, concentration), size=(length, NUM_ACTIONS))  # [L, A, S]
  transitions[..., FG_OFFSET:, :] = fg[:, None, None]
  init = rng.dirichlet(np.full(NUM_ACSS, 1.0), size=(height, width))
  return transitions.astype(np.float32), init.astype(np.float32)
