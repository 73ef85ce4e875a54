"""Calibration of the suggestion probabilities (beyond the paper): reliability diagram and ECE, before and after
temperature scaling of the transition logits.

  python experiments/calibration.py --checkpoint runs/gm_paper --data data/gm      # the model's own dataset
  python experiments/calibration.py --checkpoint runs/gm_paper --instances 10      # generates gm (CPU; --backend mjx)
  python experiments/calibration.py --quick                                       # CPU, < 1 min

Do the probabilities mean what they say?  Over held-out windows of a dataset
(``windows.split_episodes``' test side; full windows only: ``c`` observed
steps and all ``L`` future steps inside the episode), the top-``k``
suggestions of the decoder (k = 5, eps = 0.1, the assistant's) make the
events.  ``--event prefix`` (the default) asks what an operator asks before
accepting: will the next m actions (m = the simulated operator's
``match_steps``, 3) be these?  One event per distinct m-prefix among a
window's suggestions, with the summed probability of the suggestions that
share it (``metrics.prefix_events``).  ``--event exact``: suggestion i
"came true" when all its L actions are what the episode did next
(``metrics.suggestion_outcomes``); with L = 20 and run lengths drawn
N(10, 2) that almost never happens, so it measures little.  Events are binned by
probability (``metrics.reliability_bins``, 10 equal-width bins) and the
expected calibration error is the count-weighted mean gap between each bin's
share that came true and its mean probability.

The fix tried is one temperature T on the transition logits,
``softmax(logits / T)``, fitted on the training side of the split: the T of
a log-spaced grid (0.25 .. 4) with the smallest cross-entropy of the true
next state at every pixel whose true state is an FG state (the rows the
decoder multiplies into a sequence's probability).  That is a proper score
on a fixed set of events; the top-k events are not fixed (which sequences
make the top k moves with T) and the ECE alone rewards pushing every
probability to 0 when few suggestions come true.  Because the per-pixel
score need not carry over to the sequences the decoder composes from it,
the T with the smallest top-k ECE on the training side is tried too
(``temperature_ece``, ``ece_after_ece_fit``: fitted to the metric itself,
so read it beside the top-k mass).  If ``--data`` is the model's training
set with its seed, the training side is the paper's training split (and a
model fitted by cross-entropy there sits near T = 1 by construction);
otherwise it is a calibration set the model never saw.

A third fix needs no fit: divide each window's top-k probabilities by their
sum (``list_normalised``, ``ece_after_list_normalised``), i.e. read the list
as a distribution over the futures it shows.  With ``fork_at="segment"`` the
fork rows are means over the whole FG segment and spread their mass over
more branches, so the raw sequence probabilities are small (under-confident)
while the ranking improves.

Writes ``calibration.json`` (``ece_before``, ``ece_after``, ``temperature``,
``temperature_ece``, ``ece_after_ece_fit``, the bins of each, top-1 ECE, the
fit's curves), ``calibration.md`` and ``calibration_reliability.png``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402
from experiments import segmentation as SEG  # noqa: E402
from sats_jax.actions import FG_OFFSET, acss_state  # noqa: E402
from sats_jax.assist import metrics as M  # noqa: E402

NAME = "calibration"
GRID = tuple(float(t) for t in np.geomspace(0.25, 4.0, 13))


def full_windows(dataset, ids, context: int, horizon: int, max_windows: int | None) -> list[tuple[int, int]]:
  """(episode, t) with c observed steps and all L future steps inside the episode; evenly thinned."""
  rows = [(int(k), t) for k in ids for t in range(context, int(dataset.lengths[k]) - horizon + 1)]
  if max_windows is not None and len(rows) > max_windows:
    keep = np.unique(np.round(np.linspace(0, len(rows) - 1, max_windows)).astype(int))
    rows = [rows[i] for i in keep]
  return rows


def make_scorer(predictor, k: int, eps: float, fork_at: str = "segment"):
  """``(frames, actions, segs, prev, next, real, temperatures [G])`` -> per temperature the top-k and the FG-row CE.

  Returns ``(probs [G, B, k], actions [G, B, k, L], valid [G, B, k], ce_sum [G], ce_count [G])``; the network
  runs once per batch (jitted), the decoder once per temperature.
  """
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  from sats_jax import decode as dec  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  from sats_jax.model import losses  # pylint: disable=g-import-not-at-top
  from sats_jax.model import network  # pylint: disable=g-import-not-at-top
  import optax  # pylint: disable=g-import-not-at-top
  model = network.SatsNetwork(predictor.model_config)

  @jax.jit
  def logits_of(params, frames, actions):
    _, logits = jax.vmap(model.apply, in_axes=(None, 0, 0))({"params": params}, frames, actions)
    return logits.astype(jnp.float32)

  @jax.jit
  def fg_row_ce(logits, prev, nxt, real, temperature):
    rows = losses.gather_rows(logits, prev) / temperature                  # [B, L, H, W, S]
    ce = optax.softmax_cross_entropy_with_integer_labels(rows, nxt)
    counted = (prev >= FG_OFFSET) & real[:, None, None, None]
    return jnp.sum(jnp.where(counted, ce, 0.0)), jnp.sum(counted)

  def score(frames, actions, segs, prev, nxt, real, temperatures):
    logits = logits_of(predictor.params, jnp.asarray(frames, jnp.uint8), jnp.asarray(actions, jnp.int32))
    init = P.init_states_from(segs, actions[:, -1])
    out = []
    for temperature in temperatures:
      decoded = dec.decode_batch(jax.nn.softmax(logits / temperature, axis=-1), init, k=k, eps=eps, fork_at=fork_at)
      ce = fg_row_ce(logits, jnp.asarray(prev), jnp.asarray(nxt), jnp.asarray(real), jnp.float32(temperature))
      out.append(jax.device_get((decoded.probs, decoded.actions, decoded.valid) + ce))
    return [np.stack(x) for x in zip(*out)]

  return score


def events(predictor, dataset, rows, temperatures, k: int = 5, eps: float = 0.1, batch_size: int = 16,
           fork_at: str = "segment") -> dict:
  """Top-k suggestions of ``rows`` at each temperature, and what the episode did next.

  Returns:
    ``{"probs" [G, N, k], "actions" [G, N, k, L], "valid" [G, N, k] bool, "truth" [N, L], "fg_row_ce" [G]}``.
  """
  context, horizon = predictor.context, predictor.horizon
  score = make_scorer(predictor, k, eps, fork_at)
  episodes = {e: dataset.episode(e) for e in {e for e, _ in rows}}
  probs, actions, valid, truths = [], [], [], []
  ce_sum, ce_count = np.zeros(len(temperatures)), np.zeros(len(temperatures))
  for start in range(0, len(rows), batch_size):
    chunk = rows[start:start + batch_size]
    padded = chunk + [chunk[-1]] * (batch_size - len(chunk))   # one batch size: one trace
    frames = np.stack([episodes[e]["rgb"][t - context:t] for e, t in padded])
    acts = np.stack([episodes[e]["actions"][t - context:t] for e, t in padded]).astype(np.int32)
    segs = np.stack([episodes[e]["seg"][t - 1] for e, t in padded])
    truth = np.stack([episodes[e]["actions"][t:t + horizon] for e, t in padded]).astype(np.int32)
    # windows.py's convention: state j = acss(seg[t+j], a[t+j]); transition j goes state j-1 -> state j.
    states = np.stack([acss_state(episodes[e]["seg"][t - 1:t + horizon].astype(np.int32),
                                  episodes[e]["actions"][t - 1:t + horizon].astype(np.int32)[:, None, None])
                       for e, t in padded])
    n = len(chunk)
    p, a, v, ce, count = score(frames, acts, segs, states[:, :-1], states[:, 1:], np.arange(batch_size) < n,
                               temperatures)
    ce_sum += ce
    ce_count += count
    probs.append(p[:, :n])
    actions.append(a[:, :n])
    valid.append(v[:, :n])
    truths.append(truth[:n])
  return {"probs": np.concatenate(probs, 1), "actions": np.concatenate(actions, 1),
          "valid": np.concatenate(valid, 1), "truth": np.concatenate(truths, 0),
          "fg_row_ce": ce_sum / np.maximum(ce_count, 1)}


def event_set(ev: dict, g: int, event: str, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """``(probability, came_true, window)`` of the events at grid index ``g``.

  ``exact``: every valid suggestion, true when all L actions happened.
  ``prefix``: one event per distinct m-prefix, with the summed probability of the suggestions that share it
  (``metrics.prefix_events``), true when the next m actions are that prefix.
  """
  probs, actions, valid, truth = ev["probs"][g], ev["actions"][g], ev["valid"][g], ev["truth"]
  if event == "prefix":
    return M.prefix_events(probs, actions, valid, truth, m)
  if event != "exact":
    raise ValueError(f"event must be 'exact' or 'prefix', got {event!r}")
  came_true = M.suggestion_outcomes(actions, truth) & valid
  window = np.broadcast_to(np.arange(len(probs))[:, None], probs.shape)
  return probs[valid].astype(np.float64), came_true[valid], window[valid]


def log_loss(probs, outcomes) -> float:
  """Mean binary cross-entropy of events (probabilities clipped to [1e-6, 1 - 1e-6])."""
  p = np.clip(np.asarray(probs, np.float64), 1e-6, 1 - 1e-6)
  y = np.asarray(outcomes, bool)
  return float(-(np.where(y, np.log(p), np.log1p(-p))).mean()) if p.size else float("nan")


def list_normalised(ev: dict) -> dict:
  """The events with each window's valid probabilities divided by their sum (the list shown as a distribution)."""
  probs = np.where(ev["valid"], ev["probs"], 0.0)
  total = probs.sum(-1, keepdims=True)
  return {**ev, "probs": np.where(total > 0, probs / np.where(total > 0, total, 1.0), 0.0)}


def summary(ev: dict, g: int, bins: int, event: str = "exact", m: int = 3) -> dict:
  """ECE, bins, log-loss and coverage of the events at grid index ``g``."""
  p, y, w = event_set(ev, g, event, m)
  windows = len(ev["truth"])
  first = np.r_[True, w[1:] != w[:-1]] if len(w) else np.zeros(0, bool)    # each window's top-ranked event
  mass = np.bincount(w, weights=p, minlength=windows) if len(w) else np.zeros(windows)
  hit = np.bincount(w, weights=y.astype(float), minlength=windows) > 0 if len(w) else np.zeros(windows, bool)
  return {"ece": M.expected_calibration_error(p, y, bins), "bins": M.reliability_bins(p, y, bins),
          "log_loss": log_loss(p, y), "events": int(len(p)),
          "ece_top1": M.expected_calibration_error(p[first], y[first], bins),
          "truth_in_top_k": float(hit.mean()) if windows else float("nan"),
          "mean_top_k_mass": float(mass.mean()) if windows else float("nan")}


def _panel(bins: dict, title: str, size: int = 300, margin: int = 44) -> np.ndarray:
  """One reliability diagram: bars of the share that came true per bin, the diagonal, bin counts."""
  import cv2  # pylint: disable=g-import-not-at-top
  image = np.full((size + 2 * margin + 24, size + 2 * margin, 3), 255, np.uint8)
  x0, y0 = margin, margin + size
  n = len(bins["count"])
  width = size / n
  total = max(int(bins["count"].sum()), 1)
  for i in range(n):
    if not bins["count"][i]:
      continue
    left, right = int(x0 + i * width) + 1, int(x0 + (i + 1) * width) - 1
    top = int(y0 - bins["frequency"][i] * size)
    cv2.rectangle(image, (left, top), (right, y0), (70, 110, 220), -1)
    conf = int(y0 - bins["confidence"][i] * size)
    cv2.line(image, (left, conf), (right, conf), (230, 60, 60), 2)
    share = int(bins["count"][i] / total * 24)
    cv2.rectangle(image, (left, y0 + 44 - share), (right, y0 + 44), (150, 150, 150), -1)
  cv2.line(image, (x0, y0), (x0 + size, y0 - size), (0, 0, 0), 1, cv2.LINE_AA)
  cv2.rectangle(image, (x0, y0 - size), (x0 + size, y0), (0, 0, 0), 1)
  for v in (0.0, 0.5, 1.0):
    SEG.put_text(image, f"{v:.1f}", (x0 + v * size - 8, y0 + 14), (0, 0, 0), 0.35)
    SEG.put_text(image, f"{v:.1f}", (x0 - 26, y0 - v * size + 4), (0, 0, 0), 0.35)
  SEG.put_text(image, title, (x0, margin - 14), (0, 0, 0), 0.45)
  SEG.put_text(image, "events", (x0 - 40, y0 + 42), (0, 0, 0), 0.35)
  SEG.put_text(image, "probability", (x0 + size // 2 - 36, y0 + 62), (0, 0, 0), 0.4)
  return image


def figure(results: list[tuple[str, dict]]) -> np.ndarray:
  """Reliability diagrams side by side (blue: share true; red: mean probability; grey: events)."""
  return np.concatenate([_panel(r["bins"], f"{title}: ECE {r['ece']:.3f}") for title, r in results], axis=1)


def markdown(record: dict) -> str:
  b, a, e = record["before"], record["after"], record["after_ece_fit"]
  lines = ["# Calibration of the suggestion probabilities (beyond the paper)", "",
           f"Model: `{record['model']['checkpoint']}`" + (" (UNTRAINED: plumbing only)" if record["model"]["untrained"]
                                                          else "") + f"; data `{record['data']}`; "
           f"{record['test_windows']} held-out windows ({record['train_windows']} for the fit), top-{record['k']} "
           f"suggestions (eps {record['eps']}), {record['bins']} bins.", "",
           (f"Event: the next {record['match_steps']} actions are a suggestion's first {record['match_steps']} "
            "(one event per distinct prefix in a window's top k, its probability the sum of the suggestions "
            "sharing it)." if record["event"] == "prefix" else
            "Event: all L actions of a suggestion happened."), "",
           "| | T | ECE (top-k) | ECE (top-1) | log-loss | truth in top-k | mean top-k mass | events |",
           "|---|---|---|---|---|---|---|---|"]
  for name, r, t in (("before", b, 1.0), ("after (CE fit)", a, record["temperature"]),
                      ("after (ECE fit)", e, record["temperature_ece"]),
                      ("after (T = 1, list normalised to sum 1)", record["after_list_normalised"], 1.0)):
    lines.append(f"| {name} | {t:.3f} | {common.fmt(r['ece'])} | {common.fmt(r['ece_top1'])} | "
                 f"{common.fmt(r['log_loss'])} | {common.fmt(r['truth_in_top_k'])} | "
                 f"{common.fmt(r['mean_top_k_mass'])} | {r['events']} |")
  fit = record["fit"]
  lines += ["", f"Held-out FG-row cross-entropy: {common.fmt(record['fg_row_ce_before'])} at T = 1, "
            f"{common.fmt(record['fg_row_ce_after'])} at T = {record['temperature']:.2f}.", "",
            "Fit on the training side, per T: FG-row cross-entropy (the objective) / top-k ECE / top-k log-loss:", "",
            "| T | " + " | ".join(f"{t:.2f}" for t in fit["grid"]) + " |", "|---|" + "---|" * len(fit["grid"]),
            "| FG-row CE | " + " | ".join(common.fmt(v) for v in fit["fg_row_ce"]) + " |",
            "| ECE | " + " | ".join(common.fmt(v) for v in fit["ece"]) + " |",
            "| log-loss | " + " | ".join(common.fmt(v) for v in fit["top_k_log_loss"]) + " |", "",
            "The paper reports no calibration; there is no figure to set beside these. "
            "`calibration_reliability.png`: blue bars the share of suggestions that came true per probability bin, "
            "red ticks the bin's mean probability, grey the bin's share of events; on the diagonal is calibrated."]
  return "\n".join(lines)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--checkpoint", default=None, help="a `sats train` workdir or a model bundle")
  parser.add_argument("--data", default=None, help="a `sats generate` folder at the model's image size")
  parser.add_argument("--dataset", default="gm", help="what to generate without --data")
  parser.add_argument("--instances", type=int, default=5, help="per sequence type, without --data")
  parser.add_argument("--backend", default="cpu", choices=("cpu", "mjx"), help="generation backend")
  parser.add_argument("--seed", type=int, default=1, help="generation seed (1: not the training set's 0)")
  parser.add_argument("--split-seed", type=int, default=0)
  parser.add_argument("--max-windows", type=int, default=2000, help="per side of the split, evenly thinned")
  parser.add_argument("--event", default="prefix", choices=("prefix", "exact"),
                      help="prefix: the next --match-steps actions (what an operator accepts on); exact: all L")
  parser.add_argument("--match-steps", type=int, default=None,
                      help="m of the prefix event (default: the simulated operator's match_steps)")
  parser.add_argument("--fork-at", default="segment", choices=("segment", "centroid"),
                      help="the decoder's fork rule (the assistant's default: segment)")
  parser.add_argument("--k", type=int, default=5)
  parser.add_argument("--eps", type=float, default=0.1)
  parser.add_argument("--bins", type=int, default=10)
  parser.add_argument("--batch-size", type=int, default=16)
  parser.add_argument("--quick", action="store_true", help="real, 2 instances per type, few windows")
  parser.add_argument("--out-dir", default=None, help="default: experiments/results (quick: out/experiments)")
  args = parser.parse_args(argv)
  from sats_jax.assist import operators as O  # pylint: disable=g-import-not-at-top
  if args.match_steps is None:
    args.match_steps = O.OperatorConfig().match_steps
  if args.match_steps < 1:
    parser.error(f"--match-steps must be >= 1, got {args.match_steps}")
  from sats_jax import fileio  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  from sats_jax.data import generate as G  # pylint: disable=g-import-not-at-top
  from sats_jax.data import store  # pylint: disable=g-import-not-at-top
  from sats_jax.data import windows as W  # pylint: disable=g-import-not-at-top
  with tempfile.TemporaryDirectory() as scratch:
    checkpoint, untrained = common.resolve_checkpoint(args.checkpoint, Path(scratch))
    predictor = P.load_predictor(checkpoint)
    if args.event == "prefix" and args.match_steps > predictor.horizon:
      raise SystemExit(f"--match-steps {args.match_steps} is longer than the model's horizon L={predictor.horizon}")
    data = args.data
    if data is None:
      name, instances = ("real", 2) if args.quick else (args.dataset, args.instances)
      data = str(Path(scratch) / "data")
      print(f"generating {name} ({instances} per type, {args.backend}, {predictor.image_size[0]} px) ...")
      G.generate(G.GenerateConfig(dataset=name, instances=instances, seed=args.seed, backend=args.backend,
                                  image_size=predictor.image_size[0]), data, progress=False)
      data_label = f"generated: {name}, {instances} per type, seed {args.seed}"
    else:
      data_label = data
    dataset = store.load_dataset(data)
    if tuple(dataset.image_size) != tuple(predictor.image_size):
      raise SystemExit(f"{data} holds {dataset.image_size} frames; the model wants {predictor.image_size}")
    train_ids, test_ids = W.split_episodes(dataset.meta, seed=args.split_seed)
    cap = 64 if args.quick else args.max_windows
    train_rows = full_windows(dataset, train_ids, predictor.context, predictor.horizon, cap)
    test_rows = full_windows(dataset, test_ids, predictor.context, predictor.horizon, cap)
    if not train_rows or not test_rows:
      raise SystemExit(f"{data}: no full window (c={predictor.context}, L={predictor.horizon}) on one side")
    fit = events(predictor, dataset, train_rows, GRID, args.k, args.eps, args.batch_size, args.fork_at)
    fit_events = [event_set(fit, g, args.event, args.match_steps) for g in range(len(GRID))]
    fit_ece = [M.expected_calibration_error(p, y, args.bins) for p, y, _ in fit_events]
    temperature = GRID[int(np.argmin(fit["fg_row_ce"]))]
    temperature_ece = GRID[int(np.nanargmin(fit_ece))] if np.isfinite(fit_ece).any() else 1.0
    test = events(predictor, dataset, test_rows, (1.0, temperature, temperature_ece), args.k, args.eps,
                  args.batch_size, args.fork_at)
    before, after, after_ece = (summary(test, g, args.bins, args.event, args.match_steps) for g in range(3))
    normalised = summary(list_normalised(test), 0, args.bins, args.event, args.match_steps)
    model = common.model_record(checkpoint, untrained, predictor)
  print(f"ECE {before['ece']:.3f} at T=1 -> {after['ece']:.3f} at T={temperature:.2f} (CE fit), "
        f"{after_ece['ece']:.3f} at T={temperature_ece:.2f} (ECE fit); {len(test_rows)} held-out windows")
  record = {**common.header(args.quick), "model": model, "data": data_label, "k": args.k, "eps": args.eps,
            "event": args.event, "fork_at": args.fork_at, "match_steps": args.match_steps if args.event == "prefix" else None,
            "bins": args.bins, "train_windows": len(train_rows), "test_windows": len(test_rows),
            "ece_before": before["ece"], "ece_after": after["ece"], "temperature": temperature,
            "temperature_ece": temperature_ece, "ece_after_ece_fit": after_ece["ece"],
            "fg_row_ce_before": float(test["fg_row_ce"][0]), "fg_row_ce_after": float(test["fg_row_ce"][1]),
            "before": before, "after": after, "after_ece_fit": after_ece, "after_list_normalised": normalised,
            "ece_after_list_normalised": normalised["ece"],
            "fit": {"objective": "mean cross-entropy of the true next state at FG-state pixels (training side)",
                    "grid": list(GRID), "fg_row_ce": fit["fg_row_ce"].tolist(),
                    "top_k_log_loss": [log_loss(p, y) for p, y, _ in fit_events],
                    "ece": fit_ece}}
  folder = common.write(NAME, record, markdown(record), args.quick or untrained, args.out_dir)
  fileio.write_png(folder / f"{NAME}_reliability.png",
                   figure([("T = 1", before), ("list normalised", normalised), (f"T = {temperature:.2f} (CE fit)", after),
                           (f"T = {temperature_ece:.2f} (ECE fit)", after_ece)]))
  return 0


if __name__ == "__main__":
  sys.exit(main())
