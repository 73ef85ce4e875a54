"""Evaluation of N on held-out windows: future-action accuracy per step, ACSS pixel accuracy, FG Dice.

``eval_step_fn`` returns one batch's SUMS (so batches of any padding add up
exactly); ``evaluate`` runs it over evenly spaced held-out windows and turns
the sums into these metrics:

* ``loss``, ``action_loss``, ``transition_loss``: the training loss (eq. 5) on
  the held-out windows.
* ``action_accuracy`` and ``action_accuracy_per_step`` [L]: argmax of the future
  action logits vs the ground truth, over valid steps (None for a step that no
  evaluated window reaches before its episode ends).
* ``transition_accuracy``: one step, teacher forced: from the ground-truth
  previous state of each pixel, is the most likely next state the true one?
* ``acss_pixel_accuracy`` and ``..._per_step`` [L]: free running, as the decoder
  sees it without forking: each pixel's state distribution starts at the one-hot
  of ``init_state`` and is pushed through the predicted transitions,
  ``p_j = p_{j-1} @ softmax(T_j)``; the argmax of ``p_j`` vs ``future_states[j]``.
* ``fg_dice``: Dice of the FG masks, predicted ``sum_{FG-*} p_j > 0.5`` (the
  decoder's threshold) vs ground truth ``future_states[j] >= FG-G``, pooled over
  all pixels of all valid steps (a step with no FG on either side adds nothing).
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from sats_jax.actions import FG_OFFSET
from sats_jax.model import input_pipeline as I
from sats_jax.model import losses
from sats_jax.model.configs import ModelConfig
from sats_jax.model.network import SatsNetwork, transition_probs

FG_THRESHOLD = 0.5  # the decoder's fg_threshold (sats_jax.decode is downstream: not imported)


def rollout_marginals(transition_logits, init_state):
  """Per-pixel state distributions after each transition, without forking.

  Args:
    transition_logits: [B, L, H, W, S, S].
    init_state: [B, H, W] int, the current ACSS state.

  Returns:
    [B, L, H, W, S] float32: ``p_j = p_{j-1} @ softmax(T_j)`` per pixel, ``p_{-1}`` one-hot.
  """
  num_states = transition_logits.shape[-1]
  p0 = jax.nn.one_hot(init_state, num_states, dtype=jnp.float32)

  def step(p, logits_j):
    p = jnp.einsum("bhws,bhwst->bhwt", p, transition_probs(logits_j))
    return p, p

  _, marginals = jax.lax.scan(step, p0, jnp.moveaxis(transition_logits, 1, 0))
  return jnp.moveaxis(marginals, 0, 1)


def eval_step_fn(config: ModelConfig, action_weight: float = 1.0, fg_weight: float = 1.0) -> Callable:
  """``eval_step(params, batch) -> sums`` (pure; jit it).  ``batch`` may carry ``weight`` [B]."""
  model = SatsNetwork(config)

  def eval_step(params, batch):
    action_logits, transition_logits = jax.vmap(model.apply, in_axes=(None, 0, 0))(
        {"params": params}, batch["obs_frames"], batch["obs_actions"])
    terms = losses.per_step_losses(action_logits, transition_logits, batch, fg_weight)
    mask = losses.step_mask(batch)                                          # [B, L]
    marginals = rollout_marginals(transition_logits, batch["init_state"])  # [B, L, H, W, S]
    truth = batch["future_states"]
    pixel_hit = jnp.mean((jnp.argmax(marginals, -1) == truth).astype(jnp.float32), axis=(-2, -1))
    pred_fg = jnp.sum(marginals[..., FG_OFFSET:], -1) > FG_THRESHOLD
    true_fg = truth >= FG_OFFSET
    pixel_mask = mask[:, :, None, None]
    per_step = lambda x: jnp.sum(x * mask, axis=0)
    return {
        "steps": per_step(jnp.ones_like(mask)),
        "action_loss": per_step(terms["action_loss"]),
        "transition_loss": per_step(terms["transition_loss"]),
        "action_hits": per_step(terms["action_hit"]),
        "transition_hits": per_step(terms["transition_hit"]),
        "switch_hits": jnp.sum(terms["switch_hit"] * mask),
        "switch_pixels": jnp.sum(terms["switch_pixels"] * mask),
        "pixel_hits": per_step(pixel_hit),
        "fg_intersection": jnp.sum(pixel_mask * (pred_fg & true_fg)),
        "fg_predicted": jnp.sum(pixel_mask * pred_fg),
        "fg_true": jnp.sum(pixel_mask * true_fg),
        "examples": jnp.sum(batch["weight"]) if "weight" in batch else jnp.float32(mask.shape[0]),
    }

  return eval_step


def eval_ids(size: int, max_examples: int, batch_size: int) -> list[tuple[np.ndarray, np.ndarray]]:
  """Evenly spaced window ids in batches of ``batch_size``: [(ids [B] int32, weight [B] float32)].

  The last batch is padded with window 0 at weight 0, so every batch has one shape.
  """
  if size <= max_examples:
    chosen = np.arange(size)
  else:
    chosen = np.unique(np.round(np.linspace(0, size - 1, max_examples)).astype(np.int64))
  out = []
  for start in range(0, len(chosen), batch_size):
    ids = chosen[start:start + batch_size]
    weight = np.ones(batch_size, np.float32)
    weight[len(ids):] = 0.0
    out.append((np.pad(ids, (0, batch_size - len(ids))).astype(np.int32), weight))
  return out


def summarize(sums: dict, action_weight: float = 1.0) -> dict:
  """Totals of ``eval_step`` sums -> the metrics (floats; per-step ones as lists)."""
  sums = {k: np.asarray(v, np.float64) for k, v in sums.items()}
  steps = sums["steps"]
  total = max(steps.sum(), 1.0)
  per_step = lambda x: [float(h / n) if n > 0 else None for h, n in zip(x, steps)]  # None: no valid window
  action_loss = sums["action_loss"].sum() / total
  transition_loss = sums["transition_loss"].sum() / total
  fg_den = sums["fg_predicted"] + sums["fg_true"]
  return {
      "loss": float(action_weight * action_loss + transition_loss),
      "action_loss": float(action_loss),
      "transition_loss": float(transition_loss),
      "action_accuracy": float(sums["action_hits"].sum() / total),
      "action_accuracy_per_step": per_step(sums["action_hits"]),
      "transition_accuracy": float(sums["transition_hits"].sum() / total),
      # FG pixels whose state switches (junctions, drops): the rows the decoder forks on.
      "fg_switch_accuracy": (float(sums["switch_hits"] / sums["switch_pixels"])
                             if "switch_hits" in sums and sums["switch_pixels"] > 0 else None),
      "acss_pixel_accuracy": float(sums["pixel_hits"].sum() / total),
      "acss_pixel_accuracy_per_step": per_step(sums["pixel_hits"]),
      "fg_dice": float(2.0 * sums["fg_intersection"] / fg_den) if fg_den > 0 else 1.0,
      "examples": int(round(float(sums["examples"]))),
      "valid_steps": int(round(float(steps.sum()))),
  }


def evaluate(eval_step: Callable, fetch: Callable, params, arrays, size: int, batch_size: int,
             max_examples: int, action_weight: float = 1.0) -> dict:
  """Runs ``eval_step`` over held-out windows and summarises.

  Args:
    eval_step: jitted ``eval_step_fn``.
    fetch: jitted ``(arrays, ids, weight) -> batch`` (batch sharded like training).
    params: the model params.
    arrays: the held-out source's arrays, on the devices.
    size: the held-out source's number of windows.
    batch_size: windows per call.
    max_examples: at most this many windows, evenly spaced.
    action_weight: lambda, for the reported loss.

  Returns:
    The metrics of ``summarize``.
  """
  per_batch = [eval_step(params, fetch(arrays, ids, weight))
               for ids, weight in eval_ids(size, max_examples, batch_size)]
  per_batch = jax.device_get(per_batch)  # summed in float64 on the host: counts exceed 2**24
  totals = {k: np.sum([np.asarray(b[k], np.float64) for b in per_batch], axis=0) for k in per_batch[0]}
  return summarize(totals, action_weight)


def evaluate_folder(params, model_config: ModelConfig, data_dir, batch_size: int = 32,
                    max_examples: int = 4096) -> dict:
  """The metrics of ``summarize`` for ``params`` on every full window of a dataset folder, on one device.

  For a test set the model never trained on (e.g. ``sats generate --unseen
  --fixed-yaw``): all of its episodes count, not a held-out split.

  Args:
    params: the network's params.
    model_config: its ``ModelConfig`` (the frames must be of its size).
    data_dir: a dataset folder (``sats generate --out``).
    batch_size: windows per call (the last batch is padded at weight 0).
    max_examples: at most this many windows, evenly spaced.

  Returns:
    ``summarize``'s metrics, plus ``windows`` (the folder's full windows).
  """
  source = I.folder_source(data_dir, model_config)
  arrays = jax.device_put(source.arrays)
  fetch = jax.jit(lambda arrays, ids, weight: {**source.gather(arrays, ids), "weight": weight})
  metrics = evaluate(_jitted_eval_step(model_config), fetch, params, arrays, source.size, batch_size, max_examples)
  return {**metrics, "windows": source.size}


@functools.lru_cache(maxsize=8)
def _jitted_eval_step(model_config: ModelConfig) -> Callable:
  """One compile per architecture for ``evaluate_folder`` (called once per test set)."""
  return jax.jit(eval_step_fn(model_config))
