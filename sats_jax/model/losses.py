"""The training loss of N (paper eqs. 1-5) and the per-batch metrics computed beside it.

For future step j of an example (eq. 4), with lambda = ``action_weight``::

  L_f(j) = lambda * SCE(a_j, a_hat_j) + L_t(j)
  L_t(j) = mean over pixels (h, w) of -log softmax(T_hat[j, h, w, s_prev, :])[s_next]

where ``s_prev = state_{j-1}[h, w]`` (``state_{-1} = init_state``) and ``s_next =
state_j[h, w]`` are the ground-truth ACSS states (``transition_pairs``).  Eq. 3
averages the SCE over all m rows of each pixel's transition matrix, but the
ground truth has one row only: the row of the state the pixel is actually in.
The other S - 1 rows carry no target (nothing says where a pixel that is not
in state s would go from s), so the loss gathers the row of the GT previous
state per pixel and takes the cross-entropy against the GT next state; rows of
other states get no gradient.  The gather is a one-hot contraction over the
S "from" states (XLA fuses it: no second [L, H, W, S, S] copy is made), and the
softmax runs on the gathered S logits only, in float32.

FG weighting (beyond the paper, ``fg_weight``).  The pixels that carry the
plan are the FG ones: a few percent of the image at 32x32, and the rows that
switch state (FG-R -> FG-F at a junction, FG-F -> FG-D at the drop) are a
few percent of those.  Under eq. 3's plain pixel mean a model can reach a
low loss with FG rows that always say "stay" (seen: 0.9 stay at every step,
the action head right at the junction, the decoder one step late there).  So
a pixel whose GT previous state is FG (its loss trains an FG row) may weigh
``fg_weight`` times a BG/RA pixel in each step's mean (``sum(w * ce) /
sum(w)``); ``fg_weight = 1`` is eq. 3 exactly.  The weight depends on the
row only, never on the target, so no row's conditional distribution is
biased: weighting by the next state too (BG -> FG at 20x) made BG rows
over-predict FG (held-out FG Dice 0.78 -> 0.58 on gm).

Eq. 5 averages L_f over the L steps; steps past the end of an episode
(``future_valid`` False) carry no loss, so the batch loss is the mean of L_f
over the valid (example, step) pairs of the whole batch (``weight`` [B], if the
batch has it, scales each example: 0 for the padding of an evaluation batch).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from sats_jax.actions import FG_OFFSET
from sats_jax.data import windows as W


def transition_pairs(batch: dict):
  """(prev_states, next_states), both [..., L, H, W] int32, from a batch dict.

  The one place the model couples to ``sats_jax.data.windows``'s convention
  (transition j goes from state_{j-1} to state_j, state_{-1} = init_state).
  """
  fields = {name: batch.get(name) for name in W.Windows._fields}
  return W.transition_pairs(W.Windows(**fields))


def gather_rows(transition_logits, prev_states):
  """The logits row of each pixel's previous state.

  Args:
    transition_logits: [..., H, W, S, S] (any float dtype).
    prev_states: [..., H, W] int, the "from" state of each pixel.

  Returns:
    [..., H, W, S] float32: ``transition_logits[..., prev_states, :]``.
  """
  num_states = transition_logits.shape[-1]
  pick = jax.nn.one_hot(prev_states, num_states, dtype=transition_logits.dtype)
  rows = jnp.sum(transition_logits * pick[..., :, None], axis=-2)
  return rows.astype(jnp.float32)


def pixel_weights(prev_states, fg_weight):
  """[..., H, W] float32: ``fg_weight`` where the GT previous state is FG (an FG row is trained), else 1."""
  return jnp.where(prev_states >= FG_OFFSET, jnp.float32(fg_weight), jnp.float32(1.0))


def per_step_losses(action_logits, transition_logits, batch: dict, fg_weight: float = 1.0):
  """Unmasked per-step losses and hits.

  Args:
    action_logits: [B, L, A].
    transition_logits: [B, L, H, W, S, S].
    batch: ``future_actions`` [B, L], ``init_state`` [B, H, W], ``future_states`` [B, L, H, W].
    fg_weight: weight of an FG pixel in the transition loss's pixel mean (1: eq. 3).

  Returns:
    dict of [B, L] float32: ``action_loss`` (SCE), ``transition_loss`` (eq. 3 with the
    GT row, averaged over pixels, weighted by ``pixel_weights``), ``action_hit``
    (argmax == GT), ``transition_hit`` (share of pixels whose GT-row argmax is
    the GT next state), and for the FG pixels whose state switches (FG-a ->
    FG-b, b != a: the junctions and drops the decoder forks on)
    ``switch_hit`` (their count of GT-row argmax hits) and ``switch_pixels``.
  """
  prev_states, next_states = transition_pairs(batch)
  rows = gather_rows(transition_logits, prev_states)                      # [B, L, H, W, S]
  pixel_ce = optax.softmax_cross_entropy_with_integer_labels(rows, next_states)
  weight = pixel_weights(prev_states, fg_weight)
  future_actions = batch["future_actions"]
  action_logits = action_logits.astype(jnp.float32)
  hit = (jnp.argmax(rows, -1) == next_states).astype(jnp.float32)
  switch = ((prev_states >= FG_OFFSET) & (next_states >= FG_OFFSET) & (prev_states != next_states)
            ).astype(jnp.float32)
  return {
      "action_loss": optax.softmax_cross_entropy_with_integer_labels(action_logits, future_actions),
      "transition_loss": jnp.sum(weight * pixel_ce, axis=(-2, -1)) / jnp.sum(weight, axis=(-2, -1)),
      "action_hit": (jnp.argmax(action_logits, -1) == future_actions).astype(jnp.float32),
      "transition_hit": jnp.mean(hit, axis=(-2, -1)),
      "switch_hit": jnp.sum(hit * switch, axis=(-2, -1)),
      "switch_pixels": jnp.sum(switch, axis=(-2, -1)),
  }


def step_mask(batch: dict):
  """[B, L] float32: future_valid, times the per-example ``weight`` when the batch has one."""
  mask = batch["future_valid"].astype(jnp.float32)
  if "weight" in batch:
    mask = mask * batch["weight"].astype(jnp.float32)[:, None]
  return mask


def loss_and_metrics(action_logits, transition_logits, batch: dict, action_weight: float = 1.0,
                     fg_weight: float = 1.0):
  """Eq. 5 over a batch, masked by ``future_valid``.

  Args:
    action_logits: [B, L, A] future action logits.
    transition_logits: [B, L, H, W, S, S] transition logits.
    batch: the training batch dict (``Windows`` fields with a leading [B]).
    action_weight: lambda of eq. 4.
    fg_weight: an FG pixel's weight in the transition loss (``pixel_weights``; 1: eq. 3).

  Returns:
    ``(loss, metrics)``: the scalar float32 loss and a dict of float32 scalars
    ``loss``, ``action_loss``, ``transition_loss``, ``action_accuracy``,
    ``transition_accuracy`` (means over the valid steps), ``switch_accuracy``
    (over the switching FG pixels of the valid steps) and ``valid_steps``.
  """
  terms = per_step_losses(action_logits, transition_logits, batch, fg_weight)
  mask = step_mask(batch)
  count = jnp.sum(mask)
  mean = lambda x: jnp.sum(x * mask) / jnp.maximum(count, 1.0)
  action_loss, transition_loss = mean(terms["action_loss"]), mean(terms["transition_loss"])
  loss = action_weight * action_loss + transition_loss
  metrics = {
      "loss": loss,
      "action_loss": action_loss,
      "transition_loss": transition_loss,
      "action_accuracy": mean(terms["action_hit"]),
      "transition_accuracy": mean(terms["transition_hit"]),
      "switch_accuracy": jnp.sum(terms["switch_hit"] * mask) / jnp.maximum(jnp.sum(terms["switch_pixels"] * mask), 1.0),
      "valid_steps": count,
  }
  return loss, metrics
