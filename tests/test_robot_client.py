"""The host client against a faulty link: disconnects mid-action, drops, delays, garbage, stuck servos.

The retry property is checked on the emulator's own counter: however many
times a request is resent, ``controller.motions_started`` grows by one per
action and the crane ends where the actions say.
"""

import socket
import threading
import time

import pytest

from sats_jax import actions as A
from sats_jax.robot import client as CL
from sats_jax.robot import controller as C
from sats_jax.robot import emulator as EM
from sats_jax.robot import errors as E
from sats_jax.robot import interface as I

R, L, F, B, G = (A.ACTION_INDEX[k] for k in "RLFBG")


def _emulator(faults="", **config):
  config.setdefault("time_scale", 0.01)
  return EM.Emulator(config=C.ControllerConfig(**config), faults=EM.FaultSpec.parse(faults))


def test_disconnect_mid_action_is_reported_and_a_retry_does_not_move_twice():
  # Line 1 is HELLO, line 2 the action: the link drops right after its ACK,
  # while the motion (1 s at time scale 0.3: 300 ms) still runs.
  with _emulator("disconnect_after=2", time_scale=0.3) as emu:
    crane = CL.CraneClient(*emu.address, timeout=1.0, retries=0)
    try:
      start = time.monotonic()
      with pytest.raises(E.CraneDisconnected) as lost:
        crane.act(R)
      assert time.monotonic() - start < crane.timeout
      assert lost.value.seq is not None and lost.value.request.endswith(" R 1000")
      assert emu.controller.busy                          # the motion goes on without its link
      reply = crane.request("R", 1000, seq=lost.value.seq)    # the same request again, after reconnecting
      assert reply.kind == "DONE" and reply.int_field("x") == 25
      assert crane.status().state.x == pytest.approx(0.025)
      assert emu.controller.motions_started == 1 and emu.stats["disconnects"] == 1
    finally:
      crane.close()


def test_a_retry_after_the_motion_finished_is_answered_from_the_cache():
  with _emulator("disconnect_after=2") as emu:
    with CL.CraneClient(*emu.address, timeout=1.0, retries=0) as crane:
      with pytest.raises(E.CraneDisconnected) as lost:
        crane.act(F)
      time.sleep(0.05)                                   # the 10 ms motion is over
      reply = crane.request("F", 1000, seq=lost.value.seq)
      assert reply.int_field("z") == -25
      assert crane.act(F).observation.state.z == pytest.approx(-0.05)   # a new request moves again
      assert emu.controller.motions_started == 2


def test_the_client_retries_a_lost_connection_by_itself():
  with _emulator("disconnect_after=2", time_scale=0.1) as emu:
    with CL.CraneClient(*emu.address, timeout=1.0, retries=2, backoff=0.0) as crane:
      step = crane.act(R)
      assert step.observation.state.x == pytest.approx(0.025)
      assert crane.stats["retries"] == 1 and crane.stats["reconnects"] == 1
      assert emu.controller.motions_started == 1


def test_dropped_replies_are_retried_without_double_moves():
  script = [R, R, F, L, B, R, G, R, F, F]
  with _emulator("drop=0.2,seed=7") as emu:
    with CL.CraneClient(*emu.address, timeout=0.1, retries=12, backoff=0.0) as crane:
      for action in script:
        crane.act(action)
      state = crane.status().state
    assert (round(state.x * 1000), round(state.z * 1000), state.magnet) == (75, -50, True)
    assert emu.controller.motions_started == len(script)
    assert emu.stats["dropped"] > 0 and crane.stats["retries"] > 0


def test_delayed_replies_time_out_then_succeed_with_a_longer_timeout():
  with _emulator("delay=0.15") as emu:
    with pytest.raises(E.CraneTimeout):
      CL.CraneClient(*emu.address, timeout=0.05, retries=0)
    with CL.CraneClient(*emu.address, timeout=1.0, retries=0) as crane:
      assert crane.act(B).observation.state.z == pytest.approx(0.025)


def test_garbage_on_the_link_is_skipped():
  with _emulator("garbage=0.3,seed=2") as emu:
    with CL.CraneClient(*emu.address, timeout=1.0) as crane:
      for _ in range(8):
        crane.act(R)
      assert crane.status().state.x == pytest.approx(0.2)
      assert crane.stats["garbage"] > 0 and emu.stats["garbage"] == crane.stats["garbage"]


def test_a_stuck_servo_is_a_typed_error_with_positions():
  with _emulator("stuck=x") as emu:
    with CL.CraneClient(*emu.address) as crane:
      with pytest.raises(E.StuckServoError) as stuck:
        crane.act(R)
      assert stuck.value.fields["axis"] == "x" and stuck.value.fields["x"] == "0"
      assert crane.act(F).observation.state.z == pytest.approx(-0.025)
      assert crane.status().last_error == "STUCK"


def test_pings_keep_the_watchdog_quiet_during_a_long_motion():
  # SERVO x 450 takes 1800 nominal ms = 720 ms at scale 0.4; the watchdog is 200 ms.
  with _emulator(time_scale=0.4, watchdog_ms=200) as emu:
    with CL.CraneClient(*emu.address, timeout=1.0) as crane:
      assert crane.servo("x", 450).x == pytest.approx(0.45)
      assert crane.stats["sent"] >= 4                  # HELLO, SERVO and heartbeats
    silent = socket.create_connection(emu.address, timeout=2.0)
    try:
      silent.sendall(b"1 SERVO x 0\n")
      data = b""
      while data.count(b"\n") < 2:
        data += silent.recv(4096)
      ack, end = data.decode().splitlines()[:2]
      assert ack == "1 ACK ms=720" and end.startswith("1 ERR WATCHDOG x=")
    finally:
      silent.close()


def test_the_client_is_a_robot():
  with _emulator() as emu:
    with CL.CraneClient(*emu.address) as crane:
      assert isinstance(crane, I.Robot) and crane.dof == 3
      with pytest.raises(ValueError):
        crane.act(8)
      with pytest.raises(ValueError):
        crane.act(R, tau=0.01)
      with pytest.raises(I.UnsupportedActionError):
        crane.act(A.ACTION_INDEX["P"])
      assert crane.observe().state == crane.reset().state == I.CraneState(0, 0, 0, 0, False, False)
    crane.close()                           # idempotent
    assert not crane.connected


def test_connect_refused_and_silent_controllers_fail_in_time():
  probe = socket.socket()
  probe.bind(("127.0.0.1", 0))
  port = probe.getsockname()[1]
  probe.close()
  with pytest.raises(E.CraneConnectError):
    CL.CraneClient("127.0.0.1", port, retries=0)
  mute = socket.socket()
  mute.bind(("127.0.0.1", 0))
  mute.listen(4)
  accepted = []
  acceptor = threading.Thread(target=lambda: [accepted.append(mute.accept()[0]) for _ in range(2)], daemon=True)
  acceptor.start()
  try:
    start = time.monotonic()
    with pytest.raises(E.CraneTimeout):
      CL.CraneClient(*mute.getsockname(), timeout=0.1, retries=1, backoff=0.0)
    assert time.monotonic() - start < 1.0
  finally:
    mute.close()
    for s in accepted:
      s.close()
