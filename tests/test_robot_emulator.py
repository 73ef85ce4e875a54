"""The TCP emulator on loopback: every request round trip, a 10,000-line fuzz, a 10,000-request load run.

Each test starts its own emulator on 127.0.0.1 port 0 and stops it (context
manager, i.e. try/finally), so nothing outlives a test.
"""

import random
import socket
import threading

import numpy as np
import pytest

from sats_jax import actions as A
from sats_jax.robot import client as CL
from sats_jax.robot import controller as C
from sats_jax.robot import emulator as EM
from sats_jax.robot import errors as E
from sats_jax.robot import fuzz
from sats_jax.robot import interface as I
from sats_jax.robot import protocol as P

FAST = dict(time_scale=0.01)


class RawLink:
  """A bare socket speaking lines (what `nc` does)."""

  def __init__(self, address, timeout=5.0):
    self.sock = socket.create_connection(address, timeout=timeout)
    self.buf = b""

  def send(self, *lines):
    self.sock.sendall(b"".join((l if isinstance(l, bytes) else l.encode()) + b"\n" for l in lines))

  def line(self):
    while b"\n" not in self.buf:
      chunk = self.sock.recv(1 << 16)
      if not chunk:
        raise ConnectionError("closed")
      self.buf += chunk
    line, self.buf = self.buf.split(b"\n", 1)
    return line.decode("ascii")

  def ask(self, line, replies=1):
    self.send(line)
    return [self.line() for _ in range(replies)]

  def close(self):
    self.sock.close()


def test_every_request_round_trips_through_the_client():
  with EM.Emulator(config=C.ControllerConfig(dof=4, **FAST)) as emu:
    with CL.CraneClient(*emu.address, timeout=2.0) as crane:
      assert crane.hello == CL.HelloInfo(proto=1, dof=4, watchdog_ms=3000, camera=False, name="sats-emulator")
      crane.ping()
      expect = {"G": (0, 0, 0, True), "F": (0, -25, 0, True), "B": (0, 0, 0, True), "L": (-25, 0, 0, True),
                "R": (0, 0, 0, True), "D": (0, 0, 0, False), "P": (0, 0, 90, False), "N": (0, 0, 0, False)}
      for letter, (x, z, yaw, magnet) in expect.items():
        step = crane.act(A.ACTION_INDEX[letter], tau=0.5)
        s = step.observation.state
        assert (round(s.x * 1000), round(s.z * 1000), s.yaw, s.magnet) == (x, z, yaw, magnet), letter
        assert step.frame is None and not step.clamped and step.info["reply"].split()[1] == "DONE"
      for axis, value in (("x", -450), ("z", 300), ("h", 150), ("r", -180)):
        state = crane.servo(axis, value)
        assert {"x": state.x * 1000, "z": state.z * 1000, "h": state.hoist * 1000, "r": state.yaw}[axis] == value
      assert crane.magnet(True) and not crane.magnet(False)
      assert crane.home() == I.CraneState(0, 0, 0, 0, False, False)
      st = crane.status()
      assert st == CL.ControllerStatus(I.CraneState(0, 0, 0, 0, False, False), busy=False, last_error="NONE")
      assert crane.stop().state == st.state
      with pytest.raises(E.NoFrameError):
        crane.frame()
      assert crane.observe().frame is None
      assert crane.reset().state == st.state
    assert emu.stats["errors"] == 0


def test_stop_halts_a_running_motion():
  with EM.Emulator() as emu:          # time at 1x: SERVO x 450 would take 1.8 s
    link = RawLink(emu.address)
    try:
      link.send("1 SERVO x 450", "2 STOP")          # one segment: STOP is read while moving
      ack, stopped, ok = link.line(), link.line(), link.line()
      assert ack == "1 ACK ms=1800"
      assert stopped.startswith("1 ERR STOPPED x=") and int(stopped.split()[3][2:]) < 450
      assert ok.startswith("2 OK x=") and ok.endswith("busy=0 err=STOPPED")
      assert link.ask("3 STATUS")[0] == "3" + ok[1:]            # idle where it stopped
    finally:
      link.close()


def test_fuzz_ten_thousand_malformed_lines():
  lines = fuzz.malformed_lines(random.Random(1234), 10_000, dof=3)
  with EM.Emulator(config=C.ControllerConfig(**FAST)) as emu:
    link = RawLink(emu.address, timeout=20.0)
    try:
      sender = threading.Thread(target=link.send, args=[line for line, _, _ in lines])
      sender.start()
      replies = [link.line() for _ in lines]
      sender.join()
      codes = set()
      for (line, seq, code), reply in zip(lines, replies):
        r = P.parse_reply(reply)
        assert r.kind == "ERR" and r.code == code, (line, reply)
        assert seq is None or reply.split()[0] == seq, (line, reply)
        codes.add(code)
      assert codes == {"SYNTAX", "TOOLONG", "BADCHAR", "UNKNOWN", "ARGS", "RANGE", "VERSION", "UNSUPPORTED",
                       "NOFRAME"}
      status = P.parse_reply(link.ask("77 STATUS")[0])
      assert (status.seq, status.kind, status.fields["busy"], status.fields["x"]) == (77, "OK", "0", "0")
      assert status.fields["err"] in P.ERROR_CODES
    finally:
      link.close()
    assert emu.controller.motions_started == 0 and emu.stats["errors"] == 0
    assert emu.controller.lines_handled == len(lines) + 1


def test_load_ten_thousand_requests_none_lost():
  # How fast is measured in benchmarks/robot_link.py (a wall-clock rate is no test on a loaded host).
  per_link, links = 5000, 2
  with EM.Emulator(config=C.ControllerConfig(**FAST)) as emu:
    results, failures = CL.pipelined_load(*emu.address, per_link, links)
    assert not failures
    replies = [r for rs in results for r in rs]
    assert len(replies) == per_link * links and all(r.kind == "OK" for r in replies)
    assert all(P.parse_reply(r.line).seq is not None for r in replies)
    assert emu.controller.lines_handled == per_link * links + links   # + the HELLOs


def test_a_token_guards_the_link_and_wide_binds_need_one():
  with pytest.raises(ValueError, match="token"):
    EM.Emulator("0.0.0.0")
  assert EM.is_loopback("127.0.0.1") and EM.is_loopback("::1") and not EM.is_loopback("10.0.0.1")
  with EM.Emulator(config=C.ControllerConfig(token="s3cret", **FAST)) as emu:
    link = RawLink(emu.address)
    try:
      assert link.ask("1 STATUS") == ["1 ERR AUTH"]
      assert link.ask("2 HELLO 1 guess") == ["2 ERR AUTH"]
    finally:
      link.close()
    with pytest.raises(E.AuthError):
      CL.CraneClient(*emu.address)
    with CL.CraneClient(*emu.address, token="s3cret") as crane:
      assert crane.status().state.x == 0


def test_world_backed_emulator_has_a_camera():
  world = EM.ToyWorld(blocks=((0, 0),))
  with EM.Emulator(config=C.ControllerConfig(**FAST), backend=world) as emu:
    with CL.CraneClient(*emu.address) as crane:
      assert crane.hello.camera
      first = crane.reset()
      assert first.frame.shape == (48, 64, 3) and first.frame.dtype == np.uint8
      assert np.array_equal(first.frame, world.frame())
      grip = crane.act(A.ACTION_INDEX["G"])
      assert grip.observation.state.held and grip.observation.state.magnet and not grip.noop
      moved = crane.act(A.ACTION_INDEX["R"])
      assert moved.observation.state.held and not np.array_equal(moved.frame, first.frame)
      crane.frame_format = "RGB"
      assert np.array_equal(crane.frame(), moved.frame)
      with pytest.raises(E.UnsupportedError):
        crane.servo("x", 10)
      with pytest.raises(E.UnsupportedError):
        crane.magnet(True)


class _BrokenWorld:
  def step(self, action_index):
    raise RuntimeError(f"world failed on {action_index}")

  def frame(self):
    raise RuntimeError("no render")


def test_a_failing_world_is_an_error_reply_not_a_crash():
  with EM.Emulator(config=C.ControllerConfig(**FAST), backend=_BrokenWorld()) as emu:
    with CL.CraneClient(*emu.address) as crane:
      with pytest.raises(E.BackendError):
        crane.act(A.ACTION_INDEX["R"])
      with pytest.raises(E.BackendError):
        crane.frame()
      with pytest.raises(E.UnsupportedError):   # no reset(): HOME cannot home the world
        crane.reset()
      assert crane.status().last_error == "UNSUPPORTED"
    assert emu.stats["errors"] == 0
