"""The assistant's decoding rules: every list a user sees is decoded with ``RULES``.

``Assistant``'s defaults, what ``streaming.StreamInference`` and the window path
(``assistant.predict_and_decode``) decode with, and so what the benchmarks time
and the experiments measure.  A module of its own so that the inference
(``assist.streaming``) and the assistant both read it without importing each
other; ``assistant`` re-exports every name.
"""

from __future__ import annotations

from sats_jax import decode as dec
from sats_jax.actions import ACTION_INDEX
from sats_jax.assist import calibration as CAL

# The list's rows are the k most probable distinct next-three-action prefixes (``DecodeConfig.distinct_steps``),
# each with its most probable continuation: rows that only repeat the top row's first steps with another run
# length give way to other next moves.
DISTINCT_STEPS = CAL.PREFIX_STEPS
# The list's fork threshold: below the paper's 0.1, so that the less likely next moves (a run that ends one step
# sooner or later) survive to compete for the distinct rows (calibration.json's prefix coverage measures it).
LIST_EPS = 0.02
DROP = ACTION_INDEX["D"]
RULES = dec.DecodeConfig(k=5, eps=LIST_EPS, fork_at="segment", stop_at=DROP, distinct_steps=DISTINCT_STEPS)
