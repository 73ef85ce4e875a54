"""One assistant call: what the product shows is what the benchmarks time and the experiments measure.

The assistant predicts through one inference object (``assistant.open_inference``:
``StreamInference`` for a model, else ``WindowInference``, whose window call is
``assistant.predict_and_decode``) with ``assistant.RULES``; the console's
warm-up compiles that object, ``cpu_latency.py``, ``throughput.py`` and
``scalability.py`` time it (``assistant.steady_call``), and ``sats suggest``
(one window read from a dataset) makes the window call, instead of rebuilding
the prediction and the decoder's options by hand (which had left ``stop_at=D``
and the distinct next moves out of two of them).
"""

import re
from pathlib import Path

import numpy as np

from sats_jax import decode as dec
from sats_jax.assist import assistant as AS

from test_robot_mission import PersistPredictor

ROOT = Path(__file__).resolve().parent.parent
# each caller and the name of the call it makes
CALLERS = {"sats_jax/assist/assistant.py": "open_inference(", "sats_jax/console/session.py": "assistant.warm_up()",
           "sats_jax/assist/suggest.py": "predict_and_decode(", "benchmarks/cpu_latency.py": "steady_call(",
           "experiments/throughput.py": "steady_call(", "experiments/scalability.py": "steady_call("}


def test_the_rules_are_the_assistants_defaults():
  a = AS.Assistant([object()], PersistPredictor())
  assert a.decode_config == AS.RULES
  assert (AS.RULES.fork_at, AS.RULES.stop_at, AS.RULES.eps, AS.RULES.distinct_steps) == (
      "segment", AS.DROP, AS.LIST_EPS, AS.DISTINCT_STEPS)


def test_predict_and_decode_is_the_prediction_then_its_decode():
  predictor = PersistPredictor()
  c, (h, w) = predictor.context, predictor.image_size
  rng = np.random.default_rng(0)
  frames = rng.integers(0, 256, (2, c, h, w, 3), dtype=np.uint8)
  actions = np.array([[0, 4, 4], [0, 1, 1]], np.int32)
  segs = np.zeros((2, h, w), np.uint8)
  segs[:, 5:8, 5:8] = 2
  got, prediction = AS.predict_and_decode(predictor, frames, actions, segs)
  want = dec.decode_batch(prediction.transitions, prediction.init_states, AS.RULES)
  np.testing.assert_array_equal(got.actions, want.actions)
  np.testing.assert_array_equal(got.probs, want.probs)
  assert got.actions.shape[:2] == (2, AS.RULES.k)


def test_no_caller_rebuilds_the_call_by_hand():
  hand_built = re.compile(r"decode_batch\([^)]*\b(k|eps|fork_at|stop_at|distinct_steps)=")
  for path, call in CALLERS.items():
    text = (ROOT / path).read_text()
    assert call in text, f"{path} does not make the assistant's call ({call})"
    assert not hand_built.search(text), f"{path} decodes with options of its own, not the assistant's rules"
  assert "eps=0.1" not in (ROOT / "benchmarks/cpu_latency.py").read_text()
