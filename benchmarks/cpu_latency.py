"""One robot's prediction + decode on the CPU, with the shipped 64x64 ``gm`` model.

  python benchmarks/cpu_latency.py [--out FILE] [--repeats N] [--checkpoint DIR]
  python benchmarks/cpu_latency.py --quick            # a smoke run (few repeats, not written by default)

What an operator waits for after each command: the assistant's call
(``assistant.steady_call``, what ``Assistant.refresh`` runs: the new frame
pushed through the encoder and the LSTM of ``streaming.StreamInference``, the
L future rows and their decode with the assistant's rule: k = 5, fork at the
segment, stop at D) and, beside it, the window path (``WindowInference``, for
any ``Predictor``: the last c frames through the network, then
``decode_batch``) with its parts.  Frames come from a rendered ``gm`` task
(the default camera, the carried block moving).  Each call's wall time, after
two warm-up calls, gives ``p50_ms`` / ``p99_ms`` (the assistant's call, the
headline), ``stream_p50_ms`` (the same stream timed apart, beside its unroll
and split alternatives) and ``window_p50_ms``; ``decode_p50_ms`` is the
decoder alone on the window's prediction (``decode_vmapped_p50_ms``: through
the vmapped program of a batch, beside it).  Target: <= 50 ms p50 on 2 cores.

Writes ``benchmarks/results/cpu_latency.json`` (``image_size``, ``cpu_count``,
the command, commit, device and date).  The time does not depend on the
weights, so ``--checkpoint`` of any model of the shipped architecture (say one
trained a few steps: ``trained_steps``) measures what the shipped one costs.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks import common  # noqa: E402

TARGET_P50_MS = 50.0


def rendered_task(image_size: int, steps: int):
  """Frames [T, H, W, 3], segmentations [T, H, W] and actions [T] of a gm task (the CPU world)."""
  from sats_jax import actions as A  # pylint: disable=g-import-not-at-top
  from sats_jax.world import camera as K  # pylint: disable=g-import-not-at-top
  from sats_jax.world import make_world  # pylint: disable=g-import-not-at-top
  world = make_world("gm", "cpu")
  cam = K.CameraConfig(height=image_size, width=image_size)
  tables = K.geom_tables(world.sm)
  texture = K.make_backgrounds()[0]
  render = jax.jit(lambda xpos, xmat: K.render(tables, xpos, xmat, cam, 0.0, texture))
  script = A.parse_actions("G" + "R" * 10 + "F" * 10 + "D")
  state = world.reset(jax.random.key(0))
  frames, segs = [], []
  for a in script[:steps]:
    img = jax.device_get(render(*world.geom_poses(state)))   # the frame when the action is issued
    frames.append(img["rgb"])
    segs.append(img["seg"])
    state, _ = world.step(state, a, 1.0)
  return np.stack(frames), np.stack(segs), np.asarray(script[:steps], np.int32)


def copy_bandwidth_gb_s(megabytes: int = 256, repeats: int = 5) -> float:
  """This host's memory bandwidth as one large NumPy copy sees it (read + write), best of ``repeats``."""
  src = np.ones(megabytes * 2**20 // 8)
  dst = np.empty_like(src)
  best = min(_seconds(lambda: np.copyto(dst, src)) for _ in range(repeats))
  return 2 * src.nbytes / best / 1e9


def matmul_gflop_s(n: int = 1024, repeats: int = 10) -> float:
  """This host's float32 matmul rate through XLA (an n x n product, best of ``repeats``): the compute roof."""
  a = jax.numpy.ones((n, n), jax.numpy.float32)
  product = jax.jit(lambda x: x @ x)
  jax.block_until_ready(product(a))
  best = min(_seconds(lambda: jax.block_until_ready(product(a))) for _ in range(repeats))
  return 2 * n ** 3 / best / 1e9


def host_cpu() -> dict:
  """The CPU the numbers were measured on (``cpu_model``, ``cpu_vector_isa``): the latency depends on it."""
  info = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
  field = lambda name: next((line.split(":", 1)[1].strip() for line in info.splitlines()  # noqa: E731
                             if line.startswith(name)), "")
  flags = set(field("flags").split())
  isa = next((x for x in ("avx512f", "avx2", "avx", "sse4_2") if x in flags), None)
  return {"cpu_model": field("model name") or platform.processor() or platform.machine(), "cpu_vector_isa": isa}


def _seconds(fn) -> float:
  t0 = time.perf_counter()
  fn()
  return time.perf_counter() - t0


def decode_traffic_bytes(height: int, width: int, length: int, entries: int, states: int = 10) -> int:
  """The least a decode must move: each of the L - 1 steps reads its transitions and the three parent
  planes and writes the three child planes and the trace's image (float32)."""
  plane = height * width * entries * 4
  return (length - 1) * (height * width * states * states * 4 + 3 * plane + 4 * plane)


def interleaved_calls(fns: dict, repeats: int) -> dict:
  """Seconds of each call of each function (two warm-up calls each), the functions called in turn."""
  for fn in fns.values():
    for _ in range(2):
      jax.block_until_ready(fn())
  times = {name: [] for name in fns}
  for _ in range(repeats):
    for name, fn in fns.items():
      t0 = time.perf_counter()
      jax.block_until_ready(fn())
      times[name].append(time.perf_counter() - t0)
  return times


def percentiles(times_s) -> tuple[float, float]:
  ms = np.asarray(times_s) * 1e3
  return float(np.percentile(ms, 50)), float(np.percentile(ms, 99))


def logits_softmax_forward(formulations, predictor, window):
  """``predictor.predict``'s program compiled with ``phase_softmax`` off (the softmax of the logits, as a GPU
  takes it): the alternative ``model_logits_softmax_p50_ms`` times beside the default."""
  import dataclasses  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  impl = formulations.resolve(predictor.model_config.impl)
  default = formulations.FASTEST[impl]
  formulations.FASTEST[impl] = dataclasses.replace(default, phase_softmax=False)
  try:   # the formulation is read when the program is traced
    return jax.jit(P._Forward(predictor.model_config).fn).lower(predictor.params, *window).compile()
  finally:
    formulations.FASTEST[impl] = default


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", default=None, help="results JSON (default benchmarks/results/cpu_latency.json)")
  parser.add_argument("--checkpoint", default=None, help="a bundle or `sats train` workdir (default: the shipped gm)")
  parser.add_argument("--repeats", type=int, default=60, help="timed calls of each path")
  parser.add_argument("--quick", action="store_true", help="5 calls each; written only with --out")
  parser.add_argument("--allocator", choices=("kept", "default"), default="kept",
                      help="kept (default): freed host memory stays in the process, as `sats` runs "
                           "(platform.keep_host_memory); default: glibc's own settings")
  args = parser.parse_args(argv)
  from sats_jax import platform as formulations  # pylint: disable=g-import-not-at-top   (not the stdlib's)
  kept = formulations.keep_host_memory() if args.allocator == "kept" else False

  from sats_jax import decode as dec  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import assistant as AS  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import bundle  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  from sats_jax.assist import streaming  # pylint: disable=g-import-not-at-top

  path = Path(args.checkpoint) if args.checkpoint else bundle.bundled_for("gm")
  predictor = bundle.load_bundle(path) if bundle.is_bundle(path) else P.load_predictor(path)
  config = predictor.model_config
  size, c = int(config.image_size[0]), int(config.c)
  repeats = 5 if args.quick else args.repeats
  frames, segs, actions = rendered_task(size, c + 2)

  rules = AS.RULES
  assistant_call = AS.steady_call(predictor, frames[None, :c + 1], actions[None, :c + 1], segs[None, c], rules)
  window = (jax.numpy.asarray(frames[None, 1:c + 1]), jax.numpy.asarray(actions[None, 1:c + 1]),
            jax.numpy.asarray(segs[None, c]))

  t0 = time.perf_counter()
  jax.block_until_ready(assistant_call())
  compile_s = time.perf_counter() - t0
  _, prediction = AS.predict_and_decode(predictor, *window, rules)
  eps = jax.numpy.float32(rules.eps)
  vmapped = jax.jit(jax.vmap(lambda t, s: dec.decode_traced(t, s, rules, eps)))
  model_cost = common.cost_analysis(jax.jit(predictor._forward.fn).lower(predictor.params, *window).compile())
  logits_softmax = logits_softmax_forward(formulations, predictor, window)
  bandwidth = copy_bandwidth_gb_s()
  traffic = decode_traffic_bytes(size, size, int(config.L), 5 * 8)

  def stream_call(unroll, split=None):
    stream = streaming.StreamInference(predictor.params, config, 1, rules, min_context=predictor.min_context,
                                       unroll=unroll, split=split)
    for t in range(c):   # fill the window: the timed calls are the steady state's (the LSTM carry in the slots)
      stream.push(0, frames[t], int(actions[t]))

    def call():
      stream.push(0, frames[c], int(actions[c]))
      return stream.suggest([0], frames[None, c], segs[None, c])
    return call

  # Every path called in turn, so that all see the same state of the host: the assistant's call (what
  # Assistant.refresh runs after a step: StreamInference, one frame encoded, at this impl's fastest unroll
  # and split, platform.FASTEST); the window path (WindowInference's: all c frames encoded, then
  # decode_batch) and its parts: the decoder alone on the same prediction, the same robot through the
  # vmapped program (what decode_batch compiles for two or more robots) and the network alone; the stream
  # with unroll 1 and 5, and the default unroll as two programs and as one.
  fastest = formulations.fastest()
  unroll = fastest.stream_unroll
  times = interleaved_calls({
      "assistant": assistant_call,
      "window": lambda: AS.predict_and_decode(predictor, *window, rules),
      "batch": lambda: dec.decode_batch(prediction.transitions, prediction.init_states, rules),
      "vmapped": lambda: vmapped(prediction.transitions, prediction.init_states),
      "model": lambda: predictor.predict(*window),
      "model_logits_softmax": lambda: logits_softmax(predictor.params, *window),
      **{u: stream_call(u) for u in (1, 5)}, "split": stream_call(unroll, True),
      "one": stream_call(unroll, False)}, repeats)
  d50, v50, model_p50 = (percentiles(times[name])[0] for name in ("batch", "vmapped", "model"))
  by_unroll = {u: percentiles(times[u])[0] for u in (1, 5)}
  p50, p99 = percentiles(times["assistant"])
  s50, s99 = percentiles(times[unroll] if unroll in (1, 5) else times["split" if fastest.stream_split else "one"])
  w50, w99 = percentiles(times["window"])
  info = bundle.bundled_info(path) if bundle.is_bundle(path) else {}
  record = {
      **common.header(),
      "checkpoint": "shipped gm bundle" if not args.checkpoint else args.checkpoint,
      "config": info.get("config"), "trained_steps": info.get("step"),
      "image_size": size, "context": c, "horizon": int(config.L), "cpu_count": os.cpu_count(), **host_cpu(),
      "host_matmul_gflop_s": matmul_gflop_s(),
      "repeats": repeats, "quick": args.quick, "host_memory_kept": kept,
      "p50_ms": p50, "p99_ms": p99, "stream_p50_ms": s50, "stream_p99_ms": s99,
      "window_p50_ms": w50, "window_p99_ms": w99, "decode_p50_ms": d50,
      "decode_vmapped_p50_ms": v50,
      "model_p50_ms": model_p50,
      "model_logits_softmax_p50_ms": percentiles(times["model_logits_softmax"])[0],
      "model_gflop": model_cost["flops"] / 1e9, "model_mb": model_cost["bytes_accessed"] / 1e6,
      "model_gflop_per_s": model_cost["flops"] / 1e9 / (model_p50 / 1e3),
      "stream_unroll": unroll, "stream_split": fastest.stream_split,
      "stream_split_p50_ms": percentiles(times["split"])[0],
      "stream_one_program_p50_ms": percentiles(times["one"])[0],
      "stream_unroll_p50_ms": {str(u): v for u, v in by_unroll.items()},
      "plane_gather": fastest.plane_gather,
      "host_copy_gb_s": bandwidth, "decode_traffic_mb": traffic / 1e6,
      "decode_bandwidth_bound_ms": traffic / (bandwidth * 1e9) * 1e3,
      "first_call_s_incl_compile": compile_s, "target_p50_ms": TARGET_P50_MS,
      "meets_target": p50 <= TARGET_P50_MS,
      "paths": {"p50_ms": "the assistant's call after a step (assistant.steady_call: what Assistant.refresh "
                          "runs, streaming.StreamInference for a ModelPredictor): one frame pushed and encoded, "
                          "the L rows predicted and decoded (k 5, fork at the segment, stop at D), at the "
                          "impl's stream_unroll and stream_split",
                "stream_p50_ms": "StreamInference's call at its default unroll and split, timed apart from "
                                 "the assistant's (stream_unroll_p50_ms: with unroll 1 and 5; "
                                 "stream_split_p50_ms / stream_one_program_p50_ms: the default unroll as two "
                                 "programs, the network's then the decoder's, and as one)",
                "window_p50_ms": "the window path (WindowInference, any Predictor): predictor.predict on the "
                                 "c-frame window (all c frames encoded) + decode_batch with the same rules",
                "decode_p50_ms": "decode_batch alone on the window path's prediction (plane_gather: the "
                                 "default on this backend; for one robot it runs the unbatched program)",
                "decode_vmapped_p50_ms": "the same robot through jax.vmap of the decoder, the program "
                                         "decode_batch runs for two or more robots",
                "model_p50_ms": "predictor.predict alone (the network on the c-frame window and its transitions, in "
                                "the impl's formulation: on a CPU the softmax on the last layer's phase outputs, "
                                "platform.Formulation.phase_softmax)",
                "model_logits_softmax_p50_ms": "the same forward with the transitions' softmax taken on the logits "
                                               "(phase_softmax off: the GPU's formulation), the same numbers to the "
                                               "order of the sums",
                "model_gflop": "XLA's cost analysis of that compiled forward (model_mb: its bytes accessed); "
                               "model_gflop_per_s: model_gflop over model_p50_ms, against host_matmul_gflop_s "
                               "(a 1024 x 1024 float32 matmul through XLA: this host's compute roof)",
                "host_memory_kept": "whether freed host memory stayed in the process (platform.keep_host_memory, "
                                    "as `sats` runs; --allocator default: glibc's own trimming and mmap)",
                "cpu_model": "the host's CPU (cpu_vector_isa: its widest vector extension); the times depend "
                             "on it",
                "decode_bandwidth_bound_ms": "decode_traffic_mb (decode_traffic_bytes: the transitions and "
                                             "planes each step must read and write) at host_copy_gb_s (one "
                                             "large NumPy copy): the decode's memory bound on this host"},
  }
  print(f"{size}x{size} on {os.cpu_count()} CPUs: assistant p50 {p50:.1f} ms (p99 {p99:.1f}), "
        f"stream p50 {s50:.1f} ms (p99 {s99:.1f}), window path {w50:.1f} ms, model alone {record['model_p50_ms']:.1f} ms "
        f"(softmax of the logits {record['model_logits_softmax_p50_ms']:.1f} ms), "
        f"decode alone {d50:.1f} ms (bound {record['decode_bandwidth_bound_ms']:.1f} ms at {bandwidth:.1f} GB/s, "
        f"{fastest.plane_gather}); target {TARGET_P50_MS:.0f} ms")
  if args.out or not args.quick:
    common.write_results(args.out or "benchmarks/results/cpu_latency.json", record)
  return 0


if __name__ == "__main__":
  sys.exit(main())
