"""docs/results.md, docs/benchmarks.md and README.md's two tables, written from the committed results JSONs.

  python experiments/report.py            # rewrite the three files
  python experiments/report.py --check    # exit 1 if the committed files differ from what it writes

Each row reads one JSON under ``experiments/results/`` or ``benchmarks/results/`` and gives the number,
the paper's number where there is one, the command, the commit and the device that made it.  A JSON that
is absent makes its row "not measured yet" with the command that measures it, so a rerun can drop or
replace files without breaking the report.  ``tests/test_report.py`` fails when the committed docs
differ from what this script writes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parent.parent
H100 = "nvidia_h100_80gb_hbm3"
H200 = "nvidia_h200"


@dataclasses.dataclass(frozen=True)
class Row:
  question: str
  path: str                        # relative to the repository root
  value: Callable[[dict], str]     # the number(s), from the JSON
  command: str                     # what measures it (shown when the file is absent)
  paper: str = ""                  # the paper's number, where it has one
  fallbacks: tuple[str, ...] = ()  # read in turn where ``value`` gives None for ``path`` (or it is absent)


def _f(x, digits=3) -> str:
  return "—" if x is None else f"{x:.{digits}f}"


def _host_cpu(d: dict, sep: str) -> str:
  """``sep`` + "AMD EPYC, AVX2": the CPU a timing file names (``benchmarks/cpu_latency.py``'s host_cpu), or ""."""
  return f"{sep}{d['cpu_model']}, {str(d['cpu_vector_isa']).upper()}" if d.get("cpu_model") else ""


def _m(x) -> str:
  """steps or frames per second, in millions."""
  return "—" if x is None else f"{x / 1e6:.2f}M"


def _k(x) -> str:
  return "—" if x is None else f"{x:,.0f}"


def _seed_mean(d: dict, name: str) -> str:
  r = d["results"][name]
  return f"{r['car']:.3f} ± {r['car_std']:.3f}"


def _throughput(d: dict, name: str) -> int:
  return next(r["ot"] for r in d["rows"] if r["name"] == name)


def _saturation(d: dict) -> str:
  best = max(d["robots_sweep"], key=lambda r: r["ot"])
  return f"{best['ot']} tasks at {best['robots']} robots (operator busy {best['operator_busy_fraction']:.2f})"


def _variants(d: dict, names: tuple[str, ...]) -> str:
  got = d.get("e2e_variants") or {}
  return ", ".join(f"`{n}` {got[n]['p50_ms']:.2f} ms" for n in names if n in got and "p50_ms" in got[n])


def _calibration(d: dict) -> str:
  def event(r, e):
    return f"{r['events'][e]['ece_raw']:.3f} → {r['events'][e]['ece']:.3f}"
  return "; ".join(f"{event(r, 'whole')} / {event(r, 'prefix')}" for r in d["results"].values())


def _steps(d: dict) -> str | None:
  """The steps event's held-out ECE pooled (per bucket of m, the worst) per dataset."""
  if any("steps" not in r["events"] for r in d["results"].values()):
    return None
  def one(r):
    e = r["events"]["steps"]
    return f"{e['ece']:.3f} ({max(b['ece'] for b in e['buckets'].values()):.3f})"
  return "; ".join(one(r) for r in d["results"].values())


def _next_move(d: dict) -> str | None:
  """The next-move list at 0.9 (coverage, mean rows) against the smallest list the generator allows (scene +
  past), per dataset."""
  out = []
  for name in ("gm", "real"):
    r = d["results"].get(name)
    if r is None or "next_move_reference" not in r:
      return None
    c = r["events"]["prefix"]["coverage"]["0.9"]
    ref = r["next_move_reference"]["scene_past"]["0.9"]
    out.append(f"{name} {c['empirical']:.3f} in {c['mean_length']:.2f} rows (generator: 0.9 in "
               f"{ref['smallest_mean_length']:.2f}, 5 rows hold {ref['capped_coverage']:.3f})")
  return "; ".join(out)


def _trust(d: dict) -> str | None:
  """The trusting operator at theta 0.9: CAR (ceiling with scene + past / type + past), wrong per 100."""
  out = []
  for name, rows in d["results"].items():
    if not isinstance(rows, list):
      return None
    row = next((r for r in rows if r["operator"] == "trusting" and r["theta"] == 0.9), None)
    if row is None:
      return None
    out.append(f"{name} {row['car']:.3f} ({row['ceiling_car_scene']:.3f} / {row['ceiling_car']:.3f}), "
               f"{row['wrong_per_100']:.2f}")
  return "; ".join(out)


def _scaling(d: dict) -> str:
  plateau, ceil = d["bound"]["plateau"], d["ceilings"]
  known = {c: p for c, p in plateau.items() if p is not None}
  runs = ", ".join(f"{c} {p:.3f}" for c, p in known.items())
  whole = ceil.get("whole_episode")
  text = (f"{runs} vs {ceil['perception']:.3f} (the c = {ceil['context']} window) and "
          f"{'not measured' if whole is None else f'{whole:.3f}'} (the whole episode; with the type "
          f"{ceil['type_past']:.3f})")
  if known and d["bound"]["plateau_spread"] <= 0.01 and max(known.values()) < ceil["perception"]:
    text += ": within 0.01 of each other, all below what the window's information allows"
  return text


def _fastest(d: dict) -> str:
  best = min(d["ours"], key=lambda r: r["ms"])
  return f"{best['ms']:.2f} on {best.get('device_kind')}"


E = "experiments/results/"
B = "benchmarks/results/"
WHOLE_EPISODE = "accuracy_ceiling_gm_memory64.json"   # the observer's ceiling (data_scaling.WHOLE_MEMORY actions)

RESULTS = (
    Row("best future-action accuracy on `gm` knowing the sequence type (the operator's intent) / with only the "
        "background and last c actions", E + "accuracy_ceiling_gm.json",
        lambda d: f"{d['oracle_upper_bound_accuracy']:.3f} / {d['achievable_lower_bound_accuracy']:.3f}",
        "python experiments/accuracy_ceiling.py --dataset gm"),
    Row("... without the type, watching the whole episode (perfect perception, all past actions): any observer's "
        "ceiling", E + WHOLE_EPISODE, lambda d: _f(d["exact"]["accuracy"]["perception"]),
        "python experiments/accuracy_ceiling.py --dataset gm --memory 64"),
    Row("held-out future-action accuracy, `gm`, shipped 64×64 model", "sats_jax/assets/gm/bundle.json",
        lambda d: _f(d["heldout_future_action_accuracy"]),
        "python experiments/train_bundled.py --dataset gm", "~0.95"),
    Row("HMM baseline on the same held-out windows (network argmax)", E + "hmm_baseline.json",
        lambda d: f"{d['hmm_accuracy']:.3f} ({d['sats_argmax_accuracy']:.3f})",
        "python experiments/hmm_baseline.py", "0.3687"),
    *(Row(f"CAR, `{n}`{' stand-in (unseen look), the `gm` model' if n == 'real' else ''}: mean ± std over 5 "
          f"missions of 40 tasks (target ≥ {target})", E + "car.json", lambda d, n=n: _seed_mean(d, n),
          "python experiments/car.py", paper)
      for n, target, paper in (("gm", "0.95", "0.9342 (mean of its datasets)"), ("wb", "0.98", "0.9627"),
                               ("pb", "0.99", "0.9614"), ("real", "0.92", "Table 1, real robot"))),
    Row("paper network trained on `gm` against the clock: held-out accuracy", E + "train_gm_paper.json",
        lambda d: f"{d['heldout_future_action_accuracy']:.3f} after {d['train_seconds']:.0f} s",
        "bash benchmarks/gpu_suite.sh train", "~0.95 after 30–35 h"),
    Row("what bounds that accuracy: plateau per condition (fixed split / fresh stream / stream, fg_weight 5) vs "
        "the Bayes rules of perfect perception of the c frames + actions and of the whole episode",
        E + "data_scaling.json", _scaling,
        "bash benchmarks/gpu_suite.sh scaling (SCALING_CONDITION=fixed, stream, stream_fg5), then "
        "python experiments/data_scaling.py --merge ..."),
    Row("... its CAR", E + "car_gm_paper.json", lambda d: f"{d['car']:.3f} ({d['tasks_completed']} tasks)",
        "bash benchmarks/gpu_suite.sh train"),
    Row("whole wall / whole pyramid / pyramid from a wrong start: CAR", E + "builders.json",
        lambda d: f"{d['car_wb']:.3f} / {d['car_pb']:.3f} / {d['car_pyramid_wrong_start']:.3f}",
        "python experiments/builders.py", "0.9627 / 0.9614 / —"),
    Row("tasks in 20 min: manual, 1 robot / SATS, 3 robots / text-only, 1 robot", E + "throughput.json",
        lambda d: " / ".join(str(_throughput(d, n)) for n in ("manual, 1 robot", "SATS, 3 robots",
                                                              "SATS text-only, 1 robot")),
        "python experiments/throughput.py", "+92.05 % with 3 robots; text-only below manual"),
    Row("robots one operator can serve", E + "throughput.json", _saturation, "python experiments/throughput.py"),
    Row("Dice of the accepted future FG, SATS vs MOG2 (`gm`)", E + "segmentation.json",
        lambda d: f"{d['dice_sats']:.3f} vs {d['dice_mog']:.3f}", "python experiments/segmentation.py",
        "SATS above MOG"),
    Row("waypoint error, SATS vs MOG2 (`gm`, px)", E + "waypoints.json",
        lambda d: f"{d['error_sats_px']:.2f} vs {d['error_mog_px']:.2f}", "python experiments/waypoints.py",
        "SATS below MOG"),
    Row("unseen yaws and backgrounds: worst CAR / worst future-action accuracy", E + "unseen.json",
        lambda d: (f"{d['worst_yaw']['car']['value']:.3f} (yaw {d['worst_yaw']['car']['yaw']:+.0f}°) / "
                   f"{d['worst_yaw']['future_action_accuracy']['value']:.3f} "
                   f"(yaw {d['worst_yaw']['future_action_accuracy']['yaw']:+.0f}°)"),
        "python experiments/unseen.py", "performs relatively well"),
    Row("3-DoF vs 4-DoF after equal training: accuracy", E + "scalability.json",
        lambda d: (f"{d['worlds']['3-DoF']['final_accuracy']:.3f} vs {d['worlds']['4-DoF']['final_accuracy']:.3f} "
                   f"({d['image_size']}×{d['image_size']}, {d['train_seconds']:.0f} s each)"),
        "python experiments/scalability.py", "23 h vs 33 h of training"),
    Row("prediction latency, one robot, fastest of ours (ms)", E + "runtime.json", _fastest,
        "python experiments/runtime.py", "~250 (GTX 1080 Ti)"),
    Row("held-out ECE of the shown p, raw → calibrated, whole / prefix event: `gm`; `wb`; `pb`; `real`",
        E + "calibration.json", _calibration, "python experiments/calibration.py --fit --datasets gm,wb,pb,real"),
    Row("held-out ECE of P(first m steps right), pooled (worst bucket of m; targets ≤ 0.03, ≤ 0.05): `gm`; `wb`; "
        "`pb`; `real`", E + "calibration.json", _steps, "python experiments/calibration.py --fit --datasets gm,wb,pb,real"),
    Row("the conformal next-move list at 0.9 (target: 0.9 within 0.02 in ≤ 3 rows of 5): coverage and mean rows",
        E + "calibration.json", _next_move, "python experiments/calibration.py --fit --datasets gm,wb,pb,real"),
    Row("handing over n*(0.9) steps unchecked: CAR (hand-over ceiling, scene + past / type + past), wrong "
        "autonomous commands per 100 (targets ≥ 0.95 × ceiling, ≤ 2): `gm`; `real`; `wb`; `pb`", E + "trust.json",
        _trust, "python experiments/trust.py"),
    Row("fine-tuned on recorded `real`-look missions: `real` CAR before → after", E + "finetune_real.json",
        lambda d: f"{d['car_before']:.3f} → {d['car_after']:.3f} ({d['recorded_tasks']} tasks, "
                  f"{d['finetune_steps']} steps)", "python experiments/finetune.py"),
    Row("junctions (`wb`): the top suggestion's first action right", E + "junctions.json",
        lambda d: _f(d["models"][0]["junction"]["top1_accuracy"]), "python experiments/junctions.py"),
    Row("t-SNE of the LSTM state: silhouette by sequence type", E + "tsne.json", lambda d: _f(d["silhouette"]),
        "python experiments/tsne.py", "Fig. 8: types cluster"),
)

BENCHMARKS = tuple(
    row for device in (H100, H200) for row in (
        Row("gm physics steps/s (MJX, target ≥ 5M on one H100)", B + f"world_throughput_{device}.json",
            lambda d: f"{_m(d['best']['gm_physics_steps_per_s'] if 'best' in d else max(r['physics_steps_per_s'] for r in d['physics']))}"
                      f" (B={max(d['physics'], key=lambda r: r['physics_steps_per_s'])['batch']})",
            "bash benchmarks/gpu_suite.sh world"),
        Row("rendered 64×64 RGB + segmentation frames/s (target ≥ 1M)", B + f"world_throughput_{device}.json",
            lambda d: _m(d["best"]["gm_frames_per_s"]) if (d.get("best") or {}).get("gm_frames_per_s") else None,
            "bash benchmarks/gpu_suite.sh world", fallbacks=(B + f"world_render_{device}.json",)),
        Row("full `gm` dataset (2,200 sequences) in one process: compiled / with the compile (s; target ≤ 30)",
            B + f"dataset_generation_{device}.json",
            lambda d: f"{d['mjx_steady_s']:.1f} / {d['mjx_first_run_s_incl_compile']:.1f}",
            "bash benchmarks/gpu_suite.sh generation"),
        Row("11,000 `gm` sequences (5× the paper's) through the store: episodes/s, steady (target ≥ 200)",
            B + f"dataset_generation_11000_{device}.json", lambda d: f"{d['mjx_episodes_per_s']:.0f}",
            "bash benchmarks/gpu_suite.sh generation"),
        Row("decoder, one robot, 64×64, L=20, k=5: p50 vs the reference (target ≥ 100×)",
            B + f"decoder_speed_{device}.json",
            lambda d: f"{d['jax_p50_ms']:.2f} ms vs {d['reference_p50_ms']:,.0f} ms ({d['speedup_p50']:.0f}×)",
            "bash benchmarks/gpu_suite.sh decoder"),
        Row("decoder batched, 1,024 robots, robots/s (target ≥ 10,000)", B + f"decoder_speed_{device}.json",
            lambda d: _gathers(d), "bash benchmarks/gpu_suite.sh decoder", fallbacks=(B + f"decoder_gather_{device}.json",)),
        Row("end to end, paper network + decode, one robot, p50 (target ≤ 2 ms)", B + f"decoder_e2e_{device}.json",
            lambda d: _e2e(d),
            "bash benchmarks/gpu_suite.sh decoder"),
        Row("paper network training samples/s", B + f"train_throughput_{device}.json",
            lambda d: _k(max(r.get("samples_per_s") or 0 for r in d.get("rows", [{}]))),
            "python benchmarks/train_throughput.py"),
    )) + (
    Row("MuJoCo C backend, one world: gm physics steps/s", B + f"world_render_{H100}.json",
        lambda d: _k(next(r["physics_steps_per_s"] for r in d["cpu_backend"] if r["scene"] == "gm")),
        "python benchmarks/world_throughput.py --parts cpu"),
    Row("one robot's prediction + decode on the CPU, 2 cores: the assistant's call / the window path, p50 "
        "(target ≤ 50 ms)", B + "cpu_latency.json",
        lambda d: (f"{d['p50_ms']:.0f} / {d['window_p50_ms']:.0f} ms at {d['image_size']}×{d['image_size']} "
                   f"({d['checkpoint']}; decode alone {d['decode_p50_ms']:.0f} ms"
                   + _host_cpu(d, "; ") + ")"),
        "python benchmarks/cpu_latency.py"),
    Row("`sats demo`, 3 tasks, first run (empty compilation cache), 2 cores: wall time (target ≤ 5 min)",
        B + "demo_time.json",
        lambda d: f"{d['wall_s']:.0f} s at {d['image_size'][0]}×{d['image_size'][1]} ({d['model']})",
        "python benchmarks/demo_time.py"),
    Row("cheaper solver settings on the CPU: MJX `i2l2p` vs `i4l4p` steps/s", B + "world_solvers_cpu.json",
        lambda d: " vs ".join(_k(next(r["physics_steps_per_s"] for r in d["physics"] if r["solver"] == s))
                              for s in ("i2l2p", "i4l4p")),
        "python benchmarks/world_throughput.py --parts physics --scenes gm --batches 256 --solvers i4l4p,i2l2p"),
    Row("the same on one H100 (B=65536)", B + f"world_solvers_{H100}.json",
        lambda d: " vs ".join(_m(next(r["physics_steps_per_s"] for r in d["physics"] if r["solver"] == s))
                              for s in ("i2l2p", "i4l4p")),
        "python benchmarks/world_throughput.py --parts physics --scenes gm --batches 65536 --solvers i4l4p,i2l2p"),
)

def _e2e(d: dict) -> str:
  """One robot end to end: the default beside the previous default and bfloat16 (a file of the variant grid
  that preceded them: its best and its unroll-1 rows)."""
  got = d.get("e2e_variants") or {}
  if "default" in got:
    return _variants(d, ("default", "previous_default", "bfloat16"))
  if d.get("e2e_best_variant"):
    return (f"best `{d['e2e_best_variant']}` {d['e2e_best_p50_ms']:.2f} ms; "
            + _variants(d, ("float32/unroll_1", "bfloat16/unroll_1")))
  return f"fp32 {d['e2e_p50_ms']:.2f} ms, bf16 {d['e2e_bf16_p50_ms']:.2f} ms"


def _gathers(d: dict) -> str | None:
  """The batched rows by plane_gather: the default (``pallas`` on a GPU) against ``take``; a file made while
  ``onehot`` was the GPU's default (``decoder_gather_<device>.json``) gives both of those; an older one ``take``."""
  if "1024_kernel" in (d.get("batched") or {}):
    return (f"default {_k(d.get('robots_per_s_1024'))}, `kernel` (a step as one Pallas kernel, removed) "
            f"{_k(d['batched']['1024_kernel'].get('robots_per_s'))}")
  if "1024_unroll1" in (d.get("batched") or {}):
    assistant = d["batched"].get("1024_assistant", {})
    oom = "RESOURCE_EXHAUSTED" in str(assistant.get("error"))
    return (f"default {_k(d.get('robots_per_s_1024'))}, `unroll_1` (the previous default) "
            f"{_k(d['batched']['1024_unroll1'].get('robots_per_s'))}, the assistant's rules "
            + ("out of device memory" if oom else _k(assistant.get("robots_per_s"))))
  if d.get("robots_per_s_1024_take") is not None:
    return f"default {_k(d.get('robots_per_s_1024'))}, `take` {_k(d['robots_per_s_1024_take'])}"
  if d.get("robots_per_s_1024_pallas") is not None:
    return (f"`pallas` (now the default) {_k(d['robots_per_s_1024_pallas'])}, "
            f"`onehot` (removed) {_k(d.get('robots_per_s_1024_onehot'))}")
  if d.get("robots_per_s_1024_onehot") is not None:   # succeeded by that device's decoder_gather file
    return None
  return f"`take` (then the default) {_k(d.get('robots_per_s_1024'))}"


BOUNDS = """\
## What bounds each figure

- **Physics** is bound by the constraint solver: every weld and contact row costs a solver iteration
  whether active or not, and the step peaks near B = 65,536 on an H100. `gm` and `real` run
  `i2l2p` (2 solver, 2 line-search iterations), measured against `i4l4p` in the table above; the
  position error of each setting against a converged solve is in
  [`solver_accuracy_cpu.json`](../benchmarks/results/solver_accuracy_cpu.json).
- **Dataset generation** is latency-bound: every sequence runs 57 padded actions × 55 substeps one
  after another; the steady run's split between the device rollout and the host's store is
  `mjx_steady_parts_s` in [`dataset_generation_{h100}.json`](../benchmarks/results/dataset_generation_{h100}.json).
- **One robot's decode and end-to-end step** are bound by dependent kernel launches, not bandwidth:
  the profile ([`profile_kernels_{h100}.json`](../benchmarks/results/profile_kernels_{h100}.json),
  target `e2e_one_fast`) finds the device busy {busy:.2f} of {wall:.2f} ms per call over {distinct} distinct
  kernels{decode_one}, and XLA's cost analysis of the same step counts {e2e_mb:.0f} MB, a bandwidth bound of
  {e2e_bound:,.0f} robots/s.
- **Batched decoding** is bound by the traffic of the beam's three float32 planes per pixel and branch
  ([H, W, E] × 3, 40 branches), gathered, propagated and written at each of the 19 steps. Each step
  must read the parents' planes and the step's transition plane and write the children's planes, and the
  children's FG planes once more for the backtrack: {dec_mb:.0f} MB per robot with the root's, a bound of {dec_bound:,.0f} robots/s at {tb_s:.2f} TB/s (XLA's cost
  analysis does not count the Pallas step's traffic). The default, whose Pallas step reads each parent plane
  and the step's transitions once and writes the FG planes the backtrack reads into their row of one trace
  in place (no per-step copy, no zeroed buffer), decodes {pallas:,.0f} robots/s, {frac:.0f} % of it
  ([`decoder_speed_{h100}.json`](../benchmarks/results/decoder_speed_{h100}.json)).
  The CPU compiler's counts ([`decoder_cost_cpu.json`](../benchmarks/results/decoder_cost_cpu.json)) take a
  gather's whole operand and overstate the traffic.
{cpu}"""

CPU_BOUND = """- **One robot on the CPU** ([`cpu_latency.json`](../benchmarks/results/cpu_latency.json), {size}×{size},
  {cpus} cores{host}): the window path's network alone (all c frames) takes {model:.0f} ms, {gflop:.1f} GFLOP by XLA's count ({rate:.0f} GFLOP/s,
  against {roof} for one large float32 matmul on the same host). Most of those FLOPs are the last transposed
  conv (one im2col matmul on a CPU), whose L × H × W × 100 outputs are softmaxed before the depth-to-space,
  on whole rows (`platform.Formulation.phase_softmax`); the same forward with the softmax of the logits takes
  {logits_softmax} ms.
  The decode takes {decode:.0f} ms. It must move {traffic:.0f} MB ({bound:.1f} ms at the
  {bandwidth:.0f} GB/s of one large copy), so it runs at {ratio:.0f}× its memory bound: 19 dependent steps of
  small fused loops, each reading its kept children's transition rows by one-hot matmuls (XLA's CPU gathers
  along the minor axis move one element at a time). The same robot through the vmapped program takes
  {vmapped:.0f} ms; `decode_batch` runs a batch of one as the unbatched `decode`. The assistant's call
  (`StreamInference`: one frame encoded) takes {p50:.0f} ms against {window:.0f} ms for the window path
  (all c frames encoded, then `decode_batch`); it runs the network and the decoder as two programs on a
  CPU, which take {split:.0f} ms where one program of both takes {one:.0f} ms. These times depend on the host's CPU, which the file names.{kept}
"""

FINDINGS = """\
## Questions answered and retired

The scripts that asked these were removed once answered; they and their result files are in git at
commit aef7fc0 (`git show aef7fc0:<path>`).

- *Would entry-major planes ([E, H, W]: a branch's plane one contiguous block) let the parent read fuse
  into the propagation?* No. `benchmarks/plane_layout_probe.py` timed one step's parent read +
  propagation for 1,024 robots on an H100, outputs equal: pixel-major `take` 7.77 ms, `onehot` 5.65 ms,
  entry-major 5.70 ms (transitions transposed per step) and 5.74 ms
  (`benchmarks/results/plane_layout_probe_nvidia_h100_80gb_hbm3.json`). `beam.py` keeps its layout.
- *How should a kept branch read its parent's planes?* Of the four XLA formulations timed for 1,024 robots
  on an H100, `onehot` (a one-hot product) was the fastest, 8,092 robots/s against `along` 7,218, `take`
  6,778 and `select` 2,288 (`decoder_speed_nvidia_h100_80gb_hbm3.json`), and `take` the fastest on the CPU. The Pallas
  step then beat `onehot` on the same H100, 9,788 against 8,043 robots/s, and one robot's end-to-end step
  took 3.26 against 3.68 ms (`bfloat16/unroll_5_cast_slots` with and without `_pallas`,
  `decoder_e2e_nvidia_h100_80gb_hbm3.json` at commit 10f8ac2), the same actions, probabilities and images, waypoints
  within 8e-6 px (`decoder_gather_nvidia_h100_80gb_hbm3.json`). One robot's decoder alone measured 2.46 against 2.23
  ms. `decode.default_plane_gather` picks `take` on a CPU and `pallas` elsewhere; the other three were
  removed. On a CPU, `take` reads along the planes' entry axis by one-hot matmuls (`beam.gather_beams`):
  the same numbers bit for bit, and one robot's 64×64 decode runs faster than with XLA's CPU gather.
- *What made the batched decoder's compile take minutes?* `benchmarks/decoder_compile_probe.py`
  compiled `decode_batch` at each commit of a range: a backtrack that chased parent pointers through an
  unrolled chain of 19 dependent gathers after the loop. Each branch now carries its lineage through the
  scan.
- *Which formulation should each entry point run by default?* The one each backend measured fastest,
  chosen in one place (`sats_jax.platform.FASTEST`, set through `DecodeConfig.impl` / `ModelConfig.impl`).
  The benchmark timed 28 one-robot end-to-end variants on an H100 (`decoder_e2e_nvidia_h100_80gb_hbm3.json`
  at commit d1096eb, `git show d1096eb:benchmarks/results/decoder_e2e_nvidia_h100_80gb_hbm3.json`): the
  fastest `bfloat16/unroll_5_cast_slots_pallas` 3.26 ms, then `_unroll_4` 3.57, `_unroll_all` 3.59,
  `_unroll_2` 3.69, `_unroll_1` 3.71 and `_unroll_10` 4.31 ms; forcing the LSTM's matvec rows (`_rows1`,
  `_rows2`) or inlining only the decoder (`_decode_all`) lost 0.1–1.6 ms; `float32/unroll_1`, then the
  default, 4.62 ms. One robot's decoder alone on the paper's rule (`decoder_speed_nvidia_h100_80gb_hbm3.json`
  at d1096eb): unroll 1 1.82 ms, all 2.03 ms; segment rule 2.05 and 2.09 ms. Kept: the default
  (then `RobotStream`, now `StreamInference`: the impl's unrolls, the window chosen on the host, params
  cast once), the previous default
  (`streaming.step` with unroll 1) and bfloat16; the decoder's default, unroll 1 and `take`. Removed with
  their flags: the unroll grid, `_rows<n>`, `_decode_<u>`, `--batched-unroll` and the batched
  `_take`/`_assistant_take`/`_unroll2` rows.
- *Do XLA's launch flags help the end-to-end step?* No. On an H100, with the same variants:
  `--xla_gpu_enable_pdl=true` 2.43 ms against 2.52 ms by default, within the spread of two hosts
  (`benchmarks/results/decoder_e2e_nvidia_h100_80gb_hbm3_pdl.json`, `_single.json`); command buffers
  for loops (`WHILE,CONDITIONAL`) bf16 4.99 ms and none at all 6.00 ms, against the default's 4.44 ms
  of the same tree (`_command_buffer_while.json`, `_no_command_buffer.json`,
  `decoder_e2e_nvidia_h100_80gb_hbm3.json`). `benchmarks/compare_outputs.py` checked that such runs
  agree: actions equal, probabilities within 3e-8.
- *Does a whole decoder step as one Pallas kernel pay?* Not on an H100. `plane_gather="kernel"`
  (removed: `git show 10bdf81:sats_jax/decode/step_kernel.py`) ran each step as one Triton kernel. Every
  program finished the step before from the programs' partial sums, read the fork rows, selected the kept
  children and propagated its share of the pixels. It was exact: actions and valid flags equal to the
  default's, probabilities within 1e-8, and its tests (brute force, the reference) passed. It was slower
  everywhere, measured beside the default at 10bdf81 (`decoder_speed_nvidia_h100_80gb_hbm3.json`,
  `decoder_e2e_nvidia_h100_80gb_hbm3.json`, `profile_kernels_nvidia_h100_80gb_hbm3.json`): one robot 2.17
  against 1.92 ms on the paper's rule and 2.89 against 2.09 ms on the assistant's, 1,024 robots 10,076
  against 14,431 robots/s, end to end 3.98 against 3.42 ms. Its steps took 23–45 µs of device time each:
  the selection is a chain of dependent reductions inside one program, longer than a whole XLA step.
  All L steps in one kernel would need a barrier across programs at every step (each step reads the sums
  of all the pixels of the one before), which Triton does not have. A step's data does not fit one SM's
  228 KB of shared memory either: one transition plane (64·64·10·10 float32) is 1.6 MB and the beam's
  planes 2 MB.
- *Should a GPU run the network in bfloat16 by default?* Not yet. One robot's end-to-end step took
  2.56 ms p50 in bfloat16 and 2.56 ms in float32 on an H200 at 8cee656 (`decoder_e2e_nvidia_h200.json`),
  and 2.51 against 2.75 ms on an H100 at fe238be (`decoder_e2e_nvidia_h100_80gb_hbm3.json`): at most a
  tenth, because the step waits on its launches (the table above). bfloat16 changes the predictions; the
  default stays float32 until held-out accuracy and CAR in bfloat16 are measured equal to float32's.
- *Should one robot's decode use `take` on a GPU?* Not yet. `take` decoded one robot 0.74 against 0.82 ms
  (the paper's rule) and 0.85 against 0.92 ms (the assistant's) on the H100 at fe238be
  (`decoder_speed_nvidia_h100_80gb_hbm3.json`), and 0.87 against 0.96 and 0.96 against 1.00 ms on the H200
  at 8cee656 (`decoder_speed_nvidia_h200.json`; the files' `variants` rows). The end-to-end step, which decodes inside the network's
  program, has not been timed with it, and for two robots or more `decode_batch` keeps the Pallas step.
"""


def _load(path: Path) -> dict | None:
  try:
    return json.loads(path.read_text())
  except (OSError, json.JSONDecodeError):
    return None


def _commit(d: dict) -> str:
  c = str(d.get("git_commit") or d.get("commit") or "?")
  return c[:7] + ("-dirty" if c.endswith("-dirty") else "")


def _cell(text: str) -> str:
  return str(text).replace("|", "\\|").replace("\n", " ")


# The rows the README shows (by question), with the number and the paper's or the device only.
README_RESULTS = (*(r.question for r in RESULTS if r.question.startswith("CAR, `")),
                  "held-out future-action accuracy, `gm`, shipped 64×64 model",
                  "HMM baseline on the same held-out windows (network argmax)",
                  "whole wall / whole pyramid / pyramid from a wrong start: CAR",
                  "tasks in 20 min: manual, 1 robot / SATS, 3 robots / text-only, 1 robot",
                  "Dice of the accepted future FG, SATS vs MOG2 (`gm`)", "waypoint error, SATS vs MOG2 (`gm`, px)",
                  "prediction latency, one robot, fastest of ours (ms)",
                  "held-out ECE of the shown p, raw → calibrated, whole / prefix event: `gm`; `wb`; `pb`; `real`",
                  *(r.question for r in RESULTS if r.question.startswith(("held-out ECE of P(first m", "the conformal "
                                                                          "next-move", "handing over n*"))),
                  "fine-tuned on recorded `real`-look missions: `real` CAR before → after")
README_BENCHMARKS = ("gm physics steps/s (MJX, target ≥ 5M on one H100)",
                     "full `gm` dataset (2,200 sequences) in one process: compiled / with the compile (s; target ≤ 30)",
                     "decoder, one robot, 64×64, L=20, k=5: p50 vs the reference (target ≥ 100×)",
                     "decoder batched, 1,024 robots, robots/s (target ≥ 10,000)",
                     "end to end, paper network + decode, one robot, p50 (target ≤ 2 ms)",
                     "one robot's prediction + decode on the CPU, 2 cores: the assistant's call / the window path, p50 "
                     "(target ≤ 50 ms)")


READ_ERRORS = (KeyError, TypeError, ValueError, StopIteration, IndexError)


def _pick(row: Row, root: Path) -> tuple[str, dict | None]:
  """The file a row reads: the first of ``path`` and its fallbacks that exists and holds its value (None: none
  does)."""
  for path in (row.path,) + row.fallbacks:
    d = _load(root / path)
    if d is None:
      continue
    try:
      if row.value(d) is None:
        continue
    except READ_ERRORS:
      pass             # shown as unreadable, from this file
    return path, d
  return row.path, None   # absent, or a file that predates the question: not measured yet


def table(rows: tuple[Row, ...], root: Path, with_paper: bool, short: bool = False, link: str = "../") -> list[str]:
  """One Markdown table: a line per row, its number linked to its JSON (``short``: no commit, no command)."""
  head = "| question | ours | " + ("paper | " if with_paper else "") + ("device |" if short and not with_paper else
                                                                        "" if short else "device | commit | command |")
  head = head.rstrip()
  lines = [head, "|" + "---|" * (head.count("|") - 1)]
  for row in rows:
    path, d = _pick(row, root)
    if d is None:
      ours, device, commit, command = "not measured yet", "—", "—", row.command
    else:
      try:
        ours = f"[{row.value(d)}]({link}{path})"
      except READ_ERRORS as e:
        ours = f"[unreadable: {type(e).__name__} {e}]({link}{path})"
      device = d.get("device_kind") or d.get("device") or "?"
      commit = _commit(d)
      command = d.get("command") or row.command
    paper = f"{_cell(row.paper) or '—'} | " if with_paper else ""
    if short:
      lines.append((f"| {_cell(row.question)} | {_cell(ours)} | {paper}" + ("" if with_paper else
                                                                             f"{_cell(device)} |")).rstrip())
    else:
      lines.append(f"| {_cell(row.question)} | {_cell(ours)} | {paper}{_cell(device)} | {commit} | "
                   f"`{_cell(command)}` |")
  return lines


def _block(text: str, name: str, lines: list[str]) -> str:
  """``text`` with what lies between ``<!-- name:begin -->`` and ``<!-- name:end -->`` replaced by ``lines``."""
  begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
  if begin not in text or end not in text:
    raise ValueError(f"README.md lacks the markers {begin} ... {end}")
  head, rest = text.split(begin, 1)
  return head + begin + "\n" + "\n".join(lines) + "\n" + end + rest.split(end, 1)[1]


def readme(root: Path) -> str | None:
  """README.md with its two tables rewritten (None where there is no README, as in a test's tree)."""
  path = root / "README.md"
  if not path.is_file():
    return None
  pick = lambda rows, names: tuple(r for n in names for r in rows if r.question == n)  # noqa: E731
  text = _block(path.read_text(), "results", table(pick(RESULTS, README_RESULTS), root, True, short=True, link=""))
  return _block(text, "benchmarks", table(pick(BENCHMARKS, README_BENCHMARKS), root, False, short=True, link=""))


def _decode_bytes(size: dict) -> int:
  """The batched decoder's traffic per robot, counted by hand: each of the L - 1 steps reads the parents'
  three float32 planes (P(BG), P(RA), P(FG): [H, W, 8 x beam_per_state]) and the step's transition plane and
  writes the children's planes, and their FG planes once more into the trace the backtrack reads; the root
  reads its transitions and writes its planes and its row of the trace."""
  planes = 3 * size["height"] * size["width"] * 8 * size["beam_per_state"] * 4
  plane = size["height"] * size["width"] * size["states"] ** 2 * 4
  return size["length"] * (plane + planes + planes // 3) + (size["length"] - 1) * planes


def _bandwidth_gbs(device: str) -> float:
  if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
  from benchmarks.common import BANDWIDTH_GBS  # pylint: disable=g-import-not-at-top
  return BANDWIDTH_GBS[device]


TARGETS_HEAD = """## The default configuration against its targets

One card, one run of `bash benchmarks/gpu_suite.sh decoder` and `profile` at the same commit ({device},
[`decoder_speed_{slug}.json`](../benchmarks/results/decoder_speed_{slug}.json),
[`decoder_e2e_{slug}.json`](../benchmarks/results/decoder_e2e_{slug}.json),
[`profile_kernels_{slug}.json`](../benchmarks/results/profile_kernels_{slug}.json)), each default beside the
previous default of the same run; the CPU row from [`cpu_latency.json`](../benchmarks/results/cpu_latency.json).
The memory bound is the traffic at the card's {tb_s:.2f} TB/s (`benchmarks.common.BANDWIDTH_GBS`); the
device-busy time is the profile's sum of kernel time per call, what one robot would take with no gap between
its launches.

| target | default | previous default | bound | default / bound |
|---|---|---|---|---|
"""


def _targets(root: Path) -> str:
  """The issue's four targets, each as measured against its bound, from the newest GPU decoder run."""
  runs = []
  for device in (H100, H200):
    speed, e2e = _load(root / B / f"decoder_speed_{device}.json"), _load(root / B / f"decoder_e2e_{device}.json")
    prof = (_load(root / B / f"profile_kernels_{device}.json") or {}).get("targets", {})
    if speed and e2e and prof and speed.get("git_commit") == e2e.get("git_commit") == (
        _load(root / B / f"profile_kernels_{device}.json") or {}).get("git_commit"):
      runs.append((str(speed.get("date")), device, speed, e2e, prof))
  if not runs:
    return ""
  _, device, speed, e2e, prof = max(runs)
  gbs = _bandwidth_gbs(device)
  busy = lambda t: next(iter(prof[t]["lines"].values()))["ms_per_call"]  # noqa: E731
  mem_ms = lambda t: prof[t]["cost"]["bytes_accessed"] / (gbs * 1e9) * 1e3  # noqa: E731
  variants = speed["variants"]
  e2e_v = e2e["e2e_variants"]
  batched, bound = speed["batched"], gbs * 1e9 / _decode_bytes(speed["sizes"])
  rate = speed["robots_per_s_1024"]
  rows = [
      f"| one robot end to end, p50 ≤ 1.5 ms | {e2e_v['default']['p50_ms']:.2f} ms | "
      f"{e2e_v['previous_default']['p50_ms']:.2f} ms | device busy {busy('e2e_one_fast'):.2f} ms; memory "
      f"{mem_ms('e2e_one_fast'):.2f} ms (XLA's count) | {e2e_v['default']['p50_ms'] / busy('e2e_one_fast'):.1f}× "
      f"the busy time |",
      f"| the decoder alone, one robot, p50 ≤ 0.5 ms (the assistant's rules) | "
      f"{variants['assistant/default']['p50_ms']:.2f} ms | {variants['assistant/unroll_1']['p50_ms']:.2f} ms | "
      f"device busy {busy('decoder_one'):.2f} ms | {variants['assistant/default']['p50_ms'] / busy('decoder_one'):.1f}× "
      f"the busy time |",
      f"| batched decoder, 1,024 robots ≥ 40,000 robots/s | {rate:,.0f} robots/s | "
      f"{batched['1024_unroll1']['robots_per_s']:,.0f} robots/s | memory {bound:,.0f} robots/s "
      f"({_decode_bytes(speed['sizes']) / 1e6:.0f} MB a robot) | {100 * rate / bound:.0f} % of it |",
  ]
  cpu = _load(root / B / "cpu_latency.json") or {}
  if cpu.get("model_gflop") and cpu.get("host_matmul_gflop_s") and cpu.get("decode_bandwidth_bound_ms"):
    cpu_bound = cpu["model_gflop"] / cpu["host_matmul_gflop_s"] * 1e3 + cpu["decode_bandwidth_bound_ms"]
    rows.append(f"| 2-core CPU, one robot, p50 ≤ 50 ms | {cpu['p50_ms']:.1f} ms | — | the window forward's FLOPs "
                f"(all c frames encoded, more than the call's one) at the host's matmul rate + the decode's traffic "
                f"at its copy rate: {cpu_bound:.1f} ms | "
                f"{cpu['p50_ms'] / cpu_bound:.1f}× |")
  return TARGETS_HEAD.format(device=speed.get("device_kind"), slug=device, tb_s=gbs / 1e3) + "\n".join(rows) + "\n"


def _bounds(root: Path) -> str:
  prof = (_load(root / B / f"profile_kernels_{H100}.json") or {}).get("targets", {})
  speed = _load(root / B / f"decoder_speed_{H100}.json") or {}
  if not prof or not speed:
    return "## What bounds each figure\n\nNot measured yet: `bash benchmarks/gpu_suite.sh profile` and `decoder`.\n"
  e2e = prof["e2e_one_fast"]
  e2e_line = next(iter(e2e["lines"].values()))
  size = speed["sizes"]
  decode_bytes = _decode_bytes(size)
  decode_bound = _bandwidth_gbs(H100) * 1e9 / decode_bytes
  one = prof.get("decoder_one")
  one_line = next(iter(one["lines"].values())) if one else None
  decode_one = (f" (target `decoder_one`, the decode alone: {one_line['ms_per_call']:.2f} of "
                f"{one['wall_ms_per_call']:.2f} ms over {one_line['distinct']})" if one else "")
  pallas = speed.get("robots_per_s_1024") or float("nan")
  cpu = _load(root / B / "cpu_latency.json") or {}
  nan = float("nan")
  cpu_text = CPU_BOUND.format(
      size=cpu["image_size"], cpus=cpu["cpu_count"], model=cpu["model_p50_ms"], decode=cpu["decode_p50_ms"],
      host=_host_cpu(cpu, ", "),
      roof=f"{cpu['host_matmul_gflop_s']:.0f} GFLOP/s" if cpu.get("host_matmul_gflop_s") else "not measured",
      gflop=cpu.get("model_gflop", nan), rate=cpu.get("model_gflop_per_s", nan),
      logits_softmax=(f"{cpu['model_logits_softmax_p50_ms']:.0f}" if cpu.get("model_logits_softmax_p50_ms")
                      else "not measured"),
      traffic=cpu["decode_traffic_mb"], bound=cpu["decode_bandwidth_bound_ms"], bandwidth=cpu["host_copy_gb_s"],
      ratio=cpu["decode_p50_ms"] / cpu["decode_bandwidth_bound_ms"],
      vmapped=cpu.get("decode_vmapped_p50_ms", nan), window=cpu.get("window_p50_ms", nan), p50=cpu["p50_ms"],
      split=cpu.get("stream_split_p50_ms", nan), one=cpu.get("stream_one_program_p50_ms", nan),
      kept=(" Freed host memory stays in the process (`platform.keep_host_memory`, as `sats` runs it): with "
            "glibc's defaults each call faults its tens of MB of XLA buffers in again "
            "(`cpu_latency.py --allocator default` measures that)." if cpu.get("host_memory_kept") else ""),
  ) if "decode_bandwidth_bound_ms" in cpu else ""
  return BOUNDS.format(cpu=cpu_text, h100=H100, busy=e2e_line["ms_per_call"], wall=e2e["wall_ms_per_call"],
                       distinct=e2e_line["distinct"], e2e_mb=e2e["cost"]["bytes_accessed"] / 1e6,
                       e2e_bound=e2e["cost"]["memory_bound_robots_per_s"], dec_mb=decode_bytes / 1e6,
                       dec_bound=decode_bound, pallas=pallas, frac=100 * pallas / decode_bound,
                       tb_s=_bandwidth_gbs(H100) / 1e3, decode_one=decode_one)


def _accuracy_bound(root: Path) -> str:
  """What bounds held-out accuracy on gm, in words, from data_scaling.json and the ceilings it names (empty
  where one is absent)."""
  d = _load(root / E / "data_scaling.json")
  window_file, whole_file = _load(root / E / "accuracy_ceiling_gm.json"), _load(root / E / WHOLE_EPISODE)
  if not d or not d.get("ceilings") or not d.get("bound") or not window_file or not whole_file:
    return ""
  runs, ceil, b = d["runs"], d["ceilings"], d["bound"]
  known = {k: p for k, p in b["plateau"].items() if p is not None}
  if not known or "whole_episode" not in ceil:
    return ""
  c, memory, exact = ceil["context"], whole_file["memory"], whole_file["exact"]["accuracy"]
  window, whole = ceil["perception"], ceil["whole_episode"]
  rows = "; ".join(f"`{k}` {runs[k]['distinct_episodes']:,} distinct episodes, {runs[k]['final_step']:,} steps, "
                   f"plateau {p:.3f}" for k, p in known.items())
  limits = sorted({f"{r['time_limit_s']:.0f}" for r in runs.values()})
  evals = sorted({len(r["evaluations"]) for r in runs.values()})
  spread = b["plateau_spread"]
  gaps = [window - p for p in known.values()]
  target, rule = window_file["target"], window_file["target_rule"]
  text = f"""## What bounds held-out accuracy on `gm`

[`data_scaling.json`](../experiments/results/data_scaling.json) trains the paper network at 64×64, one run a
condition, each for {' / '.join(limits)} s on the training clock ({d.get('device_kind')}), evaluated on the same
held-out windows: {rows}. The plateau is the mean held-out accuracy over the second half of a run's clock
(each run was evaluated {evals[0]}–{evals[-1]} times in all); the runs are compared at equal time, not equal steps. The plateaus lie within
{spread:.3f} of each other{', so neither more distinct episodes nor the loss weighting moved them' if spread <= 0.01 else ''}.

The exact Bayes rules over the generator bound what any predictor can do with a given input
([`accuracy_ceiling_gm.json`](../experiments/results/accuracy_ceiling_gm.json),
[`{WHOLE_EPISODE}`](../experiments/results/{WHOLE_EPISODE})):

- the network's input, the last c = {c} frames and actions, perceived perfectly (background, built state,
  carriage position, rotation): {window:.3f};
- the whole episode so far, perceived perfectly ({memory} past actions): {whole:.3f}, the ceiling of any predictor
  that watches the robot; the background and the {memory} past actions alone reach {exact['background_last_c']:.3f},
  against {window_file['exact']['accuracy']['background_last_c']:.3f} with the last {c};
- the upper bound, {ceil['type_past']:.3f}, also knows the sequence type, that is the operator's intent: on `gm`
  several types share their actions until they part, and what the frames show (background, carriage,
  rotation) does not tell them apart before (the type with only the last {c} actions reaches
  {window_file['exact']['accuracy']['type_last_c']:.3f}).

The plateaus are {100 * min(b['fraction_of_perception'].values()):.1f}–{100 * max(b['fraction_of_perception'].values()):.1f} % of the window's
ceiling and {100 * min(b['fraction_of_whole_episode'].values()):.1f}–{100 * max(b['fraction_of_whole_episode'].values()):.1f} % of the observer's. The
{min(gaps):.3f}–{max(gaps):.3f} left below the window's ceiling is the network's (perception or optimisation), which more
data did not close; a longer input can raise the perfect-perception ceiling by {whole - window:.4f} only.
"""
  if target > whole:
    text += f"""The accuracy target, {target:.3f} ({rule}), is above what any predictor that does not know the operator's
intent can reach on this metric.
"""
  return text


def render(root: Path = ROOT) -> dict[str, str]:
  """{relative path: text} of the two generated documents."""
  note = "<!-- Written by `python experiments/report.py` from the JSONs it links; edit the script, not this file. -->"
  results = [
      "# Results", "", note, "",
      "Every number is read from the JSON it links, which also holds the full command and settings. The "
      "operators are simulated (`sats_jax.assist.operators`), so CAR and throughput depend on their "
      "written-down rules and timings. The paper column quotes A. Akay and Y. S. Akgul, \"An End-to-End "
      "Stochastic Action and Visual Estimation System Towards Autonomous Teleoperation\", IEEE Access, 2022.", "",
      *table(RESULTS, root, with_paper=True), "", _accuracy_bound(root)]
  benchmarks = [
      "# Benchmarks", "", note, "",
      "One row per question and device; each number links its JSON (command, commit, device, date). "
      "Timings compare only within one file: the same program has run measurably apart on two hosts "
      "of the same GPU, and an H200 has more memory bandwidth than an H100.", "",
      *table(BENCHMARKS, root, with_paper=False), "", _targets(root), _bounds(root), FINDINGS]
  docs = {"docs/results.md": "\n".join(results), "docs/benchmarks.md": "\n".join(benchmarks)}
  text = readme(root)
  return docs if text is None else {**docs, "README.md": text}


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--check", action="store_true", help="exit 1 if a committed document differs")
  args = parser.parse_args(argv)
  stale = []
  for rel, text in render().items():
    path = ROOT / rel
    if args.check:
      if not path.is_file() or path.read_text() != text:
        stale.append(rel)
    else:
      path.parent.mkdir(parents=True, exist_ok=True)
      path.write_text(text)
      print(f"wrote {rel}")
  if stale:
    print(f"out of date: {', '.join(stale)} (run python experiments/report.py)", file=sys.stderr)
    return 1
  return 0


if __name__ == "__main__":
  sys.exit(main())
