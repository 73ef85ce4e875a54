"""Fig. 8: t-SNE of the last LSTM layer's hidden state after a sequence, and numbers that say it is not noise.

  python experiments/tsne.py --checkpoint runs/gm_paper --instances 5           # the paper's 13 x 5
  python experiments/tsne.py --checkpoint runs/gm_paper --backend mjx          # render on the GPU
  python experiments/tsne.py --quick                                           # CPU, < 1 min

The paper performs 13 sequence types five times each (fresh noisy instances),
records the hidden state of the LSTM's last layer (512 numbers in its
network; ``lstm_features`` in ours) after each sequence, takes each type's
centroid and reduces the 13 centroids to 2-D with t-SNE.  The list of its 13
types is in the figure, not in our text, so ours (``TYPES``) are 13 ``gm``
types: the six of background b, the four of background a and three rotated
b types.  Two pairs have the same actions on the other background, as the
paper's 0/10 and 3/12 do: ``b3``/``a1`` (G F R D) and ``b2``/``a2``
(G R F R B D).

"After the sequence" is the state after its last action (the drop), with
the model fed either its last ``c`` steps (``window``: what the model sees
when it predicts, the default) or every step from the start
(``episode``: longer than any training window).  Both are computed.

t-SNE: sklearn is not installed here, so ``tsne`` is a small exact t-SNE in
NumPy (perplexity-calibrated Gaussian affinities, Student-t in 2-D, early
exaggeration, momentum and gains; PCA start: deterministic).  A picture of 13
points can look clustered by chance, so the numbers are computed on the
hidden states themselves: the silhouette against the type labels, the
leave-one-out nearest-centroid agreement (chance ~ 1/13), each against 200
random relabellings (``p``: the share that did as well), and, for the two
same-action pairs, the distance between their centroids over the median
centroid distance (< 1: the paired types sit closer than a typical pair).

Writes ``tsne.json``, ``tsne.md`` and ``tsne.png`` (left: t-SNE of the type
centroids, the paper's figure; right: t-SNE of every instance, the centroid
of each type's points labelled with its number).
"""

from __future__ import annotations

import argparse
import colorsys
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402
from experiments import segmentation as SEG  # noqa: E402
from sats_jax.assist import metrics as M  # noqa: E402

NAME = "tsne"
TYPES = ("b0", "b1", "b2", "b3", "b4", "b5", "a0", "a1", "a2", "a3", "b0+90", "b3+90", "b0-90")
QUICK_TYPES = ("b0", "b3", "a1", "b0+90")
PAIRS = (("b3", "a1"), ("b2", "a2"))   # the same actions on backgrounds b and a
SPANS = ("window", "episode")


def tsne(x, perplexity: float = 10.0, iterations: int = 1000, learning_rate: float | None = None,
         exaggeration: float = 12.0, exaggeration_iterations: int = 250) -> tuple[np.ndarray, float]:
  """Exact t-SNE of ``x`` [N, D] to 2-D (van der Maaten and Hinton, 2008).

  Args:
    x: [N, D] float, N >= 3.
    perplexity: effective neighbours per point (clipped to (N - 1) / 3).
    iterations: gradient steps.
    learning_rate: default max(N / exaggeration / 4, 50), sklearn's ``auto``.
    exaggeration, exaggeration_iterations: P is multiplied by ``exaggeration``
      for the first steps, so clusters form before they spread.

  Returns:
    ``(y [N, 2], kl)``: the embedding (PCA start, so deterministic) and its
    final KL(P || Q).
  """
  x = np.asarray(x, np.float64)
  n = len(x)
  if x.ndim != 2 or n < 3:
    raise ValueError(f"t-SNE needs x [N >= 3, D], got {x.shape}")
  perplexity = float(min(perplexity, (n - 1) / 3))
  d2 = np.maximum(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1), 0.0)
  p = np.zeros((n, n))
  target = np.log(perplexity)
  for i in range(n):   # binary search of each point's Gaussian precision for the perplexity
    di = np.delete(d2[i], i)
    lo, hi, beta = 0.0, np.inf, 1.0 / max(np.median(di), 1e-12)
    for _ in range(100):
      w = np.exp(-(di - di.min()) * beta)
      row = w / w.sum()
      entropy = -(row * np.log(np.maximum(row, 1e-300))).sum()
      if abs(entropy - target) < 1e-6:
        break
      if entropy > target:
        lo, beta = beta, beta * 2 if hi == np.inf else (beta + hi) / 2
      else:
        hi, beta = beta, (beta + lo) / 2
    p[i, np.arange(n) != i] = row
  p = np.maximum((p + p.T) / (2 * n), 1e-12)
  centred = x - x.mean(0)
  _, _, vt = np.linalg.svd(centred, full_matrices=False)
  y = centred @ vt[:2].T if vt.shape[0] >= 2 else np.c_[centred @ vt[:1].T, np.zeros(n)]
  y = y * np.sign(y[np.abs(y).argmax(0), [0, 1]] + 1e-300)   # a fixed sign per axis
  y = 1e-4 * y / max(y[:, 0].std(), 1e-12)
  lr = learning_rate or max(n / exaggeration / 4, 50.0)
  update, gains = np.zeros_like(y), np.ones_like(y)
  for it in range(iterations):
    pe = p * (exaggeration if it < exaggeration_iterations else 1.0)
    diff = y[:, None, :] - y[None, :, :]
    num = 1.0 / (1.0 + (diff ** 2).sum(-1))
    np.fill_diagonal(num, 0.0)
    q = np.maximum(num / num.sum(), 1e-12)
    grad = 4.0 * (((pe - q) * num)[:, :, None] * diff).sum(1)
    momentum = 0.5 if it < exaggeration_iterations else 0.8
    gains = np.where(np.sign(grad) != np.sign(update), gains + 0.2, gains * 0.8).clip(0.01)
    update = momentum * update - lr * gains * grad
    y = y + update
    y = y - y.mean(0)
  kl = float((p * np.log(p / q)).sum())
  return y, kl


def hidden_states(predictor, episodes: list[dict], span: str) -> np.ndarray:
  """[N, lstm_features] the last LSTM layer's h after each episode's last action."""
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  from sats_jax.model import network  # pylint: disable=g-import-not-at-top
  config = predictor.model_config
  model = network.SatsNetwork(config)

  def one(params, frames, actions, n):
    features = model.apply({"params": params}, frames, method=network.SatsNetwork.encode)

    def body(carry, x):
      f, a, i = x
      new = model.apply({"params": params}, carry, f, a, method=network.SatsNetwork.observe)
      return jax.tree.map(lambda u, v: jnp.where(i < n, u, v), new, carry), None

    steps = jnp.arange(actions.shape[0])
    carry, _ = jax.lax.scan(body, network.initial_carry(config), (features, actions, steps))
    return carry.cells[-1][1]

  run = jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0)))
  c = predictor.context
  frames, actions, counts = [], [], []
  longest = max(len(e["actions"]) for e in episodes)
  for e in episodes:
    f, a = np.asarray(e["rgb"][:-1]), np.asarray(e["actions"], np.int32)   # frame i is shown when action i is issued
    if span == "window":
      f, a = P.pad_window(f[-c:], a[-c:], c)
      counts.append(c)
    else:   # front-aligned, padded at the back; the carry stops at the episode's end
      counts.append(len(a))
      f = np.concatenate([f, np.repeat(f[-1:], longest - len(a), 0)])
      a = np.concatenate([a, np.zeros(longest - len(a), np.int32)])
    frames.append(f)
    actions.append(a)
  out = run(predictor.params, jnp.asarray(np.stack(frames)), jnp.asarray(np.stack(actions)),
            jnp.asarray(counts, jnp.int32))
  return np.asarray(jax.device_get(out), np.float64)


def render_episodes(types, instances: int, seed: int, image_size: int, backend: str) -> tuple[list[dict], list]:
  """Noisy instances of ``types`` (``gm`` names), filmed at ``image_size``: (episodes, their Instances)."""
  from sats_jax.data import autopilot as AP  # pylint: disable=g-import-not-at-top
  from sats_jax.world import camera as K  # pylint: disable=g-import-not-at-top
  from sats_jax.world import make_world  # pylint: disable=g-import-not-at-top
  plan = [i for i in AP.plan_instances("gm", instances, seed=seed) if i.sequence_type in types]
  plan.sort(key=lambda i: (types.index(i.sequence_type), i.instance))
  world = make_world("gm", backend)
  cam = K.CameraConfig(height=image_size, width=image_size)
  if backend == "mjx":
    return AP.rollout_batch(world, cam, plan, max(len(i.actions) for i in plan)), plan
  return [AP.rollout_cpu(world, cam, inst) for inst in plan], plan


def cluster_numbers(x: np.ndarray, labels: np.ndarray, names, shuffles: int = 200, seed: int = 0) -> dict:
  """Silhouette, nearest-centroid agreement, their label-shuffle baselines, and the same-action pairs."""
  rng = np.random.default_rng(seed)
  sil, nca = M.silhouette(x, labels), M.nearest_centroid_agreement(x, labels)
  null_sil, null_nca = [], []
  for _ in range(shuffles):
    perm = rng.permutation(labels)
    null_sil.append(M.silhouette(x, perm))
    null_nca.append(M.nearest_centroid_agreement(x, perm))
  centroids = np.stack([x[labels == n].mean(0) for n in names])
  dist = np.sqrt(((centroids[:, None] - centroids[None]) ** 2).sum(-1))
  median = float(np.median(dist[np.triu_indices(len(names), 1)]))
  pairs = {f"{a}/{b}": float(dist[list(names).index(a), list(names).index(b)] / median)
           for a, b in PAIRS if a in names and b in names}
  return {"silhouette": sil, "silhouette_shuffled_mean": float(np.mean(null_sil)),
          "silhouette_shuffled_std": float(np.std(null_sil)),
          "silhouette_p": float((np.sum(np.asarray(null_sil) >= sil) + 1) / (shuffles + 1)),
          "nearest_centroid_agreement": nca, "nearest_centroid_chance": 1.0 / len(names),
          "nearest_centroid_shuffled_mean": float(np.mean(null_nca)),
          "nearest_centroid_p": float((np.sum(np.asarray(null_nca) >= nca) + 1) / (shuffles + 1)),
          "pair_distance_over_median": pairs}


def _colour(i: int, n: int) -> tuple[int, int, int]:
  r, g, b = colorsys.hsv_to_rgb(i / n, 0.85, 0.85)
  return int(r * 255), int(g * 255), int(b * 255)


def _scatter(points: np.ndarray, labels: list[int], n_types: int, title: str, per_point: bool,
             size: int = 360, margin: int = 30) -> np.ndarray:
  """Coloured dots; type numbers beside every dot (``per_point``) or at each type's mean position."""
  import cv2  # pylint: disable=g-import-not-at-top
  full = size + 2 * margin
  image = np.full((full, full, 3), 255, np.uint8)
  lo, hi = points.min(0), points.max(0)
  xy = margin + (points - lo) / np.maximum(hi - lo, 1e-12) * size
  xy[:, 1] = full - xy[:, 1]   # y up
  labels = np.asarray(labels)
  for (c, r), t in zip(xy, labels):
    cv2.circle(image, (int(c), int(r)), 5 if per_point else 3, _colour(int(t), n_types), -1, cv2.LINE_AA)
  if per_point:
    for (c, r), t in zip(xy, labels):
      SEG.put_text(image, str(t), (c + 6, r + 5), (0, 0, 0), 0.45)
  else:
    for t in np.unique(labels):
      c, r = xy[labels == t].mean(0)
      SEG.put_text(image, str(t), (c - 5, r + 5), (0, 0, 0), 0.5)
  SEG.put_text(image, title, (8, 18), (0, 0, 0), 0.45)
  return image


def figure(instances_2d: np.ndarray, centroids_2d: np.ndarray, labels: np.ndarray, names, letters) -> np.ndarray:
  index = [list(names).index(n) for n in labels]
  left = _scatter(centroids_2d, list(range(len(names))), len(names), "t-SNE of the type centroids (Fig. 8)", True)
  right = _scatter(instances_2d, index, len(names), "t-SNE of every instance", False)
  legend = np.full((left.shape[0], 230, 3), 255, np.uint8)
  for t, name in enumerate(names):
    SEG.put_text(legend, f"{t}: {name} {letters[t]}", (8, 40 + 20 * t), _colour(t, len(names)), 0.45)
  return np.concatenate([left, right, legend], axis=1)


def markdown(record: dict) -> str:
  lines = ["# t-SNE of the last LSTM layer's state after a sequence (paper Fig. 8)", "",
           f"Model: `{record['model']['checkpoint']}`" + (" (UNTRAINED: plumbing only)" if record["model"]["untrained"]
                                                          else "") + f"; {len(record['types'])} types x "
           f"{record['instances']} instances; hidden size {record['hidden_size']} (paper: 512).", "",
           "| span | silhouette (shuffled labels) | p | nearest-centroid agreement (chance; shuffled) | p | "
           + " | ".join(f"{a}/{b} distance / median" for a, b in PAIRS) + " |",
           "|---|---|---|---|---|" + "---|" * len(PAIRS)]
  for span in SPANS:
    r = record["spans"][span]
    pairs = " | ".join(common.fmt(r["pair_distance_over_median"].get(f"{a}/{b}")) for a, b in PAIRS)
    lines.append(f"| {span} | {common.fmt(r['silhouette'])} ({common.fmt(r['silhouette_shuffled_mean'])}) | "
                 f"{common.fmt(r['silhouette_p'])} | {common.fmt(r['nearest_centroid_agreement'])} "
                 f"({common.fmt(r['nearest_centroid_chance'])}; {common.fmt(r['nearest_centroid_shuffled_mean'])}) | "
                 f"{common.fmt(r['nearest_centroid_p'])} | {pairs} |")
  lines += ["", "Types (number: name, subsequence letters, background):", ""]
  lines += [f"- {i}: {t['name']} `{t['letters']}` ({t['background']})" for i, t in enumerate(record["types"])]
  lines += ["", "The paper gives the figure only (no number). Its claims: similar sequences sit close; the same "
            "actions on another background sit close but apart (its 0/10 and 3/12; ours b3/a1 and b2/a2).",
            f"`{NAME}.png` is the `{record['plotted_span']}` span; t-SNE is our NumPy implementation "
            "(sklearn is not installed)."]
  return "\n".join(lines)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--checkpoint", default=None, help="a `sats train` workdir or a model bundle")
  parser.add_argument("--instances", type=int, default=5, help="noisy instances per type")
  parser.add_argument("--seed", type=int, default=7, help="instance seed (not a training set's)")
  parser.add_argument("--backend", default="cpu", choices=("cpu", "mjx"))
  parser.add_argument("--span", default="window", choices=SPANS, help="which hidden states the figure shows")
  parser.add_argument("--quick", action="store_true", help="4 types x 2 instances, 50 relabellings")
  parser.add_argument("--out-dir", default=None, help="default: experiments/results (quick: out/experiments)")
  args = parser.parse_args(argv)
  from sats_jax import fileio  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  from sats_jax.data import sequences as Q  # pylint: disable=g-import-not-at-top
  types = QUICK_TYPES if args.quick else TYPES
  instances = 2 if args.quick else args.instances
  shuffles = 50 if args.quick else 200
  by_name = {t.name: t for t in Q.SEQUENCE_TYPES["gm"]}
  with tempfile.TemporaryDirectory() as scratch:
    checkpoint, untrained = common.resolve_checkpoint(args.checkpoint, Path(scratch))
    predictor = P.load_predictor(checkpoint)
    episodes, plan = render_episodes(types, instances, args.seed, predictor.image_size[0], args.backend)
    labels = np.array([i.sequence_type for i in plan])
    spans, embedded = {}, {}
    for span in SPANS:
      x = hidden_states(predictor, episodes, span)
      spans[span] = cluster_numbers(x, labels, types, shuffles)
      if span == args.span:
        centroids = np.stack([x[labels == n].mean(0) for n in types])
        embedded["instances"], kl_i = tsne(x, perplexity=10.0)
        embedded["centroids"], kl_c = tsne(centroids, perplexity=4.0)
        spans[span]["tsne_kl"] = {"instances": kl_i, "centroids": kl_c}
        hidden_size = x.shape[1]
      print(f"{span}: silhouette {spans[span]['silhouette']:.3f} (shuffled {spans[span]['silhouette_shuffled_mean']:.3f})"
            f", nearest-centroid {spans[span]['nearest_centroid_agreement']:.3f} (chance {1 / len(types):.3f})")
    model = common.model_record(checkpoint, untrained, predictor)
  record = {**common.header(args.quick), "model": model, "seed": args.seed, "instances": instances,
            "hidden_size": int(hidden_size), "plotted_span": args.span,
            "types": [{"name": n, "letters": by_name[n].letters, "background": by_name[n].background} for n in types],
            "silhouette": spans[args.span]["silhouette"],
            "nearest_centroid_agreement": spans[args.span]["nearest_centroid_agreement"],
            "spans": spans, "embedding": {k: v.tolist() for k, v in embedded.items()}, "labels": labels.tolist()}
  folder = common.write(NAME, record, markdown(record), args.quick or untrained, args.out_dir)
  fileio.write_png(folder / f"{NAME}.png", figure(embedded["instances"], embedded["centroids"], labels, types,
                                                  [by_name[n].letters for n in types]))
  return 0


if __name__ == "__main__":
  sys.exit(main())
