"""The baseline HMM of section IV-E-2: actions observed, actions hidden, Viterbi to predict the next L.

The model.  Hidden states and observations are both the 8 actions G F B L R D
P N.  In the training data the hidden action of step t (what the operator
meant to do) is the issued command itself, so from the counts of the training
episodes:

* start ``pi[i] = (#episodes whose first action is i + a) / (#episodes + 8a)``;
* transition ``A[i, j] = (#(a_t = i, a_{t+1} = j) + a) / (#(a_t = i, any next) + 8a)``,
  consecutive steps inside one episode;
* emission ``B[i, o] = (#(hidden i, observed o) + a) / (#hidden i + 8a)``; the
  counts are diagonal (observed = hidden), so the smoothing is what makes it
  a noisy channel: a command is "misread" with probability a / (n_i + 8a);

with add-one (Laplace) smoothing ``a = 1`` on every count, so no probability
is zero and ``log`` is finite.

Prediction.  Given the last ``c`` observed commands ``o[t-c .. t-1]``, the
prediction of ``a[t .. t+L-1]`` is the hidden part of the single most likely
hidden path over ``c + L`` steps, found by Viterbi with the last ``L`` steps
unobserved (their emission factor is 1):

  argmax_h  pi[h_0] B[h_0, o_0] prod_{s=1}^{c-1} A[h_{s-1}, h_s] B[h_s, o_s]
            prod_{s=c}^{c+L-1} A[h_{s-1}, h_s]

and ``predict`` returns ``h[c .. c+L-1]``.  ``pi`` is used for the first
window step whether or not the window starts the episode (the paper's HMM
decodes the observed sequence as a sequence).  Ties go to the smallest action
index at every argmax (``np.argmax``), so the result is deterministic.
Everything is NumPy in log space and vectorised over a batch of windows.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Iterable

import numpy as np

from sats_jax.actions import NUM_ACTIONS

SMOOTHING = 1.0  # add-one (Laplace)


@dataclasses.dataclass(frozen=True)
class HMM:
  """Probabilities and the counts they came from."""
  start: np.ndarray              # [8] float64 pi
  transition: np.ndarray         # [8, 8] float64 A[i, j] = P(h_{t+1} = j | h_t = i)
  emission: np.ndarray           # [8, 8] float64 B[i, o] = P(o_t = o | h_t = i)
  start_counts: np.ndarray       # [8] int64
  transition_counts: np.ndarray  # [8, 8] int64
  emission_counts: np.ndarray    # [8, 8] int64
  smoothing: float = SMOOTHING


def _normalise(counts: np.ndarray, smoothing: float) -> np.ndarray:
  smoothed = counts.astype(np.float64) + smoothing
  total = smoothed.sum(-1, keepdims=True)
  return np.where(total > 0, smoothed / np.where(total > 0, total, 1.0), 1.0 / counts.shape[-1])


def fit(sequences: Iterable, smoothing: float = SMOOTHING) -> HMM:
  """Estimates the HMM from training episodes' action sequences.

  Args:
    sequences: action-index sequences (each [T] int, one episode).
    smoothing: pseudo-count added to every count (1: add-one).

  Returns:
    The ``HMM``.
  """
  start = np.zeros(NUM_ACTIONS, np.int64)
  trans = np.zeros((NUM_ACTIONS, NUM_ACTIONS), np.int64)
  emit = np.zeros((NUM_ACTIONS, NUM_ACTIONS), np.int64)
  for seq in sequences:
    seq = np.asarray(seq, np.int64).reshape(-1)
    if not seq.size:
      continue
    if seq.min() < 0 or seq.max() >= NUM_ACTIONS:
      raise ValueError(f"actions must be indices 0..{NUM_ACTIONS - 1}, got range [{seq.min()}, {seq.max()}]")
    start[seq[0]] += 1
    np.add.at(trans, (seq[:-1], seq[1:]), 1)
    np.add.at(emit, (seq, seq), 1)   # observed = hidden in the training data
  return HMM(start=_normalise(start, smoothing), transition=_normalise(trans, smoothing),
             emission=_normalise(emit, smoothing), start_counts=start, transition_counts=trans,
             emission_counts=emit, smoothing=float(smoothing))


def viterbi(hmm: HMM, observations, future: int = 0) -> np.ndarray:
  """Most likely hidden paths for windows of observations, extended ``future`` unobserved steps.

  Args:
    hmm: the model.
    observations: [N, c] (or [c]) int observed actions, c >= 1.
    future: unobserved steps appended (emission factor 1).

  Returns:
    [N, c + future] (or [c + future]) int32 hidden paths.
  """
  obs = np.asarray(observations, np.int64)
  single = obs.ndim == 1
  obs = obs[None] if single else obs
  n, c = obs.shape
  if c < 1:
    raise ValueError("viterbi needs at least one observation")
  log_a, log_b = np.log(hmm.transition), np.log(hmm.emission)
  score = np.log(hmm.start)[None] + log_b[:, obs[:, 0]].T          # [N, 8]
  back = []
  for s in range(1, c + future):
    cand = score[:, :, None] + log_a[None]                          # [N, from, to]
    best_from = np.argmax(cand, axis=1)                             # [N, 8]
    score = np.take_along_axis(cand, best_from[:, None, :], axis=1)[:, 0]
    if s < c:
      score = score + log_b[:, obs[:, s]].T
    back.append(best_from)
  path = np.zeros((n, c + future), np.int64)
  path[:, -1] = np.argmax(score, axis=1)
  for s in range(c + future - 1, 0, -1):
    path[:, s - 1] = np.take_along_axis(back[s - 1], path[:, s:s + 1], axis=1)[:, 0]
  path = path.astype(np.int32)
  return path[0] if single else path


def predict(hmm: HMM, observations, horizon: int) -> np.ndarray:
  """The next ``horizon`` actions after each window: the hidden tail of ``viterbi``.

  Args:
    hmm: the model.
    observations: [N, c] (or [c]) int the last c observed actions.
    horizon: L.

  Returns:
    [N, L] (or [L]) int32.
  """
  path = viterbi(hmm, observations, horizon)
  return path[..., -horizon:] if horizon else path[..., :0]


def path_log_prob(hmm: HMM, observations, path) -> float:
  """log P(hidden path, observations) with the tail of ``path`` past the observations unobserved."""
  obs, path = np.asarray(observations).reshape(-1), np.asarray(path).reshape(-1)
  lp = np.log(hmm.start[path[0]])
  for s, h in enumerate(path):
    if s:
      lp += np.log(hmm.transition[path[s - 1], h])
    if s < len(obs):
      lp += np.log(hmm.emission[h, obs[s]])
  return float(lp)


def brute_force(hmm: HMM, observations, future: int = 0) -> np.ndarray:
  """The most likely path by enumerating all 8^(c + future) (tests only; tiny c + future)."""
  obs = np.asarray(observations).reshape(-1)
  best, best_lp = None, -np.inf
  for path in itertools.product(range(NUM_ACTIONS), repeat=len(obs) + future):
    lp = path_log_prob(hmm, obs, path)
    if lp > best_lp:
      best, best_lp = path, lp
  return np.asarray(best, np.int32)


def windows_of(actions, context: int, horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """Every window of one episode, as in ``sats_jax.data.windows`` (``c <= t <= T - 1``).

  Args:
    actions: [T] int the episode's actions.
    context: c.
    horizon: L.

  Returns:
    ``(observed [N, c], future [N, L], valid [N, L])``; ``future`` repeats
    the last action past the end (where ``valid`` is False).
  """
  a = np.asarray(actions, np.int64).reshape(-1)
  big_t = len(a)
  obs, fut, val = [], [], []
  for t in range(context, big_t):
    steps = np.arange(t, t + horizon)
    obs.append(a[t - context:t])
    fut.append(a[np.minimum(steps, big_t - 1)])
    val.append(steps <= big_t - 1)
  if not obs:
    return (np.zeros((0, context), np.int32), np.zeros((0, horizon), np.int32), np.zeros((0, horizon), bool))
  return np.asarray(obs, np.int32), np.asarray(fut, np.int32), np.asarray(val, bool)
