"""Transitions -> suggestions: the fork/beam decoder, its reference and its images.

The decoder turns the model's per-pixel ACSS transition rows ``transitions [L,
H, W, S, S]`` and the current per-pixel state ``init_states [H, W, S]`` into the
``k`` most probable futures (``Suggestions``).  It is the paper's heuristic
(section III-D) with every rule made exact:

1. Likelihood image and segment.  A branch's FG likelihood image is
   ``P(FG)`` of its per-pixel distribution (the sum of the FG-* states).  Its
   FG segment is the mask ``P(FG) > fg_threshold`` (0.5), all blobs together
   (the reference finds them with OpenCV's connected components); its centroid
   is the ``P(FG)``-weighted centroid of the mask, (row, col).  A frame with no
   FG keeps the previous centroid; the current frame's default is the image
   centre ``((H-1)/2, (W-1)/2)``.
2. Fork row.  At step ``j`` a branch reads the transition row of its FG state at
   its current centroid's pixel (rounded half up, clipped):
   ``transitions[j, r, c, FG-s]``.  For step 0 the object's state is the
   current frame's FG mass per state, normalised (uniform when there is no FG),
   and the row is that mixture of FG rows.  The fork distribution is the row's
   FG columns renormalised ("which action affects the object next, given it
   stays an object"); a row without FG mass ends the branch.  A frame with no
   FG still forks, at the previous centroid.
2b. ``fork_at="segment"`` (the assistant's default, beyond the paper): the fork
   row is instead the P(FG)-weighted mean of the FG-s rows over the segment
   (at step 0: each pixel's FG rows mixed by its FG states, weighted by its
   FG mass); an empty segment falls back to the centroid's row.  With several
   FG objects the centroid can fall between them, on pixels whose FG rows the
   network never learned.
3. Fork.  A branch forks to every action ``a`` whose fork probability exceeds
   ``eps`` (strictly); the child's probability is the parent's times it.  With
   ``eps = 0`` the children's probabilities sum to the parent's (Markov).
3b. ``stop_at=a`` (the assistant passes D, beyond the paper): a branch whose
   last action is ``a`` has ended; it forks only to ``a`` again, with
   probability 1, so its probability stays that of its actions up to ``a``
   and its later actions read ``a``.  A suggestion is run up to its first
   drop, so this ranks it by what it would run.  None (default): the paper.
4. Propagation.  ``q = sum_s p(s) transitions[j, h, w, s, :]`` per pixel; the
   child for action ``a`` conditions every pixel independently on "not FG-b for
   any b != a": ``p' = (q_BG, q_RA, q_FG-a) / Z``, and ``p' = FG-a`` where
   ``Z = 0``.  So a branch's FG mass always sits in FG-<its last action>, and
   the branch's images show the object moving the way its actions say.
5. Beam.  After each step, for each FG state (the branch's last action), the
   ``beam_per_state`` (default ``k``) best branches are kept: probability
   descending, ties to the lexicographically smaller action sequence (in G F
   B L R D P N order).  The result is the ``k`` best of the last beam by the
   same order.  When the FG rows are the same at every pixel this is exact
   (``brute_force_topk``); when every step's surviving branches fit in the
   beam it equals the exhaustive fork of the paper.
6. Output.  ``actions[:, j]`` is the action of the FG state reached by
   ``transitions[j]``; ``images[:, j]`` and ``waypoints[:, j]`` are that frame's
   likelihood image and centroid.  Rows past the number of surviving branches
   are invalid: ``valid`` False, ``probs`` 0, ``actions`` -1, zero images and
   waypoints.

``decode`` (jitted, one robot; vmap it or call ``decode_batch``) takes the
options as one frozen ``DecodeConfig`` (or its fields as keywords), and
``decode_reference`` (NumPy + OpenCV) the same fields as keywords; both return
the same ``Suggestions``.  ``render_suggestions`` draws them as the paper's Fig. 9.
"""

from sats_jax.decode.suggestions import FG_THRESHOLD, INVALID_ACTION, Suggestions  # noqa: F401
from sats_jax.decode.suggestions import DecodeConfig  # noqa: F401
from sats_jax.decode.beam import (  # noqa: F401
    Beam, check_unroll, decode, decode_batch, decode_traced, default_plane_gather)
from sats_jax.decode.reference import brute_force_topk, decode_reference  # noqa: F401
from sats_jax.decode.render import (  # noqa: F401
    render_suggestions, save_suggestions_png, suggestions_to_json)
