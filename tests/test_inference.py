"""The assistant's inference: ``StreamInference`` (each frame encoded once) suggests what the window path does.

``assistant.WindowInference`` keeps each robot's last c (frame, action) pairs
and runs ``predict_and_decode`` on the padded windows: the oracle.
``streaming.StreamInference``, what ``Assistant`` predicts through for a
``ModelPredictor``, must return the same suggestions for any order of pushes,
resets and requests (several pushes queued between two requests, robots asked
for in any subset, cold starts), in one program or two.  A tiny network with
random params scaled up (so its outputs are far from uniform); float32.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from sats_jax import decode as dec
from sats_jax.assist import assistant as AS
from sats_jax.assist import predictor as PR
from sats_jax.assist import streaming as ST
from sats_jax.model import network as N

from test_incremental import TINY, _assert_same_suggestions, _episode
from test_robot_mission import PersistPredictor

RULES = dec.DecodeConfig.of(AS.RULES, eps=0.1)
ROBOTS = 3


@pytest.fixture(scope="module")
def params():
  return jax.tree.map(lambda x: 4.0 * x, N.init_params(TINY, jax.random.key(1)))


def _schedule(seed: int, calls: int):
  """Per call: the robots reset before it, how many pushes each robot makes before it, and the rows asked for."""
  rng = np.random.default_rng(seed)
  out = []
  for t in range(calls):
    resets = [i for i in range(ROBOTS) if t == 0 or rng.random() < 0.15]
    pushes = [int(rng.choice([0, 1, 1, 1, 2, 4])) for _ in range(ROBOTS)]
    out.append((resets, pushes, rng.random(ROBOTS) < 0.7))
  return out


def _run(inference, min_context, episodes, seed, calls=9):
  """Drives ``inference`` through a schedule; returns every call's host outputs (suggestions, action_probs)."""
  frames, actions, segs = episodes
  step = np.zeros(ROBOTS, int)        # each robot's position in its episode
  pushed = np.zeros(ROBOTS, int)      # pushes of its current task
  results = []
  for resets, pushes, asked in _schedule(seed, calls):
    for i in resets:
      inference.reset(i)
      pushed[i] = 0
    for i, n in enumerate(pushes):
      for _ in range(n):
        inference.push(i, frames[i, step[i]], int(actions[i, step[i]]))
        step[i] += 1
        pushed[i] += 1
    rows = [i for i in range(ROBOTS) if asked[i] and pushed[i] >= min_context]
    if not rows:
      continue
    # the current frame: the next one of the episode; the labels: of the frame pushed last (else the current)
    current = [frames[i, step[i]] for i in rows]
    labels = [segs[i, step[i] - 1] if pushed[i] else segs[i, step[i]] for i in rows]
    results.append((rows, jax.device_get(inference.suggest(rows, current, labels))))
  return results


def _episodes(steps=40):
  parts = [_episode(100 + i, steps) for i in range(ROBOTS)]
  return tuple(np.stack([p[k] for p in parts]) for k in range(3))


@pytest.mark.parametrize("min_context,split", [(0, True), (1, False), (TINY.c, True), (TINY.c, False)])
def test_stream_inference_suggests_what_the_window_path_suggests(params, min_context, split):
  predictor = PR.ModelPredictor(params, TINY, min_context=min_context)
  episodes = _episodes()
  stream = ST.StreamInference(params, TINY, ROBOTS, RULES, min_context=min_context, split=split)
  assert stream.split is split
  got = _run(stream, min_context, episodes, seed=min_context)
  want = _run(AS.WindowInference(predictor, ROBOTS, RULES), min_context, episodes, seed=min_context)
  assert len(got) == len(want) >= 4
  valid = 0
  for (rows, (s_got, p_got)), (rows_want, (s_want, p_want)) in zip(got, want):
    assert rows == rows_want
    assert s_got.actions.shape[:2] == (len(rows), RULES.k)
    _assert_same_suggestions(s_got, s_want)
    np.testing.assert_allclose(p_got, p_want, rtol=1e-5, atol=1e-5)
    valid += int(s_got.valid.sum())
  assert valid > 0


def test_a_cold_start_predicts_from_the_current_frame_in_every_slot(params):
  """min_context 0, nothing pushed: the window is the current frame c times with NO_ACTION (pad_window)."""
  frames, _, segs = _episode(7, 2)
  stream = ST.StreamInference(params, TINY, 2, RULES, min_context=0)
  predictor = PR.ModelPredictor(params, TINY, min_context=0)
  got, probs = jax.device_get(stream.suggest([1], frames[None, 0], segs[None, 0]))
  window = PR.pad_window(None, [], TINY.c, first_frame=frames[0])
  want, prediction = AS.predict_and_decode(predictor, window[0][None], window[1][None], segs[None, 0], RULES)
  _assert_same_suggestions(got, jax.device_get(want))
  np.testing.assert_allclose(probs, prediction.action_probs, rtol=1e-5, atol=1e-5)


def test_suggest_refuses_robots_below_min_context(params):
  frames, actions, segs = _episode(3, 2)
  stream = ST.StreamInference(params, TINY, 2, RULES)      # min_context: c
  stream.push(0, frames[0], int(actions[0]))
  with pytest.raises(ValueError, match=r"robots \[0, 1\] have fewer than min_context=3"):
    stream.suggest([0, 1], frames[:2], segs[:2])
  with pytest.raises(ValueError, match="at least one robot"):
    stream.suggest([], frames[:0], segs[:0])
  with pytest.raises(ValueError, match="at least one robot"):
    ST.StreamInference(params, TINY, 0, RULES)


def test_warm_up_compiles_without_changing_any_robot(params):
  frames, actions, segs = _episode(5, TINY.c + 1)
  stream = ST.StreamInference(params, TINY, 2, RULES)
  for t in range(TINY.c):
    stream.push(0, frames[t], int(actions[t]))
  before = jax.device_get(stream.suggest([0], frames[None, TINY.c], segs[None, TINY.c - 1]))
  stream.warm_up()
  after = jax.device_get(stream.suggest([0], frames[None, TINY.c], segs[None, TINY.c - 1]))
  _assert_same_suggestions(after[0], before[0])
  assert stream.pushed.tolist() == [TINY.c, 0]


def test_the_assistant_predicts_through_the_models_stream(params):
  model = PR.ModelPredictor(params, TINY, min_context=1)
  assistant = AS.Assistant([object(), object()], model)
  assert isinstance(assistant.inference, ST.StreamInference)
  assert assistant.inference.min_context == 1 and assistant.inference.robots == 2
  # the assistant's rules, resolved for the impl (eps travels as an array)
  assert assistant.inference.decode == ST.StreamOptions(decode=assistant.decode_config).resolved().decode
  assert float(assistant.inference._eps) == pytest.approx(assistant.decode_config.eps)
  other = AS.Assistant([object()], PersistPredictor())     # a Predictor with no inference of its own
  assert isinstance(other.inference, AS.WindowInference)


def test_steady_call_is_one_push_then_every_robots_suggestions(params):
  frames, actions, segs = _episodes(TINY.c + 2)
  call = AS.steady_call(PR.ModelPredictor(params, TINY), frames[:2, :TINY.c + 1], actions[:2, :TINY.c + 1],
                        segs[:2, TINY.c], RULES)
  got, _ = jax.device_get(call())
  predictor = PR.ModelPredictor(params, TINY)
  want, _ = AS.predict_and_decode(predictor, frames[:2, 1:TINY.c + 1], actions[:2, 1:TINY.c + 1],
                                  segs[:2, TINY.c], RULES)
  _assert_same_suggestions(got, jax.device_get(want))
  with pytest.raises(ValueError, match=r"frames must be \[B, n, H, W, 3\]"):
    AS.steady_call(predictor, frames[0], actions[0], segs[0])
