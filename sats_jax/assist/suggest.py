"""``sats suggest``: the suggestion list a trained model gives at one moment of a stored episode.

Observed window: actions and frames ``t-c .. t-1`` of the episode; the current
ACSS state is the segmentation of frame ``t-1`` under action ``t-1`` (the
windowing convention).  For ``t < c`` (down to the model's ``min_context``;
0 for a cold-start model) the window is padded as in training
(``predictor.pad_window``; at t = 0 the state is frame 0's labels under
``START_ACTION``).  Decoded with the assistant's fork rule unless
``fork_at`` says otherwise, and as the assistant does, a suggestion ends at its
first drop (``stop_at=D``) and the rows are the most probable distinct
next-three-action prefixes (``assistant.DISTINCT_STEPS``).  The probabilities
are the model's calibrated ones (``assist.calibration``, its entry for the
dataset's name) when it has a calibration, and ``coverage`` cuts the list to
the conformal set; the decoder's numbers stay in ``probs_raw``,
``prefix_probs_raw`` and ``step_probs_raw``.  Each row's accept length n*
(``accept_steps``: the most steps whose shown P(first m right) >= the
confidence theta, 0.9) is computed as the assistant computes it, and
``handover`` says it in words (``ShownSuggestions.handover_text``).  Writes
``suggestions.json`` (the decoder's fields as lists, the probabilities shown and
raw, plus the ground-truth future actions) and ``suggestions.png`` (the Fig.
9-style list with the ground-truth future as its first row), atomically.
"""

from __future__ import annotations

import jax
import numpy as np

from sats_jax import actions as A
from sats_jax import fileio
from sats_jax.assist import calibration as CAL
from sats_jax.assist.assistant import LIST_EPS, RULES, ShownSuggestions, executable_actions, predict_and_decode
from sats_jax.assist.predictor import load_predictor, pad_window
from sats_jax.data import store
from sats_jax.decode import DecodeConfig, render_suggestions, suggestions_to_json


def suggest(checkpoint, data_dir, episode: int, t: int, out, k: int = 5, eps: float | None = None,
            force: bool = False, fork_at: str = "segment", coverage: float | None = None,
            confidence: float = CAL.CONFIDENCE) -> dict:
  """Predicts and decodes at step ``t`` of ``episode``; writes the JSON and PNG into ``out``.

  ``coverage``: show the fewest suggestions that hold the next intended sequence with this
  probability (needs the model's calibration); None: the top ``k``.  ``confidence``: theta
  of each row's accept length n*.

  Returns:
    The JSON dict written.

  Raises:
    ValueError: an episode or step out of range, or a dataset whose image size
      is not the model's (the message says which range is valid).
  """
  predictor = load_predictor(checkpoint)
  dataset = store.load_dataset(data_dir)
  calibration = CAL.load_calibration(checkpoint, dataset.name)
  if not 0 <= episode < len(dataset):
    raise ValueError(f"--episode must be in [0, {len(dataset) - 1}], got {episode}")
  if tuple(dataset.image_size) != tuple(predictor.image_size):
    raise ValueError(f"the dataset's images are {tuple(dataset.image_size)} but the model takes "
                     f"{tuple(predictor.image_size)}: use data generated with --image-size {predictor.image_size[0]}")
  ep = dataset.episode(episode)
  c, horizon = predictor.context, predictor.horizon
  n = len(ep["actions"])
  first = min(c, int(getattr(predictor, "min_context", c)))
  if not first <= t <= n - 1:
    raise ValueError(f"--t must be in [{first}, {n - 1}] for episode {episode} (T={n}, c={c}, the model's "
                     f"min_context {first}), got {t}")
  actions = np.asarray(ep["actions"], np.int32)
  frames, window = pad_window(ep["rgb"][max(t - c, 0):t], actions[max(t - c, 0):t], c, first_frame=ep["rgb"][0])
  eps = LIST_EPS if eps is None else eps   # the assistant's list, which the calibration was fitted on
  decoded, pred = predict_and_decode(predictor, frames[None], window[None], ep["seg"][None, max(t - 1, 0)],
                                     DecodeConfig.of(RULES, k=k, eps=eps, fork_at=fork_at))
  raw = jax.device_get(jax.tree.map(lambda x: x[0], decoded))
  probs, prefix_probs, valid = CAL.shown_probabilities(calibration, raw.probs, raw.prefix_probs, raw.valid, coverage)
  executable = tuple(executable_actions(a) if v else np.zeros(0, np.int32) for a, v in zip(raw.actions, valid))
  steps_raw = CAL.executable_steps(raw.step_probs, executable)
  step_probs = CAL.shown_step_probs(calibration, steps_raw, valid)
  theta = CAL.check_confidence(confidence)
  shown = ShownSuggestions(
      robot=0, step=t, actions=raw.actions, probs=probs, valid=valid, images=raw.images, waypoints=raw.waypoints,
      action_probs=np.asarray(pred.action_probs[0]), executable=executable, frame=ep["rgb"][max(t - 1, 0)],
      probs_raw=raw.probs, prefix_probs=prefix_probs, prefix_probs_raw=raw.prefix_probs,
      calibrated=calibration is not None, coverage=coverage, step_probs=step_probs, step_probs_raw=steps_raw,
      accept_steps=CAL.accept_steps(step_probs, theta), confidence=theta)
  suggestions = shown.as_decoder_output()
  steps = min(horizon, n - t)
  truth_actions = actions[t:t + steps]
  truth_images = (np.asarray(ep["seg"][t:t + steps]) == A.FG).astype(np.float32)
  payload = {
      "episode": episode, "t": t, "sequence_type": ep["meta"]["sequence_type"], "k": k, "eps": eps,
      "fork_at": fork_at,
      **suggestions_to_json(suggestions, include_images=True, step_probs_raw=steps_raw,
                            accept_steps=shown.accept_steps),
      "confidence": theta,
      "handover": [shown.handover_text(i) if valid[i] else None for i in range(len(valid))],
      "prefix_probs": np.asarray(prefix_probs, np.float64).tolist(),
      "probs_raw": np.asarray(raw.probs, np.float64).tolist(),
      "prefix_probs_raw": np.asarray(raw.prefix_probs, np.float64).tolist(),
      "calibrated": calibration is not None, "coverage": coverage, "stop_at_drop": True,
      "actions_letters": ["".join(A.ACTIONS[a] for a in row if a >= 0) for row in np.asarray(suggestions.actions)],
      "ground_truth_actions": "".join(A.ACTIONS[a] for a in truth_actions),
  }
  image = render_suggestions(shown.frame, suggestions, ground_truth=(truth_actions, truth_images),
                             executable=[len(e) for e in executable], accept_steps=shown.accept_steps,
                             confidence=theta)
  with fileio.staged_dir(out, force=force) as tmp:
    fileio.write_json(tmp / "suggestions.json", payload)
    fileio.write_png(tmp / "suggestions.png", image)
  return payload
