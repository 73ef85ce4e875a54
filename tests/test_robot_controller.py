"""The controller state machine on a counted clock, and the protocol's small pieces.

Every expectation here is worked out by hand from PROTOCOL.md: 25 mm steps,
rail ends at +-450 / +-300, the G/D stroke (down by 45% of tau, the magnet at
50%, up from 55%), servo speeds (x, z 250 mm/s), the retry cache.
"""

import random
import struct
import zlib

import numpy as np
import pytest

from sats_jax.robot import controller as C
from sats_jax.robot import emulator as EM
from sats_jax.robot import errors as E
from sats_jax.robot import frames
from sats_jax.robot import protocol as P


def _make(**kw):
  ctl = C.Controller(C.ControllerConfig(**kw))
  return ctl, ctl.open_session()


def _send(ctl, s, line, now=0):
  ctl.feed(s, line.encode("latin-1") + b"\n", now)
  ctl.tick(now)
  out = list(s.out)
  s.out.clear()
  return out


def _tick(ctl, s, now):
  ctl.tick(now)
  out = list(s.out)
  s.out.clear()
  return out


def _state(x=0, z=0, h=0, r=0, mag=0, held=0):
  return P.state_fields(x, z, h, r, mag, held)


def test_moves_follow_the_simulated_crane_axes():
  ctl, s = _make()
  assert _send(ctl, s, "1 R", 0) == ["1 ACK ms=1000"]
  assert _tick(ctl, s, 999) == []
  assert _tick(ctl, s, 1000) == [f"1 DONE {_state(x=25)} clamped=0 noop=0"]
  _send(ctl, s, "2 F 500", 1000)
  assert _tick(ctl, s, 1500) == [f"2 DONE {_state(x=25, z=-25)} clamped=0 noop=0"]
  _send(ctl, s, "3 L", 1500)
  _send(ctl, s, "4 B", 2500)   # L is over at 2500, so B is accepted
  assert _tick(ctl, s, 3500) == [f"4 DONE {_state()} clamped=0 noop=0"]


def test_rail_ends_clamp_and_report():
  ctl, s = _make()
  _send(ctl, s, "1 SERVO x 440")
  assert _tick(ctl, s, 1760) == [f"1 DONE {_state(x=440)} clamped=0 noop=0"]  # 440 mm at 250 mm/s
  _send(ctl, s, "2 R", 2000)
  assert _tick(ctl, s, 3000) == [f"2 DONE {_state(x=450)} clamped=1 noop=0"]
  _send(ctl, s, "3 R", 3000)
  assert _tick(ctl, s, 4000) == [f"3 DONE {_state(x=450)} clamped=1 noop=1"]


def test_grip_stroke_and_magnet_timing():
  ctl, s = _make()
  _send(ctl, s, "1 G")
  assert _send(ctl, s, "2 STATUS", 225) == [f"2 OK {_state(h=75)} busy=1 err=NONE"]     # 150 * 225 / 450
  assert _send(ctl, s, "3 STATUS", 499) == [f"3 OK {_state(h=150)} busy=1 err=NONE"]
  assert _send(ctl, s, "4 STATUS", 500) == [f"4 OK {_state(h=150, mag=1, held=1)} busy=1 err=NONE"]
  assert _send(ctl, s, "5 STATUS", 775) == [f"5 OK {_state(h=75, mag=1, held=1)} busy=1 err=NONE"]
  assert _tick(ctl, s, 1000) == [f"1 DONE {_state(mag=1, held=1)} clamped=0 noop=0"]
  _send(ctl, s, "6 G", 1000)   # G while holding: a no-op (the hoist stays up)
  assert _send(ctl, s, "7 STATUS", 1225) == [f"7 OK {_state(mag=1, held=1)} busy=1 err=NONE"]
  assert _tick(ctl, s, 2000) == [f"6 DONE {_state(mag=1, held=1)} clamped=0 noop=1"]
  _send(ctl, s, "8 D", 2000)
  assert _tick(ctl, s, 3000) == [f"8 DONE {_state()} clamped=0 noop=0"]


def test_a_repeated_seq_is_answered_without_moving_twice():
  ctl, s = _make()
  _send(ctl, s, "5 R")
  assert _send(ctl, s, "5 R", 400) == ["5 ACK ms=600"]       # still running: time left
  done = _tick(ctl, s, 1000)
  assert done == [f"5 DONE {_state(x=25)} clamped=0 noop=0"]
  assert _send(ctl, s, "5 R", 5000) == done                    # finished: the same final reply
  assert _send(ctl, s, "5 L", 5000) == ["5 ERR SEQ"]           # the seq of another request
  assert _send(ctl, s, "5 STATUS", 5000)[0].startswith("5 OK x=25 ")   # queries are never cached
  assert ctl.motions_started == 1 and ctl.pose[0] == 25


def test_a_motion_survives_its_link_and_the_retry_gets_the_result():
  ctl = C.Controller()
  a, b = ctl.open_session(), ctl.open_session()
  _send(ctl, a, "9 R")
  ctl.close_session(a)
  assert _send(ctl, b, "9 R", 500) == ["9 ACK ms=500"]
  assert _tick(ctl, b, 1000) == [f"9 DONE {_state(x=25)} clamped=0 noop=0"]
  assert a.out == [] and ctl.motions_started == 1


def test_busy_and_stop():
  ctl, s = _make()
  _send(ctl, s, "1 SERVO z -300")              # 300 mm at 250 mm/s: 1200 ms
  assert _send(ctl, s, "2 R", 10) == ["2 ERR BUSY"]
  assert _send(ctl, s, "3 MAG 1", 10) == ["3 ERR BUSY"]
  assert _send(ctl, s, "4 STOP", 600) == [f"1 ERR STOPPED {_state(z=-150)}",
                                          f"4 OK {_state(z=-150)} busy=0 err=STOPPED"]
  assert _send(ctl, s, "1 SERVO z -300", 700) == [f"1 ERR STOPPED {_state(z=-150)}"]   # replayed


def test_watchdog_stops_a_silent_motion_and_ping_feeds_it():
  ctl, s = _make(watchdog_ms=100)
  _send(ctl, s, "1 SERVO x 450")                # 1800 ms
  assert _send(ctl, s, "2 PING", 90) == ["2 OK"]
  assert _tick(ctl, s, 189) == []
  assert _tick(ctl, s, 190) == [f"1 ERR WATCHDOG {_state(x=47)}"]   # 450 * 190 / 1800, truncated
  assert _send(ctl, s, "3 STATUS", 200)[0].endswith("busy=0 err=WATCHDOG")


def test_dof_and_gripper_turn_limits():
  ctl3, s3 = _make(dof=3)
  assert _send(ctl3, s3, "1 P") == ["1 ERR UNSUPPORTED"]
  assert _send(ctl3, s3, "2 SERVO r 90") == ["2 ERR UNSUPPORTED"]
  ctl, s = _make(dof=4)
  for k, (line, r, clamped) in enumerate([("P", 90, 0), ("P", 180, 0), ("P", 180, 1), ("N", 90, 0)]):
    _send(ctl, s, f"{k} {line}", 1000 * k)
    assert _tick(ctl, s, 1000 * k + 1000)[0].endswith(f"r={r} mag=0 held=0 clamped={clamped} noop={clamped}")


def test_stuck_servos_fail_their_motions_only():
  ctl, s = _make(stuck="xh")
  _send(ctl, s, "1 R")
  assert _tick(ctl, s, 1000) == [f"1 ERR STUCK axis=x {_state()}"]
  _send(ctl, s, "2 F", 1000)
  assert _tick(ctl, s, 2000) == [f"2 DONE {_state(z=-25)} clamped=0 noop=0"]
  _send(ctl, s, "3 G", 2000)                    # the hoist is stuck: the magnet never switches
  assert _tick(ctl, s, 3000) == [f"3 ERR STUCK axis=h {_state(z=-25)}"]


def test_home_moves_everything_to_zero_at_servo_speed():
  ctl, s = _make()
  _send(ctl, s, "1 SERVO x 250")
  _tick(ctl, s, 1000)
  _send(ctl, s, "2 MAG 1", 1000)
  assert _send(ctl, s, "3 HOME", 1000) == ["3 ACK ms=1000"]   # 250 mm at 250 mm/s
  assert _send(ctl, s, "4 STATUS", 1500) == [f"4 OK {_state(x=125, mag=1, held=1)} busy=1 err=NONE"]
  assert _tick(ctl, s, 2000) == [f"3 DONE {_state()} clamped=0 noop=0"]


@pytest.mark.parametrize("line, reply", [
    ("", "- ERR SYNTAX"),
    ("   ", "- ERR SYNTAX"),
    ("7", "7 ERR SYNTAX"),
    ("07 PING", "- ERR SYNTAX"),
    ("1234567890 PING", "- ERR SYNTAX"),
    ("999999999 ping", "999999999 OK"),
    ("  7   PING  ", "7 OK"),
    ("7 PING\r", "7 OK"),
    ("7 JUMP", "7 ERR UNKNOWN"),
    ("1 2 3 4 5 6 7 8 9", "1 ERR UNKNOWN"),
    ("7 STATUS 1", "7 ERR ARGS"),
    ("7 PING 1 2 3 4 5 6 7", "7 ERR ARGS"),
    ("7 R x", "7 ERR ARGS"),
    ("7 R 1234567", "7 ERR ARGS"),
    ("7 R 99", "7 ERR RANGE"),
    ("7 R 10001", "7 ERR RANGE"),
    ("7 P 5", "7 ERR RANGE"),
    ("7 p", "7 ERR UNSUPPORTED"),
    ("7 SERVO q 1", "7 ERR ARGS"),
    ("7 SERVO x 451", "7 ERR RANGE"),
    ("7 SERVO H -1", "7 ERR RANGE"),
    ("7 MAG 2", "7 ERR RANGE"),
    ("7 MAG on", "7 ERR ARGS"),
    ("7 HELLO 2", "7 ERR VERSION proto=1"),
    ("7 HELLO one", "7 ERR ARGS"),
    ("7 HELLO 1 " + "t" * 33, "7 ERR ARGS"),
    ("7 HELLO 1", "7 OK proto=1 dof=3 wd=3000 cam=0 name=sats-emulator"),
    ("7 FRAME", "7 ERR NOFRAME"),
    ("7 FRAME gif", "7 ERR ARGS"),
    ("7 PING \x01", "7 ERR BADCHAR"),
    ("7\x7f PING", "- ERR BADCHAR"),
    ("7 PING \xe9", "7 ERR BADCHAR"),
    ("7 PING" + " " * 122, "7 OK"),                   # exactly 128 bytes
    ("7 PING" + " " * 122 + "\r", "7 OK"),
    ("7 PING" + " " * 123, "7 ERR TOOLONG"),         # 129 bytes
    ("7 " + "x" * 5000, "7 ERR TOOLONG"),
    ("x" * 200, "- ERR TOOLONG"),
])
def test_each_line_gets_its_reply(line, reply):
  ctl, s = _make()
  assert _send(ctl, s, line) == [reply]


def test_lines_split_across_reads_and_overflow():
  ctl, s = _make()
  for byte in b"3 STATUS\n":
    ctl.feed(s, bytes([byte]), 0)
  assert s.out == [f"3 OK {_state()} busy=0 err=NONE"]
  s.out.clear()
  ctl.feed(s, b"4 PING ", 0)
  for _ in range(10):
    ctl.feed(s, b"y" * 1000, 0)          # an endless line is not kept in memory
  assert len(s.buf) <= P.MAX_LINE
  ctl.feed(s, b"yy\n5 PING\n", 0)
  assert s.out == ["4 ERR TOOLONG", "5 OK"]


def test_token_is_required_per_link():
  ctl = C.Controller(C.ControllerConfig(token="t0k"))
  s = ctl.open_session()
  assert _send(ctl, s, "1 STATUS") == ["1 ERR AUTH"]
  assert _send(ctl, s, "2 HELLO 1") == ["2 ERR AUTH"]
  assert _send(ctl, s, "3 HELLO 1 bad") == ["3 ERR AUTH"]
  assert _send(ctl, s, "4 HELLO 1 t0k")[0].startswith("4 OK proto=1")
  assert _send(ctl, s, "5 PING") == ["5 OK"]
  other = ctl.open_session()
  assert _send(ctl, other, "6 PING") == ["6 ERR AUTH"]


def test_config_is_validated():
  for bad in (dict(dof=5), dict(watchdog_ms=-1), dict(time_scale=0), dict(stuck="q"), dict(name="a b"),
              dict(token="x" * 33)):
    with pytest.raises(ValueError):
      C.ControllerConfig(**bad)


def test_parse_reply():
  r = P.parse_reply("12 DONE x=25 z=0 h=0 r=0 mag=1 held=1 clamped=0 noop=0")
  assert (r.seq, r.kind, r.code, r.final, r.int_field("x"), r.fields["mag"]) == (12, "DONE", None, True, 25, "1")
  r = P.parse_reply("- ERR SYNTAX")
  assert (r.seq, r.kind, r.code) == (None, "ERR", "SYNTAX")
  assert not P.parse_reply("3 ACK ms=10").final
  assert P.parse_reply("3 ERR NEWCODE").code == "NEWCODE"     # a newer controller's code passes
  for bad in ("", "x OK", "3 YES", "3 ERR", "3 OK X=1", "3 OK 5", "\x90\x91 OK"):
    with pytest.raises(ValueError):
      P.parse_reply(bad)


def test_format_request_checks():
  assert P.format_request(7, "R", 1000) == "7 R 1000"
  for args in ((-1, "R"), (P.MAX_SEQ + 1, "R"), (1, "JUMP"), (1, "HELLO", "x" * 200)):
    with pytest.raises(ValueError):
      P.format_request(*args)


def test_every_error_code_has_a_typed_error():
  assert set(E.ERROR_CLASSES) == set(P.ERROR_CODES)
  for code, cls in E.ERROR_CLASSES.items():
    err = E.from_reply(P.parse_reply(f"4 ERR {code}"), "4 X")
    assert type(err) is cls and err.code == code and err.seq == 4 and isinstance(err, E.CraneError)
  assert isinstance(E.UnsupportedError("x"), E.interface.UnsupportedActionError)
  assert type(E.from_reply(P.parse_reply("4 ERR NEWCODE"))) is E.ControllerError


def _png_with_filters(img):
  """A PNG whose rows use filters 0-4 in turn (the decoder must undo each)."""
  h, w, _ = img.shape
  x = img.reshape(h, w * 3).astype(np.int32)
  rows = []
  for i in range(h):
    kind, prev = i % 5, x[i - 1] if i else np.zeros(w * 3, np.int32)
    left = np.concatenate([np.zeros(3, np.int32), x[i, :-3]])
    up_left = np.concatenate([np.zeros(3, np.int32), prev[:-3]])
    if kind == 0:
      pred = 0
    elif kind == 1:
      pred = left
    elif kind == 2:
      pred = prev
    elif kind == 3:
      pred = (left + prev) >> 1
    else:
      p = left + prev - up_left
      pa, pb, pc = abs(p - left), abs(p - prev), abs(p - up_left)
      pred = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, prev, up_left))
    rows.append(bytes([kind]) + ((x[i] - pred) & 255).astype(np.uint8).tobytes())
  header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
  return (b"\x89PNG\r\n\x1a\n" + frames._chunk(b"IHDR", header)
          + frames._chunk(b"IDAT", zlib.compress(b"".join(rows))) + frames._chunk(b"IEND", b""))


def test_frames_round_trip():
  img = np.random.default_rng(0).integers(0, 256, (7, 5, 3), dtype=np.uint8)
  assert np.array_equal(frames.decode_png(frames.encode_png(img)), img)
  assert np.array_equal(frames.decode_png(_png_with_filters(img)), img)
  for fmt in P.FRAME_FORMATS:
    fields = dict(t.split("=", 1) for t in frames.encode_frame(img, fmt).split())
    assert np.array_equal(frames.decode_frame(fields), img)
  with pytest.raises(ValueError):
    frames.decode_frame({"width": "5", "height": "7", "fmt": "rgb", "data": "AAAA"})
  with pytest.raises(ValueError):
    frames.encode_frame(np.zeros((4, 4), np.uint8))


def test_fault_spec_parse():
  f = EM.FaultSpec.parse("drop=0.1, delay=0.05,disconnect_after=5,garbage=0.01,stuck=x,seed=3")
  assert f == EM.FaultSpec(drop=0.1, delay=0.05, disconnect_after=5, garbage=0.01, stuck="x", seed=3)
  assert EM.FaultSpec.parse("") == EM.FaultSpec() == EM.FaultSpec.parse(None)
  for bad in ("drop", "drop=2", "lag=1", "drop=x", "stuck=q", "delay=-1", "seed=1,seed=2", "disconnect_after=1.5"):
    with pytest.raises(ValueError):
      EM.FaultSpec.parse(bad)


def test_toy_world_follows_the_action_rules():
  world = EM.ToyWorld(blocks=((0, 0),))
  assert world.step(0)["held"]                   # G over the block
  info = world.step(4)                           # R carries it
  assert info["held"] and info["x"] == pytest.approx(0.025) and world.blocks == [(25, 0)]
  assert not world.step(5)["held"] and world.blocks == [(25, 0)]   # D puts it down
  for _ in range(30):
    info = world.step(4)
  assert info["clamped"] and info["x"] == pytest.approx(0.45)
  assert world.frame().shape == (48, 64, 3)


def test_run_script_counts_time():
  out = C.run_script(b">1 R\n@999\n>2 STATUS\n@1\n@stuck x\n>3 R\n@settle\n")
  assert out == ["1 ACK ms=1000", f"2 OK {_state(x=24)} busy=1 err=NONE",
                 f"1 DONE {_state(x=25)} clamped=0 noop=0", "3 ACK ms=1000", f"3 ERR STUCK axis=x {_state(x=25)}"]


def test_seeded_fuzz_lines_are_deterministic():
  from sats_jax.robot import fuzz  # pylint: disable=g-import-not-at-top
  a, b = fuzz.malformed_lines(random.Random(5), 200), fuzz.malformed_lines(random.Random(5), 200)
  assert a == b and all(b"\n" not in line for line, _, _ in a)
