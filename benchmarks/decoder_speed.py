"""How fast is a prediction?  The decoder alone (jitted vs reference, batched) and end to end.

Part ``decoder``: on the same model-like inputs (``synthetic.moving_blob``,
64x64, L=20, k=5), the latency p50/p99 of ``decode`` for one robot and of
``decode_reference`` on the host, and the throughput of ``decode_batch`` for 64
and 1024 robots.

Part ``e2e``: a prediction as a robot loop makes it, model forward + decode,
with the ``paper`` network (64x64, c=10, L=20; random params, ``random_params``:
the shapes are fixed, so the latency does not depend on the weights).
``StreamInference`` with its defaults, the assistant's call (push ONE new host
frame into the buffer of encoded features, the window's LSTM carry, predict,
decode, with the assistant's rules) for one robot in float32 (the config's
dtype: ``e2e_p50_ms``), beside ``streaming.step`` with the previous defaults
(unroll 1) and ``StreamInference`` in bfloat16; the push alone; the
same prediction without reuse (``predict_window_and_decode``: all c frames
encoded, also one jit: ``e2e_full_p50_ms``); and ``step_batch`` (vmap over
robots) for 64 and 1024 robots, in chunks of at most ``--chunk`` (256) robots
in flight: the 1024 robots' transitions alone are 33 GB in float32, and XLA's
memory analysis (CPU compiler) gives 82 GB of temporaries for 1024 robots at
once, 20 GB in chunks of 256.  The
decoder's own latency is ``jax_p50_ms`` of the first part (the same shapes), so
the model's share is about ``e2e_p50_ms - jax_p50_ms``.

Timing: inputs are on the device before timing; every timed call ends in
``block_until_ready`` on all its outputs; the first call (compile + one run)
is reported apart as compile time, the second is a warm-up (an e2e step loop
also fills its buffer first), and the percentiles are of the later calls.
Writes ``benchmarks/results/decoder_speed_<device>.json`` (``..._quick.json``
with ``--quick``), atomically; a run of some ``--parts`` only updates their
keys of an existing file (``part_provenance`` says which run wrote which part).

  python benchmarks/decoder_speed.py                      # GPU: ~3 min (estimated, not yet run)
  python benchmarks/decoder_speed.py --parts e2e          # the paper network only
  python benchmarks/decoder_speed.py --parts decoder      # the decoder only

The estimate counts compiles: 3 of the decoder alone, 6 of the paper network +
decoder (step fp32 and bf16, push, full window, 64 and 1024 robots), each
4-7 s on the CPU compiler of a 2-core machine.
  JAX_PLATFORMS=cpu python benchmarks/decoder_speed.py --quick   # smoke run: small config, tiny sizes
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import hashlib
import itertools
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

# Runnable as `python benchmarks/<name>.py` from anywhere: the repo root on the path.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common  # noqa: E402
from sats_jax import fileio  # noqa: E402
from sats_jax import provenance  # noqa: E402
from sats_jax.assist import predictor, streaming  # noqa: E402
from sats_jax.assist.assistant import RULES  # noqa: E402
from sats_jax.decode import (  # noqa: E402
    FG_THRESHOLD, DecodeConfig, decode, decode_batch, decode_reference, default_plane_gather, synthetic)
from sats_jax.model import configs, incremental, network  # noqa: E402

PARTS = ("decoder", "e2e")
FULL = dict(height=64, width=64, length=20, k=5, robots=(64, 1024),
            model="paper", model_overrides={}, chunk=256)
QUICK = dict(height=16, width=16, length=5, k=5, robots=(4, 16), model="small", chunk=8,
             model_overrides=dict(image_size=16, c=3, L=5, conv_features=8, mlp_features=32, visual_features=16,
                                  lstm_layers=2, lstm_features=32))   # fewer layers: fewer ops to compile
POOL = 8    # distinct robots (or frames), tiled to the batch sizes on the device
WARMUP = 2  # untimed calls, the first of them the compile: timing starts at the 3rd call
# run_decoder's rows: the default formulation (DecodeConfig's, the impl's fastest: platform.FASTEST), beside at
# most two alternatives, each named for what it tests.  Batched (name suffix -> decode_batch options):
# "default" the paper's rule, "_assistant" the assistant's rules (assistant.RULES: the product's call),
# "_unroll1" the paper's rule with the previous default unroll.  One robot (name -> options, on the paper's rule
# and on the assistant's): "default", "unroll_1" (the previous default) and "take" (XLA's plane gathers, the
# CPU's formulation, where the default is the Pallas step).  docs/benchmarks.md lists the variants removed.
BATCHED_ROWS = ("default", "_assistant", "_unroll1")
DECODER_VARIANTS = {"default": {}, "unroll_1": dict(unroll=1), "take": dict(plane_gather="take")}
# The assistant's rules: every DecodeConfig field of assistant.RULES but k (its eps too, over --eps).
ASSISTANT = {f.name: getattr(RULES, f.name) for f in dataclasses.fields(RULES) if f.name != "k"}
DECODER_KEYS = ("sizes", "jax_p50_ms", "jax_p99_ms", "jax_compile_s", "reference_p50_ms", "reference_p99_ms",
                "speedup_p50", "jax_matches_reference", "batched", "robots_per_s_1024", "inputs", "repeats",
                "reference_repeats", "variants", "variants_note", "assistant_p50_ms", "decoder_cost", "cost_note",
                "formulation")


def _timed(fn, repeats: int, warmup: int = WARMUP) -> tuple[float, np.ndarray]:
  """Seconds of the first call (compile + run), and of ``repeats`` calls after ``warmup`` untimed ones."""
  start = time.perf_counter()
  jax.block_until_ready(fn())
  first = time.perf_counter() - start
  for _ in range(warmup - 1):
    jax.block_until_ready(fn())
  times = []
  for _ in range(repeats):
    start = time.perf_counter()
    jax.block_until_ready(fn())
    times.append(time.perf_counter() - start)
  return first, np.array(times)


def _cost(fn, *args) -> dict:
  """XLA's cost analysis of ``fn`` compiled for ``args``: bytes accessed, flops, and the memory bound."""
  try:
    return common.cost_analysis(fn.lower(*args).compile(), common.BANDWIDTH_GBS.get(provenance.device_slug()))
  except Exception as e:  # pylint: disable=broad-except   # not every backend/version has it
    return {"cost_error": str(e)[:200]}


_START = time.perf_counter()


def _progress(message: str) -> None:
  """One line per stage as it ends (a step that runs past its time limit still shows how far it got)."""
  print(f"[{time.perf_counter() - _START:7.1f} s] {message}", flush=True)


def _ms(times: np.ndarray, q: float) -> float:
  return float(np.percentile(times, q) * 1e3)


def _latency(first: float, times: np.ndarray) -> dict:
  return dict(p50_ms=_ms(times, 50), p99_ms=_ms(times, 99), compile_s=first - float(np.median(times)))


def _timed_unless_kernel_fails(gather: str, label: str, *timed_args):
  """``(_timed(*timed_args), None)``; where plane_gather="pallas" (a GPU's "auto") fails (a kernel this device's
  Pallas cannot build), ``(None, {"error": ...})`` with the error printed, so the part goes on (the others re-raise)."""
  try:
    return _timed(*timed_args), None
  except Exception as e:  # pylint: disable=broad-except
    if (default_plane_gather() if gather in ("auto", None) else gather) != "pallas":
      raise
    _progress(f"{label} failed: {str(e)[:200]}")
    return None, dict(error=str(e)[:400])


def _against(got, want) -> dict:
  """A compile option's suggestions against the default's on the same inputs (the same rule): bit-equal, or
  the actions and valid flags equal and how far the rest is (the Pallas step sums in another order)."""
  got, want = jax.tree.map(np.asarray, got), jax.tree.map(np.asarray, want)
  return dict(equals_default=all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want))),
              actions_and_valid_equal_default=bool(np.array_equal(got.actions, want.actions)
                                                   and np.array_equal(got.valid, want.valid)),
              max_abs_diff_to_default={f: float(np.max(np.abs(getattr(got, f) - getattr(want, f))))
                                       for f in ("probs", "images", "waypoints")})


def _config(k: int, eps: float, options: dict) -> DecodeConfig:
  """``DecodeConfig`` with ``k``, ``eps`` and then ``options`` (which may replace ``eps``)."""
  return DecodeConfig.of(None, **{"k": k, "eps": eps, **options})


def run_decoder(sizes: dict, repeats: int, reference_repeats: int, eps: float,
                row_names: tuple[str, ...] | None = None, variant_names: tuple[str, ...] | None = None) -> dict:
  """The decoder alone: jitted vs reference on one robot, and batched."""
  rng = np.random.default_rng(0)
  pool = [synthetic.moving_blob(rng, length=sizes["length"], height=sizes["height"],
                                width=sizes["width"], fork_rate=0.5) for _ in range(POOL)]
  transitions_np, init_np = pool[0]
  k = sizes["k"]
  transitions, init = jax.device_put(transitions_np), jax.device_put(init_np)

  compile_s, jax_times = _timed(lambda: decode(transitions, init, k=k, eps=eps), repeats)
  _progress(f"decoder, one robot: {_ms(jax_times, 50):.2f} ms p50 (first call {compile_s:.1f} s)")
  ref_times = []
  for _ in range(reference_repeats):
    start = time.perf_counter()
    reference = decode_reference(transitions_np, init_np, k=k, eps=eps)
    ref_times.append(time.perf_counter() - start)
  ref_times = np.array(ref_times)
  _progress(f"reference, one robot: {_ms(ref_times, 50):.1f} ms p50")
  got = jax.tree.map(np.asarray, decode(transitions, init, k=k, eps=eps))
  agree = bool(np.array_equal(got.actions, reference.actions)
               and np.allclose(got.probs, reference.probs, rtol=1e-4))

  pool_t = jnp.stack([p[0] for p in pool])
  pool_s = jnp.stack([p[1] for p in pool])
  batches = {}
  # name suffix -> (decode_batch options, what the row is); "" is the default, the paper's rule
  rows = {"": ({}, "the paper's rule"),
          "_assistant": (ASSISTANT, "the assistant's rules"),
          "_unroll1": (dict(unroll=1), "the paper's rule, unroll=1 (the previous default)")}
  assert tuple(suffix or "default" for suffix in rows) == BATCHED_ROWS
  if row_names is not None:   # --batched-rows: "default" is the "" row
    rows = {suffix: row for suffix, row in rows.items() if (suffix or "default") in row_names}
  for robots in sizes["robots"]:
    batch_t, batch_s = common.tile_batch(pool_t, robots), common.tile_batch(pool_s, robots)
    jax.block_until_ready((batch_t, batch_s))
    for suffix, (options, what) in rows.items():
      name = robots if not suffix else f"{robots}{suffix}"
      run = lambda options=options: decode_batch(batch_t, batch_s, _config(k, eps, options))  # noqa: E731
      try:
        first, times = _timed(run, max(3, repeats // 5))
        row = dict(compile_s=first - float(np.median(times)), p50_ms=_ms(times, 50),
                   robots_per_s=robots / float(np.median(times)),
                   **({"options": {o: str(v) for o, v in options.items()}} if options else {}))
        if options.keys() & {"plane_gather", "unroll"}:   # compile options: the default's numbers, on this device too
          rule = {o: v for o, v in options.items() if o not in ("plane_gather", "unroll")}
          row.update(_against(run(), decode_batch(batch_t, batch_s, _config(k, eps, rule))))
      except Exception as e:  # pylint: disable=broad-except   # out of device memory, or a kernel this device's
        if not suffix or (not isinstance(e, jax.errors.JaxRuntimeError)):  # or a kernel Pallas cannot build
          raise
        print(f"decode_batch for {robots} robots, {what}, failed: {str(e)[:200]}", file=sys.stderr)
        row = dict(error=str(e)[:400], robots_per_s=None)
      batches[name] = row
      _progress(f"decode_batch, {robots} robots, {what}: " + (
          f"{row['robots_per_s']:,.0f} robots/s" if row["robots_per_s"] else "failed")
          + (f" (equal to the default's: {row['equals_default']})" if "equals_default" in row else ""))
    del batch_t, batch_s

  # The decoder's compile options side by side on the same inputs (the result does not depend on them), on
  # the paper's rule (fork at the centroid) and on the assistant's.
  variants = {}
  for rule, rule_options in (("paper", {}), ("assistant", ASSISTANT)):
    for name, options in DECODER_VARIANTS.items():
      if variant_names is not None and name not in variant_names:
        continue
      label = f"{rule}/{name}"
      run = lambda o={**rule_options, **options}: decode(transitions, init, _config(k, eps, o))  # noqa: E731
      timed, error = _timed_unless_kernel_fails(options.get("plane_gather"), f"decoder variant {label}", run, repeats)
      if error:
        variants[label] = error
        continue
      variants[label] = _latency(*timed)
      if options:
        variants[label].update(_against(run(), decode(transitions, init, _config(k, eps, rule_options))))
      _progress(f"decoder variant {label}: {variants[label]['p50_ms']:.2f} ms p50")
  # XLA's cost analysis of the default with every step inlined (a loop body counts once): the memory bound.
  cost = {rule: _cost(common.unrolled_decoder(_config(k, eps, rule_options), transitions.shape, init.shape),
                      transitions, init, jnp.float32(eps), jnp.float32(FG_THRESHOLD))
          for rule, rule_options in (("paper", {}), ("assistant", ASSISTANT))}
  formulation = DecodeConfig(k=k).resolved()

  return {
      "variants": variants,
      "variants_note": ("<rule>/<variant>: decode for one robot on the paper's rule (fork at the centroid) or the "
                        "assistant's (assistant.RULES); default: DecodeConfig's defaults (the impl's fastest, "
                        "formulation); unroll_1: the previous default unroll; take: plane_gather=take (XLA's "
                        "gathers, the CPU's); equals_default etc.: against the default on the same rule"),
      "assistant_p50_ms": (variants.get("assistant/default") or {}).get("p50_ms"),
      "formulation": {"impl": formulation.impl, "unroll": formulation.unroll,
                      "plane_gather": formulation.plane_gather},
      "decoder_cost": cost,
      "cost_note": ("decoder_cost: XLA's cost analysis of the compiled one-robot decoder (the default "
                    "formulation) with every step inlined (a loop body is counted once); "
                    "memory_bound_robots_per_s = the device's HBM bandwidth (common.BANDWIDTH_GBS) / bytes_accessed; "
                    "bytes_accessed counts a gather's whole operand, so it can overstate the traffic and that "
                    "figure is then no bound"),
      "sizes": dict(height=sizes["height"], width=sizes["width"], length=sizes["length"], k=k,
                    eps=eps, beam_per_state=k, states=10),
      "jax_p50_ms": _ms(jax_times, 50),
      "jax_p99_ms": _ms(jax_times, 99),
      "jax_compile_s": compile_s - float(np.median(jax_times)),
      "reference_p50_ms": _ms(ref_times, 50),
      "reference_p99_ms": _ms(ref_times, 99),
      "speedup_p50": float(np.median(ref_times) / np.median(jax_times)),
      "jax_matches_reference": agree,
      "batched": {str(r): v for r, v in batches.items()},
      "robots_per_s_1024": batches[1024]["robots_per_s"] if 1024 in batches else None,
      **{f"robots_per_s_{r}": v["robots_per_s"] for r, v in batches.items()},
      "batched_note": ("decode_batch with its defaults (the paper's rule, fork_at=centroid) at <robots>; "
                       "<robots>_assistant: the assistant's rules (assistant.RULES) on the same batch; "
                       "<robots>_unroll1: the paper's rule with unroll=1, the previous default; "
                       "equals_default etc. compare a row with the default formulation on the same rule"),
      "inputs": f"synthetic.moving_blob(fork_rate=0.5), {POOL} distinct robots tiled to each batch",
      "repeats": repeats,
      "reference_repeats": reference_repeats,
  }


def random_params(config, seed: int = 0):
  """Params of ``SatsNetwork(config)``'s shapes, drawn on the host: N(0, 1 / fan_in) for every leaf.

  ``jax.eval_shape(init_params)`` gives the shapes without compiling anything;
  the jitted ``init_params`` itself compiles for longer than the forward does
  (19 s for the quick config on a 2-core CPU: the LSTM's orthogonal inits), a
  cost that says nothing about prediction latency.  The latency does not
  depend on the weights (every shape is fixed), only their scale keeps the
  activations finite.
  """
  abstract = jax.eval_shape(lambda key: network.init_params(config, key), jax.random.key(0))
  rng = np.random.default_rng(seed)

  def draw(leaf):
    fan_in = max(1, int(np.prod(leaf.shape[:-1])))
    return rng.normal(0.0, fan_in ** -0.5, leaf.shape).astype(leaf.dtype)

  return jax.device_put(jax.tree.map(draw, abstract))


def _robot_pool(config, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """POOL random (frame [H, W, 3] uint8, action, seg [H, W] uint8 with a 6x6 FG block) steps."""
  h, w = config.image_size
  frames = rng.integers(0, 256, (POOL, h, w, 3), dtype=np.uint8)
  actions = rng.integers(0, config.num_actions, (POOL,)).astype(np.int32)
  segs = rng.integers(0, 2, (POOL, h, w)).astype(np.uint8)
  for i in range(POOL):
    r, c = rng.integers(0, h - 6), rng.integers(0, w - 6)
    segs[i, r:r + 6, c:c + 6] = 2
  return frames, actions, segs


def _inference_step(inference, state, frame, action, seg):
  """One robot's ``StreamInference`` call after a step (``push`` then ``suggest``, what ``Assistant.refresh``
  runs) as ``_step_loop``'s ``step_fn``: host inputs, as from a camera; the inference keeps its state."""
  del state
  inference.push(0, frame, action)
  suggestions, _ = inference.suggest([0], frame[None], seg[None])
  return inference.states, suggestions


def _step_loop(step_fn, state, inputs):
  """A no-argument call that feeds the next pool step to ``step_fn(state, *inputs[i])``, threading the state."""
  box = {"state": state}
  order = itertools.cycle(range(len(inputs)))

  def call():
    box["state"], out = step_fn(box["state"], *inputs[next(order)])
    return box["state"], out

  return call


def _unroll_tag(unroll) -> str:
  return "all" if unroll is True else str(unroll)


# One robot's step end to end, name -> the compute dtype: "default" is StreamInference with its defaults, the
# assistant's call (the impl's fastest unrolls and split, window chosen on the host, params cast once, host
# inputs); "previous_default" is streaming.step as its defaults were before (unroll 1, window "auto", device
# inputs); "bfloat16" is StreamInference in bfloat16 compute, not the default while its accuracy and CAR are
# unmeasured.  All decode with the assistant's rules (assistant.RULES).  docs/benchmarks.md lists the variants
# removed.
E2E_VARIANTS = {"default": None, "previous_default": None, "bfloat16": "bfloat16"}
E2E_VARIANTS_NOTE = ("one robot's step with the assistant's rules: default = streaming.StreamInference's "
                     "defaults, the assistant's call (push then suggest from host frames; platform.FASTEST: "
                     "unroll, plane formulation, one program or two; window chosen on the host; params cast "
                     "once); previous_default = streaming.step with unroll 1 and window 'auto' in the "
                     "config's dtype, device inputs; bfloat16 = StreamInference in bfloat16 compute. out_digest: a hash of the last "
                     "call's suggestions, to compare one variant across XLA flags")


def _digest(suggestions) -> str:
  host = jax.tree.map(np.asarray, suggestions)
  return hashlib.sha256(b"".join(np.ascontiguousarray(x).tobytes() for x in
                                 (host.actions, host.probs, host.images, host.waypoints, host.valid))).hexdigest()[:16]


def run_e2e(sizes: dict, repeats: int, single_only: bool = False,
            variant_names: tuple[str, ...] = tuple(E2E_VARIANTS)) -> dict:
  """Model forward + decode for one robot (with and without reuse, fp32 and bf16) and batched."""
  base = configs.get_config(sizes["model"], **sizes["model_overrides"]).model
  k, c, chunk = sizes["k"], base.c, sizes["chunk"]
  options = streaming.StreamOptions(decode=DecodeConfig.of(RULES, k=k))
  start = time.perf_counter()
  params = jax.block_until_ready(random_params(base))
  init_s = time.perf_counter() - start
  frames, actions, segs = _robot_pool(base, np.random.default_rng(1))
  host = [(f, int(a), g) for f, a, g in zip(frames, actions, segs)]   # the assistant's inputs: host arrays
  one = [tuple(jax.device_put(x) for x in step) for step in zip(frames, actions, segs)]
  jax.block_until_ready(one)
  warmup = max(WARMUP, c)   # the step loop's buffer is full before timing

  single, variants, outputs = {}, {}, {}
  for name in variant_names:
    cfg = dataclasses.replace(base, dtype=E2E_VARIANTS[name] or base.dtype)
    if name == "previous_default":
      previous = streaming.StreamOptions(decode=DecodeConfig.of(options.decode, unroll=1), unroll=1)
      call = _step_loop(lambda s, f, a, g, cfg=cfg, o=previous: streaming.step(params, s, f, a, g, config=cfg,
                                                                               options=o),
                        streaming.init_stream(cfg), one)
    else:
      inference = streaming.StreamInference(params, cfg, 1, options.decode, min_context=0)
      call = _step_loop(functools.partial(_inference_step, inference), inference.states, host)
    timed, error = _timed_unless_kernel_fails(None, f"e2e variant {name}", call, repeats, warmup)
    if error:
      variants[name] = error
      continue
    variants[name] = _latency(*timed)
    # What the last timed call returned, hashed (the same bits give the same digest; the same variant
    # compiled in another process may differ in the last bits, so digests tell compiles apart).
    outputs[name] = call()[1]
    variants[name]["out_digest"] = _digest(outputs[name])
    _progress(f"e2e variant {name}: {variants[name]['p50_ms']:.2f} ms p50")
    if name != "previous_default":
      single[cfg.dtype] = variants[name]
    if name == "default":
      last_state, last = call()   # for the check against the full window below (robot 0 of a batch of 1)
      last_state, last = jax.tree.map(lambda x: x[0], (last_state, last))
      pushed = int(last_state.count)
  best = min((v["p50_ms"], n) for n, v in variants.items() if "p50_ms" in v)[1]
  del outputs
  model = dict(config=sizes["model"], overrides={k_: list(v) if isinstance(v, tuple) else v
                                                 for k_, v in sizes["model_overrides"].items()},
               dtype=base.dtype, image_size=list(base.image_size), c=c, L=base.L,
               params=network.param_count(params), k=k, eps=options.decode.eps,
               formulation={"impl": options.resolved().decode.impl, "unroll": options.resolved().unroll,
                            "plane_gather": options.resolved().decode.plane_gather})
  if single_only:
    return {"e2e_model": model, "e2e_variants": variants, "e2e_best_variant": best, "e2e_best_p50_ms": variants[best]["p50_ms"],
            "e2e_p50_ms": single.get(base.dtype, {}).get("p50_ms"), "e2e_p99_ms": single.get(base.dtype, {}).get("p99_ms"),
            "e2e_bf16_p50_ms": single.get("bfloat16", {}).get("p50_ms"),
            "e2e_previous_default_p50_ms": variants.get("previous_default", {}).get("p50_ms"),
            "e2e_variants_note": E2E_VARIANTS_NOTE, "e2e_note": "--e2e-single-only: the step variants only"}

  # Where one robot's time goes: the model alone (the window's carry, predict, transition_probs,
  # init_states) and the decoder alone on the model's own output, each rolled and unrolled.
  state = last_state
  seg = one[0][2]
  breakdown = {}
  for unroll in (1, True):
    tag = "all" if unroll is True else unroll
    model_fn = jax.jit(lambda p, st, g, u=unroll: (
        incremental.window_logits(p, st, config=base, unroll=u, probs=True)[1],
        predictor.init_states_from(g[None], st.actions[-1:])[0]))
    breakdown[f"model_unroll_{tag}"] = _latency(*_timed(lambda: model_fn(params, state, seg), repeats))
    if unroll is True:
      breakdown["model_unroll_all"].update(_cost(model_fn, params, state, seg))
    transitions, init_states = jax.block_until_ready(model_fn(params, state, seg))
    breakdown[f"decode_unroll_{tag}"] = _latency(*_timed(lambda u=unroll: decode(
        transitions, init_states, DecodeConfig.of(options.decode, unroll=u)), repeats))
    _progress(f"e2e breakdown, unroll {tag}: model {breakdown[f'model_unroll_{tag}']['p50_ms']:.2f} ms, "
              f"decode {breakdown[f'decode_unroll_{tag}']['p50_ms']:.2f} ms p50")

  push_jit = jax.jit(lambda p, s, f, a: incremental.push(p, s, f, a, config=base))

  def push_only(state, frame, action, seg):
    del seg
    state = push_jit(params, state, frame, action)
    return state, state.count

  push = _latency(*_timed(_step_loop(push_only, incremental.init_stream(base), one), repeats, warmup))

  window = [(pushed - c + i) % POOL for i in range(c)]   # the pool steps the last step's buffer holds
  window_frames, window_actions = jax.device_put(frames[window]), jax.device_put(actions[window])
  window_seg = one[window[-1]][2]

  def full_call():
    return streaming.predict_window_and_decode(params, window_frames, window_actions, window_seg, config=base,
                                               options=options)

  full = _latency(*_timed(full_call, repeats))
  _progress(f"e2e push {push['p50_ms']:.2f} ms, full window {full['p50_ms']:.2f} ms p50")
  reference = jax.tree.map(np.asarray, full_call())
  last = jax.tree.map(np.asarray, last)
  matches = bool(np.array_equal(last.actions, reference.actions)
                 and np.allclose(last.probs, reference.probs, rtol=1e-3, atol=1e-5))

  batched = {}
  pool = tuple(jax.device_put(x) for x in (frames, actions, segs))
  for robots, dtype in itertools.product(sizes["robots"], (base.dtype, "bfloat16")):
    # POOL steps of (frames, actions, segs) [robots, ...]: robot r sees pool step (r + i) % POOL at step i.
    batch = [tuple(common.tile_batch(jnp.roll(x, -i, axis=0), robots) for x in pool) for i in range(POOL)]
    jax.block_until_ready(batch)
    robot_chunk = chunk if robots > chunk else None
    cfg = dataclasses.replace(base, dtype=dtype)
    name = str(robots) if dtype == base.dtype else f"{robots}_{dtype}"
    call = _step_loop(lambda s, f, a, g, ch=robot_chunk, cfg=cfg: streaming.step_batch(
        params, s, f, a, g, config=cfg, options=options, chunk=ch), streaming.init_stream_batch(cfg, robots), batch)
    try:
      first, times = _timed(call, max(3, repeats // 5), warmup)
    except jax.errors.JaxRuntimeError as e:   # out of device memory at this size: say so, keep the rest
      print(f"e2e batched {robots} robots {dtype} (chunk {robot_chunk}) failed: {str(e)[:200]}", file=sys.stderr)
      batched[name] = dict(error=str(e)[:400], chunk=robot_chunk, dtype=dtype, robots_per_s=None)
    else:
      batched[name] = dict(**_latency(first, times), robots_per_s=robots / float(np.median(times)),
                           chunk=robot_chunk, dtype=dtype)
      _progress(f"e2e batched {name}: {batched[name]['robots_per_s']:,.0f} robots/s")
    del batch, call

  return {
      "e2e_variants": variants,
      "e2e_variants_note": E2E_VARIANTS_NOTE,
      "e2e_best_variant": best,
      "e2e_best_p50_ms": variants[best]["p50_ms"],
      "e2e_breakdown": breakdown,
      "e2e_breakdown_note": ("one robot, the config's dtype: model_* = window_logits (the window's carry: read "
                             "from its LSTM slot once the buffer is full, so the observed steps run in push; + predict: L LSTM "
                             "steps and the transposed convs) + transition_probs + "
                             "init_states; decode_* = decode(fork_at='segment', stop_at=D) on that output; "
                             "unroll_all inlines the scans (LSTM and decoder); e2e_push_p50_ms is the encoder"),
      "e2e_p50_ms": single[base.dtype]["p50_ms"],
      "e2e_p99_ms": single[base.dtype]["p99_ms"],
      "e2e_compile_s": single[base.dtype]["compile_s"],
      "e2e_bf16_p50_ms": single["bfloat16"]["p50_ms"],
      "e2e_bf16_p99_ms": single["bfloat16"]["p99_ms"],
      "e2e_bf16_compile_s": single["bfloat16"]["compile_s"],
      "e2e_fp32_p50_ms": single["float32"]["p50_ms"],
      "e2e_fp32_p99_ms": single["float32"]["p99_ms"],
      "e2e_previous_default_p50_ms": variants["previous_default"]["p50_ms"],
      "e2e_push_p50_ms": push["p50_ms"],
      "e2e_full_p50_ms": full["p50_ms"],
      "e2e_full_p99_ms": full["p99_ms"],
      "e2e_full_compile_s": full["compile_s"],
      "e2e_speedup_vs_full_p50": full["p50_ms"] / single[base.dtype]["p50_ms"],
      "e2e_matches_full": matches,
      "e2e_batched": {str(r): v for r, v in batched.items()},
      **{f"e2e_robots_per_s_{r}": v["robots_per_s"] for r, v in batched.items()},
      "e2e_cost_note": ("e2e_breakdown.model_unroll_all.flops / bytes_accessed: XLA's cost analysis of the "
                        "compiled unrolled model part on this device; robots/s end to end is at most the "
                        "device's FLOP/s over that"),
      "e2e_model": model,
      "e2e_params_s": init_s,
      "e2e_repeats": repeats,
      "e2e_note": ("random params (N(0, 1/fan_in) for every leaf of init_params' shapes, drawn on the host): "
                   "the latency does not depend on the weights, every shape being fixed (the decoder's beam "
                   "too). e2e_p50_ms is "
                   "sats_jax.assist.streaming.step in the config's dtype: push one new frame (encode it, "
                   "shift it into the buffer of the last c encoded frames, advance the c LSTM carries in "
                   "flight by one step), read the window's carry, predict L rows, transition_probs, init_states from seg + the last "
                   "action, decode; one jit, nothing on the host in between. e2e_full_* encodes all c "
                   f"frames (no reuse). Batched: vmap over robots, at most {chunk} robots in flight at once "
                   "(lax.map over chunks) for memory. Inputs: random frames, segs with one 6x6 FG block, "
                   f"{POOL} steps cycled; e2e_matches_full: the last step's suggestions equal the "
                   "full-window path's (actions, probs to 1e-3)."),
  }


def _null_decoder() -> dict:
  return {key: None for key in DECODER_KEYS}


def _null_e2e() -> dict:
  return {"e2e_p50_ms": None, "e2e_note": "not run (--parts)"}


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--repeats", type=int, default=None,
                      help="timed calls of the jitted decoder / e2e step (default 50; 20 with --quick)")
  parser.add_argument("--reference-repeats", type=int, default=5, help="timed calls of the reference")
  parser.add_argument("--eps", type=float, default=0.1)
  parser.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated subset of {', '.join(PARTS)}")
  parser.add_argument("--chunk", type=int, default=None, help="e2e batched: most robots in flight at once")
  parser.add_argument("--robots", default=None, help="batch sizes, comma-separated (default 64,1024)")
  parser.add_argument("--batched-rows", default=None,
                      help=f"decoder: comma-separated batched rows (default all: {', '.join(BATCHED_ROWS)})")
  parser.add_argument("--decoder-variants", default=None,
                      help=f"decoder: comma-separated one-robot variants (default all: {', '.join(DECODER_VARIANTS)})")
  parser.add_argument("--e2e-single-only", action="store_true",
                      help="e2e: only the one-robot step variants (a quick run, e.g. under other XLA_FLAGS)")
  parser.add_argument("--e2e-variants", default=None,
                      help=f"e2e: comma-separated one-robot variants (default all: {', '.join(E2E_VARIANTS)}); "
                           "the rest of the part needs default, previous_default and bfloat16")
  parser.add_argument("--out", type=Path, default=None, help="results JSON (default by device)")
  parser.add_argument("--quick", action="store_true", help="tiny sizes, small config: a smoke run on the CPU")
  args = parser.parse_args(argv)
  parts = [p.strip() for p in args.parts.split(",") if p.strip()]
  unknown = sorted(set(parts) - set(PARTS))
  if unknown or not parts:
    parser.error(f"--parts takes a comma-separated subset of {', '.join(PARTS)}, got {args.parts!r}")
  def names(flag: str, value: str | None, known) -> tuple[str, ...] | None:
    """A comma-separated list of known names (None: the flag was not given)."""
    if value is None:
      return None
    chosen = tuple(v.strip() for v in value.split(",") if v.strip())
    bad = sorted(set(chosen) - set(known))
    if bad or not chosen:
      parser.error(f"{flag}: unknown {', '.join(bad) or 'empty list'}; known: {', '.join(known)}")
    return chosen

  variant_names = names("--e2e-variants", args.e2e_variants or None, E2E_VARIANTS) or tuple(E2E_VARIANTS)
  if args.e2e_variants:
    if not args.e2e_single_only and set(variant_names) != set(E2E_VARIANTS):
      parser.error("--e2e-variants without --e2e-single-only must name all of " + ", ".join(E2E_VARIANTS))
  sizes = dict(QUICK if args.quick else FULL)
  repeats = args.repeats or (20 if args.quick else 50)
  if args.chunk is not None:
    sizes["chunk"] = args.chunk
  if args.robots:
    try:
      sizes["robots"] = tuple(int(r) for r in args.robots.split(","))
    except ValueError:
      parser.error(f"--robots takes comma-separated integers, got {args.robots!r}")
    if any(r < 1 for r in sizes["robots"]):
      parser.error(f"--robots must be positive, got {args.robots!r}")
  out = args.out or Path(__file__).resolve().parent / "results" / (
      f"decoder_speed_{provenance.device_slug()}{'_quick' if args.quick else ''}.json")
  command = "python " + " ".join([sys.argv[0]] + (argv if argv is not None else sys.argv[1:]))
  header = {**provenance.header(), "command": command, "xla_flags": os.environ.get("XLA_FLAGS", "")}

  previous = json.loads(out.read_text()) if out.is_file() and set(parts) != set(PARTS) else {}
  if previous.get("device_kind") not in (None, header["device_kind"]):
    previous = {}   # another device's numbers are not merged
  results = {**_null_decoder(), **_null_e2e(), **previous}
  row_names = names("--batched-rows", args.batched_rows, BATCHED_ROWS)
  decoder_variants = names("--decoder-variants", args.decoder_variants, DECODER_VARIANTS)
  if "decoder" in parts:
    results.update(run_decoder(sizes, repeats, args.reference_repeats, args.eps, row_names=row_names, variant_names=decoder_variants))
  if "e2e" in parts:
    results.update(run_e2e(sizes, repeats, single_only=args.e2e_single_only, variant_names=variant_names))
  provenance_of = dict(previous.get("part_provenance", {}))
  provenance_of.update({p: {key: header[key] for key in ("command", "git_commit", "date")} for p in parts})
  results = {**results, **header, "parts": sorted(provenance_of), "part_provenance": provenance_of}
  out.parent.mkdir(parents=True, exist_ok=True)
  fileio.write_json(out, results)
  if "decoder" in parts:
    print(f"decoder: jax {results['jax_p50_ms']:.2f} ms p50, reference {results['reference_p50_ms']:.1f} ms p50, "
          f"speedup {results['speedup_p50']:.0f}x; batched " + ", ".join(
              f"{r}: " + (f"{v['robots_per_s']:.0f} robots/s" if v["robots_per_s"] else "failed")
              for r, v in results["batched"].items()))
  if "e2e" in parts:
    print("e2e variants: " + ", ".join(f"{n} {v['p50_ms']:.2f} ms" for n, v in results["e2e_variants"].items()))
  if "e2e" in parts and not args.e2e_single_only:
    print("e2e breakdown: " + ", ".join(f"{n} {v['p50_ms']:.2f} ms" for n, v in results["e2e_breakdown"].items()))
    print(f"e2e: {results['e2e_p50_ms']:.2f} ms p50 ({results['e2e_p99_ms']:.2f} p99), bf16 "
          f"{results['e2e_bf16_p50_ms']:.2f} ms, full window {results['e2e_full_p50_ms']:.2f} ms, push "
          f"{results['e2e_push_p50_ms']:.2f} ms; batched " + ", ".join(
              f"{r}: {v['robots_per_s'] or 0:.0f} robots/s" for r, v in results["e2e_batched"].items())
          + f"; matches full window: {results['e2e_matches_full']}")
  print(f"wrote {out}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
