"""The Bayes ceiling of the future-action accuracy on a dataset's generator, and the target set against it.

  python experiments/accuracy_ceiling.py --dataset gm                 # paper size: 100 instances per type
  python experiments/accuracy_ceiling.py --dataset real --instances 50
  python experiments/accuracy_ceiling.py --dataset wb --samples 2000 --out /tmp/ceiling_wb.json
  python experiments/accuracy_ceiling.py --dataset gm --memory 64    # the "last c" rules see the whole past

``sats_jax.data.ceiling`` enumerates every run-length vector of every type
(the sampler's own pmf and rails test) and every window ``t in [c, T-1]``, and
gives the exact expected accuracy of the Bayes rule of each information set,
with ``sats_jax.model.evaluate``'s weighting (every window, every valid future
step once).  ``type_past`` (type + the whole past: more than any model sees)
is the UPPER bound; ``background_last_c`` (what the network surely has) is an
ACHIEVABLE accuracy, so the ceiling of a model lies between the two.
``--memory M`` lets the three "last c" rules see the last M past actions instead
(all of them while fewer), on the same windows ``t >= c``: with M at least the
longest episode, ``perception`` is the ceiling of any predictor that watches
the whole episode but does not know its type (the operator's intent); it
writes ``accuracy_ceiling_<dataset>_memory<M>.json``.

Besides the exact numbers, the rules are scored on the dataset's own
instances (``plan_instances(dataset, N, seed)``, all of them and the held-out
80/20 split by ``split_episodes(seed=0)``) and on ``--samples`` fresh draws per
type from ``sequences.sample_instance`` (a Monte Carlo check of the
enumeration, rails rejection included: the exact value must sit within a few
standard errors), and the sampler's run-length histogram is compared with the
enumerated law.  CPU, NumPy; about a minute for gm.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from experiments import common  # noqa: E402
from sats_jax.data import ceiling as CL  # noqa: E402
from sats_jax.data import sequences as Q  # noqa: E402
from sats_jax.data import windows as W  # noqa: E402

# The trained networks' target: this fraction of the upper bound (on gm, 0.81 for experiments/train_gm_paper.py).
# The paper's "~95 %" is its command automation rate, not this accuracy, which no predictor reaches on gm.
TARGET_FRACTION = 0.97
PAPER_INSTANCES = {"real": 50, "gm": 100, "wb": 15, "pb": 15}   # = generate.PAPER_INSTANCES
INFO = {
    "type_past": ("type + whole past (current subsequence, its elapsed steps, earlier lengths)", "upper bound"),
    "type_last_c": ("type + last c actions", "optimistic (knows the type)"),
    "perception": ("background, builder slot, carriage position, rotation + last c actions", "optimistic (perfect perception)"),
    "background_last_c": ("background + last c actions", "achievable: lower bound of the ceiling"),
    "persistence": ("baseline: repeat a[t-1]", "baseline"),
}


def _realised(score: CL.Score) -> dict:
  return {
      "episodes": score.episodes,
      "windows": score.windows,
      "valid_steps": int(score.valid.sum()),
      "accuracy": {o: score.accuracy(o) for o in INFO},
      "stderr": {o: score.stderr(o) for o in INFO},
      "per_step": {o: score.per_step(o) for o in ("type_past", "background_last_c")},
      "unseen_keys_steps": score.unseen,
  }


def markdown(r: dict) -> str:
  ex, ds, ho, mc = r["exact"], r["dataset_instances"], r["held_out_split"], r["sampler_monte_carlo"]
  memory = r.get("memory", r["context"])
  last = "c" if memory == r["context"] else f"M = {memory}"   # what the "last c" rules saw
  lines = [
      f"# Future-action accuracy ceiling: {r['dataset']}", "",
      f"c={r['context']}, L={r['future']}, "
      + (f"the 'last c' rules seeing the last M = {memory} actions instead (all of them while fewer), "
         if memory != r["context"] else "")
      + f"{len(r['types'])} types, run lengths max(1, round(N(mu, sigma))) "
      f"(sequences.sample_instance, rails rejection included). Exact expectation over the generator: "
      f"{ex['windows_per_episode']:.2f} windows and {ex['valid_steps_per_episode']:.1f} valid future steps per "
      f"episode, weighted as `sats_jax.model.evaluate` does. Target: {r['target']:.3f}, "
      f"{TARGET_FRACTION:.0%} of the upper bound.", "",
      f"**Upper bound (type + whole past): {r['oracle_upper_bound_accuracy']:.4f}; achievable (background + "
      f"last {last} actions): {r['achievable_lower_bound_accuracy']:.4f}.** "
      + ("A 95 % accuracy (the paper's figure is its CAR) is above the upper bound: no predictor reaches it "
         "on this metric." if r["oracle_upper_bound_accuracy"] < 0.95 else "A 95 % accuracy is below the upper bound.")
      + (f" The type is the operator's intent: with the whole past ({memory} actions) and perfect perception but "
         f"without it (`perception`), the ceiling of any predictor that watches the robot is "
         f"{ex['accuracy']['perception']:.4f}." if memory != r["context"] else "")
      + (" Run lengths are exact here (builders): only the slot and the path order are unknown, so a model that "
         "reads the built state and the carriage position from the frames can be perfect (`perception`); "
         "from the actions alone it cannot (`background_last_c`)." if r["fixed_lengths"] else ""), "",
      f"| predictor (information) | role | exact | dataset ({ds['episodes']} ep.) | held-out ({ho['episodes']} ep.) "
      f"| sampler MC ({mc['episodes']} ep.) |",
      "|---|---|---|---|---|---|",
  ]
  for o, (what, role) in INFO.items():
    what = what.replace("last c actions", f"last {last} actions")
    pm = lambda x: f"{x['accuracy'][o]:.4f} +- {x['stderr'][o]:.4f}"
    lines.append(f"| `{o}`: {what} | {role} | {ex['accuracy'][o]:.4f} | {pm(ds)} | {pm(ho)} | {pm(mc)} |")
  lines += ["", "Per future step j (exact):", "",
            "| j | " + " | ".join(str(j) for j in range(r["future"])) + " |",
            "|---|" + "---|" * r["future"]]
  for o in ("type_past", "background_last_c", "persistence"):
    lines.append(f"| `{o}` | " + " | ".join(common.fmt(x, 3) for x in ex["per_step"][o]) + " |")
  lines += ["", f"Sampler check: largest |z| of the run-length histogram ({r['samples']} draws per type) against "
            f"the enumerated law: {r['law_check_max_z']:.2f}; largest |exact - MC| / SE over the rules: "
            f"{r['mc_max_abs_z']:.2f}. Prior mass outside the enumeration: {ex['dropped_mass']:.1e} per type.",
            "", "`dataset` / `held-out`: the Bayes rules scored on the instances `plan_instances` draws for this "
            "dataset (seed above) and on its 80/20 held-out split; they differ from `exact` by sampling noise only "
            "(+- one standard error, episodes as the unit)."]
  return "\n".join(lines)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--dataset", default="gm", choices=sorted(PAPER_INSTANCES))
  parser.add_argument("--instances", type=int, default=None, help="per type (default: the paper's)")
  parser.add_argument("--samples", type=int, default=5000, help="fresh sampler draws per type for the MC check")
  parser.add_argument("--seed", type=int, default=0, help="the dataset plan's seed (sats generate --seed)")
  parser.add_argument("--context", type=int, default=W.CONTEXT)
  parser.add_argument("--future", type=int, default=W.FUTURE)
  parser.add_argument("--memory", type=int, default=None,
                      help="past actions the 'last c' rules see (default c; all of them while fewer)")
  parser.add_argument("--out", default=None, help="JSON path (default experiments/results/accuracy_ceiling_<dataset>.json)")
  args = parser.parse_args(argv)
  from sats_jax.data import autopilot as AP  # pylint: disable=g-import-not-at-top

  types = Q.SEQUENCE_TYPES[args.dataset]
  n = PAPER_INSTANCES[args.dataset] if args.instances is None else args.instances
  memory = args.context if args.memory is None else args.memory
  if not args.context <= memory <= 255:
    parser.error(f"--memory {memory}: must be in [--context = {args.context}, 255] past actions")
  ceiling = CL.compute(types, args.context, args.future, memory=memory)

  instances = AP.plan_instances(args.dataset, n, args.seed)
  episodes = [(i.sequence_type, CL.instance_lengths(i.actions, i.subseq_start)) for i in instances]
  _, test_ids = W.split_episodes([i.meta() for i in instances], test_fraction=0.2, seed=0)
  on_dataset = CL.score(ceiling, types, episodes)
  held_out = CL.score(ceiling, types, [episodes[k] for k in test_ids])

  draws, worst_z = [], 0.0
  for ti, seq in enumerate(types):
    rng = np.random.default_rng([args.seed, 7919, ti])
    lengths = np.stack([CL.instance_lengths(a, s) for a, _, s in
                        (Q.sample_instance(seq, rng) for _ in range(args.samples))])
    worst_z = max(worst_z, CL.law_check(ceiling.laws[seq.name], lengths))
    draws += [(seq.name, x) for x in lengths]
  mc = CL.score(ceiling, types, draws)
  mc_z = max(abs(ceiling.accuracy(o) - mc.accuracy(o)) / mc.stderr(o) for o in INFO if mc.stderr(o) > 0)

  oracles = tuple(INFO)
  record = {
      **common.header(False),
      "dataset": args.dataset,
      "context": args.context,
      "memory": memory,
      "future": args.future,
      "instances_per_type": n,
      "seed": args.seed,
      "samples": args.samples,
      "types": list(ceiling.type_names),
      "fixed_lengths": all(t.lengths is not None for t in types),
      "target": TARGET_FRACTION * ceiling.accuracy("type_past"),
      "target_rule": f"{TARGET_FRACTION:.0%} of oracle_upper_bound_accuracy",
      "oracle_upper_bound_accuracy": ceiling.accuracy("type_past"),
      "per_step": ceiling.per_step("type_past"),
      "achievable_lower_bound_accuracy": ceiling.accuracy("background_last_c"),
      "achievable_per_step": ceiling.per_step("background_last_c"),
      "second_oracle": {o: {"accuracy": ceiling.accuracy(o), "per_step": ceiling.per_step(o)}
                        for o in ("type_last_c", "perception", "background_last_c")},
      "windows": on_dataset.windows,
      "held_out_windows": held_out.windows,
      "information": {o: {"knows": what, "role": role} for o, (what, role) in INFO.items()},
      "exact": {
          "accuracy": {o: ceiling.accuracy(o) for o in oracles},
          "per_step": {o: ceiling.per_step(o) for o in oracles},
          "windows_per_episode": ceiling.windows,
          "valid_steps_per_episode": float(ceiling.valid.sum()),
          "valid_per_step_per_episode": ceiling.valid,
          "length_vectors": ceiling.combinations,
          "dropped_mass": ceiling.dropped,
          "rails_acceptance": ceiling.accept,
      },
      "dataset_instances": _realised(on_dataset),
      "held_out_split": _realised(held_out),
      "sampler_monte_carlo": _realised(mc),
      "law_check_max_z": worst_z,
      "mc_max_abs_z": float(mc_z),
      "method": ("exact enumeration of the run-length law (pmf of max(1, round(N(mu, sigma))) times "
                 "sequences._inside, renormalised = sample_instance's rejection sampler) and of every window; "
                 "Bayes rule per information key and future step = argmax of the valid-continuation mass; "
                 "accuracy = expected hits / expected valid steps (evaluate's pooled weighting); types equally likely"),
  }
  suffix = "" if memory == args.context else f"_memory{memory}"
  out = Path(args.out) if args.out else common.RESULTS / f"accuracy_ceiling_{args.dataset}{suffix}.json"
  common.write(out.stem, record, markdown(record), False, str(out.parent))
  print(f"{args.dataset}: upper bound {record['oracle_upper_bound_accuracy']:.4f}, achievable "
        f"{record['achievable_lower_bound_accuracy']:.4f}, perception {ceiling.accuracy('perception'):.4f}, "
        f"persistence {ceiling.accuracy('persistence'):.4f}; MC max |z| {mc_z:.2f}, law max |z| {worst_z:.2f}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
