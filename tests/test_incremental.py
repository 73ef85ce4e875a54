"""The streaming predictor: the buffer of encoded frames equals the full forward on the same window.

``sats_jax.model.incremental`` encodes each frame once and keeps the last c
features; ``sats_jax.assist.streaming`` adds the decoder in one jit.  The
oracle is the existing full path: ``SatsNetwork.__call__`` on the window of
the last c pushed (frame, action) pairs for the logits, and what the
assistant does (``ModelPredictor.predict`` then ``decode_batch``) for the
suggestions.  A tiny network with random params on the CPU; float32 to 1e-5.
"""

from __future__ import annotations

import collections
import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sats_jax import decode as dec
from sats_jax import platform
from sats_jax.assist import assistant as AS
from sats_jax.assist import predictor as PR
from sats_jax.assist import streaming as ST
from sats_jax.model import configs as C
from sats_jax.model import incremental as INC
from sats_jax.model import network as N

TINY = C.get_config("small", image_size=16, c=3, L=4, conv_features=8, mlp_features=32, visual_features=16,
                    lstm_layers=2, lstm_features=32).model
TOL = dict(rtol=1e-5, atol=1e-5)


@pytest.fixture(scope="module")
def params():
  return N.init_params(TINY, jax.random.key(0))


def _options(*, k=5, eps=0.1, beam_per_state=None, min_context=None, unroll=None, decode_unroll=None,
             window="auto", plane_gather="auto") -> ST.StreamOptions:
  """``StreamOptions`` with the assistant's rules at ``k`` and ``eps`` and the rest replaced."""
  decode = dec.DecodeConfig.of(AS.RULES, k=k, eps=eps, beam_per_state=beam_per_state, unroll=decode_unroll,
                               plane_gather=plane_gather)
  return ST.StreamOptions(decode=decode, min_context=min_context, unroll=unroll, window=window)


def _episode(seed: int, steps: int, config=TINY):
  """Random frames [n, H, W, 3] uint8, actions [n] int32 and segmentations [n, H, W] uint8 with an FG blob."""
  rng = np.random.default_rng(seed)
  h, w = config.image_size
  frames = rng.integers(0, 256, (steps, h, w, 3), dtype=np.uint8)
  actions = rng.integers(0, config.num_actions, (steps,)).astype(np.int32)
  segs = rng.integers(0, 2, (steps, h, w)).astype(np.uint8)
  for i in range(steps):
    r, c = rng.integers(2, h - 6), rng.integers(2, w - 6)
    segs[i, r:r + 4, c:c + 4] = 2
  return frames, actions, segs


def _pushed(params, frames, actions, config=TINY):
  push = jax.jit(functools.partial(INC.push, config=config))
  state = INC.init_stream(config)
  for frame, action in zip(frames, actions):
    state = push(params, state, frame, action)
  return state


def _full_logits(params, frames, actions, config=TINY):
  return jax.jit(N.SatsNetwork(config).apply)({"params": params}, frames, actions)


@pytest.mark.parametrize("steps", [3, 7])   # exactly c pushes, and more than c
def test_window_logits_equal_the_full_forward_on_the_last_c(params, steps):
  frames, actions, _ = _episode(steps, steps)
  state = _pushed(params, frames, actions)
  got = jax.jit(functools.partial(INC.window_logits, config=TINY))(params, state)
  want = _full_logits(params, frames[-TINY.c:], actions[-TINY.c:])
  np.testing.assert_allclose(got[0], want[0], **TOL)  # action logits [L, A]
  np.testing.assert_allclose(got[1], want[1], **TOL)  # transition logits [L, H, W, S, S]
  assert got[1].shape == (TINY.L, 16, 16, 10, 10) and got[1].dtype == jnp.float32


def _padded(frames, actions, c=TINY.c):
  """The warm-start window of sats_jax.data.windows: NO_ACTION and the first frame before the first step."""
  pad = c - len(actions)
  return (np.concatenate([np.repeat(frames[:1], pad, axis=0), frames]),
          np.concatenate([np.full(pad, INC.NO_ACTION, np.int32), actions]))


def test_buffer_holds_exactly_the_last_c(params):
  frames, actions, _ = _episode(1, 8)
  encode = jax.jit(functools.partial(N.SatsNetwork(TINY).apply, method=N.SatsNetwork.encode))
  assert INC.init_stream(TINY).actions.tolist() == [INC.NO_ACTION] * TINY.c
  for n in (1, 2, 3, 4, 8):
    state = _pushed(params, frames[:n], actions[:n])
    assert int(state.count) == n and bool(INC.is_ready(state)) == (n >= TINY.c)
    assert bool(INC.is_ready(state, min_context=1))
    window_frames, window_actions = _padded(frames[max(0, n - TINY.c):n], actions[max(0, n - TINY.c):n])
    np.testing.assert_array_equal(state.actions, window_actions)
    np.testing.assert_allclose(state.features, encode({"params": params}, window_frames), rtol=1e-6, atol=1e-6)
    assert state.features.shape == (TINY.c, TINY.visual_features)


@pytest.mark.parametrize("steps", [1, 2])
def test_warm_start_window_logits_equal_the_full_forward_on_the_padded_window(params, steps):
  frames, actions, _ = _episode(30 + steps, steps)
  state = _pushed(params, frames, actions)
  got = jax.jit(functools.partial(INC.window_logits, config=TINY))(params, state)
  want = _full_logits(params, *_padded(frames, actions))
  np.testing.assert_allclose(got[0], want[0], **TOL)
  np.testing.assert_allclose(got[1], want[1], **TOL)


def test_carries_in_flight_are_the_window_observed_from_zero_at_every_count(params):
  """The slot ring (module doc) wraps twice: after every push the window's carry is observe_sequence's."""
  frames, actions, _ = _episode(40, 2 * TINY.c + 2)
  push = jax.jit(functools.partial(INC.push, config=TINY))
  carry = jax.jit(functools.partial(INC.window_carry, config=TINY))
  buffer = jax.jit(functools.partial(INC.buffer_carry, config=TINY))
  state = INC.init_stream(TINY)
  for n in range(1, len(actions) + 1):
    state = push(params, state, frames[n - 1], actions[n - 1])
    got = carry(params, state)
    window_frames, window_actions = _padded(frames[max(0, n - TINY.c):n], actions[max(0, n - TINY.c):n])
    encode = N.SatsNetwork(TINY).apply({"params": params}, jnp.asarray(window_frames), method=N.SatsNetwork.encode)
    want = N.SatsNetwork(TINY).apply({"params": params}, N.initial_carry(TINY), encode, jnp.asarray(window_actions),
                                     method=N.SatsNetwork.observe_sequence)
    for a, b, c in zip(jax.tree.leaves(got), jax.tree.leaves(want), jax.tree.leaves(buffer(params, state))):
      np.testing.assert_allclose(a, b, **TOL, err_msg=f"after {n} pushes")
      np.testing.assert_allclose(c, b, **TOL, err_msg=f"buffer, after {n} pushes")


def test_a_full_window_is_read_from_its_slot_not_the_buffer(params):
  """Once c pairs were pushed the buffer no longer enters the carry; before that it is all there is."""
  frames, actions, _ = _episode(41, TINY.c + 2)
  carry = jax.jit(functools.partial(INC.window_carry, config=TINY))
  noise = lambda st: st._replace(features=jnp.full_like(st.features, 0.7))  # noqa: E731
  warm = _pushed(params, frames[:TINY.c - 1], actions[:TINY.c - 1])
  assert not np.allclose(carry(params, noise(warm)).cells[-1][1], carry(params, warm).cells[-1][1], **TOL)
  full = _pushed(params, frames, actions)
  for a, b in zip(jax.tree.leaves(carry(params, noise(full))), jax.tree.leaves(carry(params, full))):
    np.testing.assert_array_equal(a, b)


def test_bfloat16_compute_streams_what_its_full_forward_computes(params):
  config = C.get_config("small", image_size=16, c=3, L=4, conv_features=8, mlp_features=32, visual_features=16,
                        lstm_layers=2, lstm_features=32, dtype="bfloat16").model
  frames, actions, _ = _episode(2, 5)
  state = _pushed(params, frames, actions, config)        # float32 params, bfloat16 compute
  assert state.features.dtype == jnp.bfloat16
  got = jax.jit(functools.partial(INC.window_logits, config=config))(params, state)
  want = _full_logits(params, frames[-3:], actions[-3:], config)
  assert got[1].dtype == jnp.bfloat16
  np.testing.assert_allclose(got[0], want[0], rtol=1e-2, atol=1e-2)
  np.testing.assert_allclose(np.asarray(got[1], np.float32), np.asarray(want[1], np.float32), rtol=1e-2, atol=1e-2)


def _assert_same_suggestions(got, want):
  np.testing.assert_array_equal(got.valid, want.valid)
  np.testing.assert_array_equal(got.actions, want.actions)
  np.testing.assert_allclose(got.probs, want.probs, **TOL)
  np.testing.assert_allclose(got.images, want.images, **TOL)
  np.testing.assert_allclose(got.waypoints, want.waypoints, rtol=1e-5, atol=1e-4)


def test_step_suggests_what_the_assistant_path_suggests(params):
  frames, actions, segs = _episode(3, 6)
  state = ST.init_stream(TINY)
  for frame, action, seg in zip(frames, actions, segs):
    state, got = ST.step(params, state, frame, action, seg, config=TINY, options=_options())
  window = frames[None, -3:], actions[None, -3:], segs[None, -1]
  rules = dec.DecodeConfig.of(AS.RULES, eps=0.1)
  want = jax.tree.map(lambda x: x[0], AS.predict_and_decode(PR.ModelPredictor(params, TINY), *window, rules)[0])
  assert bool(got.valid.any())
  _assert_same_suggestions(got, want)
  _assert_same_suggestions(ST.predict_and_decode(params, state, segs[-1], config=TINY, options=_options()), want)
  no_reuse = ST.predict_window_and_decode(params, frames[-3:], actions[-3:], segs[-1], config=TINY,
                                          options=_options())
  _assert_same_suggestions(no_reuse, want)


def test_unrolled_step_suggests_the_same(params):
  """``unroll`` (LSTM scans and decoder scan inlined) is a compile option: same logits, same suggestions."""
  frames, actions, segs = _episode(6, 5)
  rolled, unrolled, decoder_only = ST.init_stream(TINY), ST.init_stream(TINY), ST.init_stream(TINY)
  for frame, action, seg in zip(frames, actions, segs):
    rolled, want = ST.step(params, rolled, frame, action, seg, config=TINY, options=_options())
    unrolled, got = ST.step(params, unrolled, frame, action, seg, config=TINY, options=_options(unroll=True))
    decoder_only, inlined = ST.step(params, decoder_only, frame, action, seg, config=TINY,
        options=_options(decode_unroll=True))   # the LSTM rolled, the decoder inlined
  assert bool(want.valid.any())
  _assert_same_suggestions(got, want)
  _assert_same_suggestions(inlined, want)
  for a, b in zip(INC.window_logits(params, unrolled, config=TINY, unroll=2),
                  INC.window_logits(params, rolled, config=TINY)):
    np.testing.assert_allclose(a, b, **TOL)
  with pytest.raises(ValueError, match="unroll must be"):
    ST.step(params, rolled, frames[0], actions[0], segs[0], config=TINY, options=_options(unroll=0))
  with pytest.raises(ValueError, match="unroll must be"):
    ST.step(params, rolled, frames[0], actions[0], segs[0], config=TINY, options=_options(decode_unroll=0))


def test_pallas_planes_suggest_the_same(params):
  """plane_gather="pallas" through step, step_batch and StreamInference: the suggestions of the default (take)."""
  frames, actions, segs = _episode(12, TINY.c + 1)
  state, pallas = ST.init_stream(TINY), ST.init_stream(TINY)
  robot = ST.StreamInference(params, TINY, 1, _options(plane_gather="pallas").decode, min_context=1)
  for frame, action, seg in zip(frames, actions, segs):
    state, want = ST.step(params, state, frame, action, seg, config=TINY, options=_options(min_context=1))
    pallas, got = ST.step(params, pallas, frame, action, seg, config=TINY,
        options=_options(min_context=1, plane_gather="pallas"))
    _assert_same_suggestions(got, want)
    robot.push(0, frame, int(action))
    _assert_same_suggestions(jax.tree.map(lambda x: x[0], robot.suggest([0], frame[None], seg[None])[0]), want)
  assert bool(want.valid.any())
  states = jax.tree.map(lambda x: jnp.stack([x, x]), state)
  pair = lambda x: np.stack([x, x])   # noqa: E731
  batch = dict(config=TINY)
  copy = lambda tree: jax.tree.map(jnp.copy, tree)   # noqa: E731 (step_batch donates its states)
  _, want = ST.step_batch(params, copy(states), pair(frames[0]), pair(actions[0]), pair(segs[0]), **batch)
  _, got = ST.step_batch(params, copy(states), pair(frames[0]), pair(actions[0]), pair(segs[0]), **batch,
      options=_options(plane_gather="pallas"))
  _assert_same_suggestions(got, want)
  with pytest.raises(ValueError, match="plane_gather"):
    ST.step(params, state, frames[0], actions[0], segs[0], config=TINY, options=_options(plane_gather="gather"))


def test_window_chosen_on_the_host_suggests_the_same(params):
  """window='slots' (no cond) equals 'auto' once c pairs were pushed and is all invalid before; 'buffer' always equals it."""
  frames, actions, segs = _episode(8, TINY.c + 3)
  states = {w: ST.init_stream(TINY) for w in ST.WINDOWS}
  for n, (frame, action, seg) in enumerate(zip(frames, actions, segs), start=1):
    got = {}
    for w in ST.WINDOWS:
      states[w], got[w] = ST.step(params, states[w], frame, action, seg, config=TINY,
          options=_options(window=w, min_context=1))
    _assert_same_suggestions(got["buffer"], got["auto"])
    if n >= TINY.c:
      assert bool(got["auto"].valid.any())
      _assert_same_suggestions(got["slots"], got["auto"])
    else:
      assert bool(got["auto"].valid.any()) and not bool(got["slots"].valid.any())
  _assert_same_suggestions(
      ST.predict_and_decode(params, states["slots"], segs[-1], config=TINY, options=_options(window="slots")),
      ST.predict_and_decode(params, states["auto"], segs[-1], config=TINY, options=_options()))
  with pytest.raises(ValueError, match="window='slot'"):
    ST.step(params, states["auto"], frames[0], actions[0], segs[0], config=TINY, options=_options(window="slot"))


@pytest.mark.parametrize("split", [True, False])
def test_stream_inference_suggests_what_step_suggests(params, split):
  """StreamInference (params cast once, the window chosen on the host; one program or the network's and the
  decoder's) = step at every count, through a reset, in bfloat16 compute."""
  frames, actions, segs = _episode(9, TINY.c + 2)
  config = dataclasses.replace(TINY, dtype="bfloat16")
  robot = ST.StreamInference(params, config, 1, _options().decode, min_context=1, split=split)
  assert robot.split is split
  assert all(x.dtype == jnp.bfloat16 for x in jax.tree.leaves(robot.params))
  for _ in range(2):
    state = ST.init_stream(config)
    for frame, action, seg in zip(frames, actions, segs):
      state, want = ST.step(params, state, frame, action, seg, config=config, options=_options(min_context=1))
      robot.push(0, frame, int(action))
      got = jax.tree.map(lambda x: x[0], robot.suggest([0], frame[None], seg[None])[0])
      assert bool(want.valid.any())
      _assert_same_suggestions(got, want)
    assert robot.pushed[0] == len(frames) and int(robot.states.count[0]) == len(frames)
    robot.reset(0)
    assert robot.pushed[0] == 0
  # Left unset, the unrolls are the impl's fastest (a compile option: the same suggestions).
  assert robot.unroll == robot.decode.unroll == platform.fastest().stream_unroll
  assert robot.decode.impl == platform.default_impl()


def test_no_suggestions_before_min_context(params):
  frames, actions, segs = _episode(4, 2)
  state = ST.init_stream(TINY)
  for frame, action, seg in zip(frames, actions, segs):   # fewer than c = 3 pushes, min_context default c
    state, got = ST.step(params, state, frame, action, seg, config=TINY, options=_options())
    assert not bool(got.valid.any())
    np.testing.assert_array_equal(got.actions, dec.INVALID_ACTION)
    np.testing.assert_array_equal(got.probs, 0)
    np.testing.assert_array_equal(got.images, 0)
  warm = ST.predict_and_decode(params, state, segs[-1], config=TINY, options=_options(min_context=1))
  padded_frames, padded_actions = _padded(frames, actions)
  want = ST.predict_window_and_decode(params, padded_frames, padded_actions, segs[-1], config=TINY,
                                      options=_options())
  assert bool(warm.valid.any())
  _assert_same_suggestions(warm, want)


def test_step_traces_once(params, monkeypatch):
  """A new eps (any type) does not retrace; the step donates its state."""
  counted = jax.jit(chex.assert_max_traces(ST._step, n=1), static_argnames=("config", "options", "all_full"),
                    donate_argnums=(1,))
  monkeypatch.setattr(ST, "_step_jit", counted)
  frames, actions, segs = _episode(5, 5)
  state = ST.init_stream(TINY)
  for i, eps in enumerate([0.1, 0.05, np.float64(0.2), np.float32(0.0), 0.1]):
    old = state
    state, out = ST.step(params, state, frames[i], int(actions[i]), segs[i], config=TINY,
        options=_options(k=3, eps=eps))
  jax.block_until_ready(out)
  assert old.features.is_deleted()   # donated: its buffers went to the new state
  with pytest.raises(AssertionError, match="traced > 1"):
    ST.step(params, state, frames[0], int(actions[0]), segs[0], config=TINY,
        options=_options(k=2))   # a new k: a second trace


def test_vmap_over_robots_is_step_per_robot(params, monkeypatch):
  robots = 3
  episodes = [_episode(10 + r, 4) for r in range(robots)]
  frames, actions, segs = (np.stack([e[i] for e in episodes], axis=1) for i in range(3))   # [T, B, ...]
  singles = [ST.init_stream(TINY) for _ in range(robots)]
  batched = {chunk: ST.init_stream_batch(TINY, robots) for chunk in (None, 2)}   # 2: chunks of 2 and 1
  traces = collections.Counter()

  def counted_step_batch(*args, chunk, **kwargs):
    traces[chunk] += 1   # a Python side effect: once per trace
    return ST._step_batch(*args, chunk=chunk, **kwargs)

  monkeypatch.setattr(ST, "_step_batch_jit", jax.jit(counted_step_batch, static_argnames=("config", "options", "chunk"),
                                                     donate_argnums=(1,)))
  for t in range(frames.shape[0]):
    outs = [ST.step(params, singles[r], frames[t, r], actions[t, r], segs[t, r], config=TINY, options=_options())
            for r in range(robots)]
    singles = [o[0] for o in outs]
    for chunk in batched:
      batched[chunk], got = ST.step_batch(params, batched[chunk], frames[t], actions[t], segs[t], config=TINY,
                                          chunk=chunk, options=_options())
      for r in range(robots):
        _assert_same_suggestions(jax.tree.map(lambda x: x[r], got), outs[r][1])
        np.testing.assert_allclose(batched[chunk].features[r], singles[r].features, rtol=1e-6, atol=1e-6)
  assert traces == {None: 1, 2: 1}   # one trace per chunk setting, none per call
  assert bool(got.valid.any())


def test_robots_at_different_counts_batch_as_they_step_alone(params):
  """A batch where some robots have full windows and some are warm-starting (one started a new task)."""
  robots, steps = 3, 2 * TINY.c
  episodes = [_episode(50 + r, steps) for r in range(robots)]
  frames, actions, segs = (np.stack([e[i] for e in episodes], axis=1) for i in range(3))   # [T, B, ...]
  singles = [ST.init_stream(TINY) for _ in range(robots)]
  batched, slotted = ST.init_stream_batch(TINY, robots), ST.init_stream_batch(TINY, robots)   # each donated
  for t in range(steps):
    if t == TINY.c + 1:   # robot 1 starts a new task: its buffer and slots start over
      singles[1] = ST.init_stream(TINY)
      batched, slotted = (jax.tree.map(lambda b, x: b.at[1].set(x), b, ST.init_stream(TINY))
                          for b in (batched, slotted))
    outs = [ST.step(params, singles[r], frames[t, r], actions[t, r], segs[t, r], config=TINY,
        options=_options(min_context=1)) for r in range(robots)]
    singles = [o[0] for o in outs]
    batched, got = ST.step_batch(params, batched, frames[t], actions[t], segs[t], config=TINY,
        options=_options(min_context=1))
    # window="slots" for the batch: the robots with c pushes suggest as they do alone, the others nothing.
    slotted, from_slots = ST.step_batch(params, slotted, frames[t], actions[t], segs[t], config=TINY,
        options=_options(min_context=1, window="slots"))
    for r in range(robots):
      _assert_same_suggestions(jax.tree.map(lambda x: x[r], got), outs[r][1])
      if int(singles[r].count) >= TINY.c:
        _assert_same_suggestions(jax.tree.map(lambda x: x[r], from_slots), outs[r][1])
      else:
        assert not bool(from_slots.valid[r].any())
  assert int(batched.count[1]) < TINY.c <= int(batched.count[0])   # the last call mixed the two kinds


def test_push_vmaps_over_robots(params):
  frames, actions, _ = _episode(20, 3)      # 3 robots, one push each
  states = jax.vmap(lambda _: INC.init_stream(TINY))(jnp.arange(3))
  pushed = jax.jit(jax.vmap(functools.partial(INC.push, config=TINY), in_axes=(None, 0, 0, 0)))(
      params, states, frames, actions)
  for r in range(3):
    one = _pushed(params, frames[r:r + 1], actions[r:r + 1])
    np.testing.assert_allclose(pushed.features[r], one.features, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(pushed.actions[r], one.actions)
  np.testing.assert_array_equal(pushed.count, 1)
