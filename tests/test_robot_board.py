"""The firmware as a board runs it: built with the Arduino core, on a simulated ATmega328P, over TCP.

The module's board (``simboard.SimulatedBoard``) is the shipped sketch, built
for the Uno by ``firmware/Makefile`` with Debian's ``arduino-core-avr`` and
``gcc-avr``, running in real time under simavr (``firmware/sim_board.c``) with
UART0 on a pty that ``socat`` bridges to TCP exactly as ``docs/own_crane.md``
tells users to bridge a real board.  The tests drive that port with the
project's client, CLI and assistant, and read the servo and magnet pins off
the harness's trace.  Without the toolchain they skip, saying what to install;
under ``CI=true`` (``.ci/run`` installs it) that is a failure.
"""

from __future__ import annotations

import os
import random
import re
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from sats_jax.actions import parse_actions
from sats_jax.assist import assistant as AS
from sats_jax.assist import mission as M
from sats_jax.assist import operators as O
from sats_jax.assist.segment import palette_segmenter
from sats_jax.robot import client as CL
from sats_jax.robot import controller as C
from sats_jax.robot import fuzz
from sats_jax.robot import protocol as P
from sats_jax.robot import simboard as SB

from test_robot_mission import TOY, PersistPredictor

# The sketch's servo mapping (sats_crane.ino: kLow/kHigh onto kMinUs/kMaxUs, Arduino's integer map()).
LOW = {"x": -450, "z": -300, "h": 0}
HIGH = {"x": 450, "z": 300, "h": 150}


def expected_us(axis: str, value: int) -> int:
  lo, hi = LOW[axis], HIGH[axis]
  return int((value - lo) * 1000 / (hi - lo)) + 1000  # map() truncates toward zero; value - lo >= 0


@pytest.fixture(scope="module")
def board(tmp_path_factory):
  missing = SB.missing_tools()
  if missing:
    message = f"the simulated board needs {', '.join(missing)} (apt-get install {' '.join(SB.APT_PACKAGES)})"
    if os.environ.get("CI") == "true":
      pytest.fail(message + "; CI=true, where these tests must run, not be skipped", pytrace=False)
    pytest.skip(message)
  with SB.SimulatedBoard(tmp_path_factory.mktemp("board")) as b:
    yield b


def client(board) -> CL.CraneClient:
  return CL.CraneClient(*board.address, timeout=8.0, fetch_frames=False)


@pytest.fixture
def homed(board):
  """Each test starts from the same pose.  One client at a time: the bridge forks one process per client,
  and two of them on one pty would share its replies at random (as on a real board)."""
  with client(board) as crane:
    crane.home()


def test_the_sketch_builds_for_uno_and_mega_with_the_core_alone_within_its_limits(board, tmp_path):
  uno, mega = board.size, SB.build(tmp_path, "mega")
  assert uno["board"] == "uno" and uno["ram"] <= 1300 and uno["flash"] <= 16 * 1024
  assert mega["board"] == "mega" and mega["flash"] <= 16 * 1024
  assert uno["hex"].stat().st_size > 0 and mega["hex"].stat().st_size > 0
  # The sketch's header states the Uno's figures: it must say what the build measures.
  header = (SB.FIRMWARE / "sats_crane" / "sats_crane.ino").read_text()
  m = re.search(r"Uno \(ATmega328P\): (\d+) B of flash .*?, (\d+) B of static RAM", header, re.S)
  assert m, "the sketch's header lost its measured sizes"
  assert (int(m[1]), int(m[2])) == (uno["flash"], uno["ram"])


@pytest.mark.parametrize("seed", [0, 1])
def test_the_board_answers_a_script_as_the_emulator_does(board, seed):
  board.reset()  # the emulator's controller starts from power-on: at zero, nothing remembered
  script = fuzz.board_script(random.Random(seed), 70)
  got = SB.play(board.address, script)
  want = C.run_script(script, C.ControllerConfig(dof=3, watchdog_ms=3000, name="sats-crane"))
  assert len(want) > 70
  assert got == want


def _settled_pulse(board, axis: str, after_s: float = 0.15) -> float:
  time.sleep(after_s)  # a few 20 ms frames at the new pose
  return board.pulses(axis)[-1][1]


def test_servo_pulses_follow_each_commanded_pose_and_the_magnet_follows_g_and_d(board, homed):
  with client(board) as link:
    _servo_and_magnet(board, link)


def _servo_and_magnet(board, link):
  for axis, value in (("x", 300), ("z", -120), ("x", -450), ("h", 150), ("h", 40)):
    state = link.servo(axis, value)
    assert round(getattr(state, {"x": "x", "z": "z", "h": "hoist"}[axis]) * 1000) == value
    assert _settled_pulse(board, axis) == pytest.approx(expected_us(axis, value), abs=10.0)
  assert _settled_pulse(board, "z") == pytest.approx(expected_us("z", -120), abs=10.0)
  link.home()
  for axis in "xzh":
    assert _settled_pulse(board, axis) == pytest.approx(expected_us(axis, 0), abs=10.0)
  before = len(board.levels("mag"))
  link.act(parse_actions("G")[0], 0.4)
  time.sleep(0.05)
  assert board.levels("mag")[before:] == [(pytest.approx(board.levels("mag")[-1][0]), 1)]
  link.act(parse_actions("D")[0], 0.4)
  time.sleep(0.05)
  assert [level for _, level in board.levels("mag")[before:]] == [1, 0]


def test_pulses_sweep_through_a_motion(board, homed):
  start = board.pulses("x")[-1][0]
  with client(board) as link:
    link.act(parse_actions("R")[0], 1.0)  # x 0 -> 25 mm over 1 s
  widths = [w for t, w in board.pulses("x") if t > start]
  assert widths[0] == pytest.approx(expected_us("x", 0), abs=10.0)
  assert _settled_pulse(board, "x") == pytest.approx(expected_us("x", 25), abs=10.0)
  # Rises with the carriage: each pulse within the 10 us tolerance of the one before (an edge can wait a few
  # us behind another interrupt, Timer0's millis() or the UART's, as on the chip).
  assert np.all(np.diff(widths) > -10.0)
  assert widths[-1] - widths[0] > 20.0
  assert len(set(round(w) for w in widths)) > 10  # many steps between, not a jump


def test_the_watchdog_stops_a_motion_when_lines_stop_coming(board, homed):
  with socket.create_connection(board.address, timeout=8.0) as sock:
    reader = SB.LineReader(sock)
    SB.send_paced(sock, b"900 R 5000\n")
    t0 = time.monotonic()
    assert reader.line(2.0) == "900 ACK ms=5000"
    reply = reader.line(6.0)
    waited = time.monotonic() - t0
  # 3000 ms of 5000 into a 25 mm move: x = 15, on the board's own clock.  The simulation never runs ahead of
  # the wall clock, so that took at least 3 s here too (a loaded host may take longer: no upper bound).
  assert reply == "900 ERR WATCHDOG x=15 z=0 h=0 r=0 mag=0 held=0"
  assert waited >= 2.9
  assert _settled_pulse(board, "x") == pytest.approx(expected_us("x", 15), abs=10.0)


def test_after_any_burst_the_next_complete_line_is_answered(board, homed):
  rng = random.Random(3)
  with socket.create_connection(board.address, timeout=8.0) as sock:
    reader = SB.LineReader(sock)
    for k in range(5):
      # Faster than the wire: lines of random bytes, one line of 513 bytes and bytes without a newline,
      # all at once; the UART's 64-byte buffer overruns and the firmware loses bytes.
      burst = b"".join(bytes(rng.randrange(256) for _ in range(rng.randint(1, 120))).replace(b"\n", b"?") + b"\n"
                       for _ in range(30))
      sock.sendall(burst + b"7 PING " + b"x" * 506 + b"\n" + bytes(rng.randrange(256) for _ in range(300)))
      # End whatever line the burst left open, then one complete line: its reply must come.
      SB.send_paced(sock, b"\n%d PING\n" % (800 + k))
      deadline = time.monotonic() + 10.0
      while reader.line(deadline - time.monotonic()) != f"{800 + k} OK":
        pass
  # A new client, at once, is answered too: the link never goes deaf.
  with socket.create_connection(board.address, timeout=8.0) as sock:
    reader = SB.LineReader(sock)
    SB.send_paced(sock, b"810 PING\n")
    assert reader.line(3.0) == "810 OK"


def test_the_cli_reads_status_and_sends_actions_through_the_bridge(board, homed):
  host, port = board.address
  base = [sys.executable, "-m", "sats_jax.cli", "robot"]
  status = subprocess.run(base + ["status", "--host", host, "--port", str(port), "--timeout", "8"],
                          capture_output=True, text=True, timeout=60)
  assert status.returncode == 0, status.stderr
  assert status.stdout.startswith("sats-crane: protocol 1, dof 3, watchdog 3000 ms")
  assert "x=+0.000 z=+0.000 hoist=0.000" in status.stdout
  send = subprocess.run(base + ["send", "--host", host, "--port", str(port), "--timeout", "8", "--tau", "0.2",
                                "G", "F", "F", "R", "R", "D"], capture_output=True, text=True, timeout=60)
  assert send.returncode == 0, send.stderr
  with client(board) as link:
    state = link.status().state
  assert (round(state.x * 1000), round(state.z * 1000), state.magnet) == (50, -50, False)


def test_an_assisted_mission_runs_through_the_simulated_board(board, homed):
  from sats_jax.robot.world_backend import WorldBackend, WorldCamera  # MuJoCo: imported where needed
  robot = WorldCamera(client(board), WorldBackend("gm", PersistPredictor.image_size[0]))
  assistant = AS.Assistant([robot], PersistPredictor(), segment_fn=palette_segmenter("gm"), autonomous_tau=0.1)
  plan = np.array(parse_actions(TOY), np.int32)
  tasks = [O.Task("toy", plan, np.full(len(plan), 0.1, np.float32), "a", 0.0) for _ in range(2)]
  try:
    result = M.run_mission(assistant, O.SimulatedOperator(O.VISUAL), [tasks])
  finally:
    robot.close()
  # The same mission as against the emulator (test_robot_mission.py): R4 F4 accepted in each task.
  assert result.tasks_completed == 2 and result.wrong_autonomous == 0
  assert result.car == pytest.approx(16 / 28)
  # The world followed the board all the way (WorldCamera checks each pose): the block was carried, twice.
  backend = robot.backend
  pose, source = backend.world.object_poses(backend.state)[0, :3], backend.world.scene.source
  assert float(pose[0]) == pytest.approx(source[0] + 6 * P.STEP_MM / 1000, abs=3e-3)
  assert float(pose[2]) == pytest.approx(source[1] - 6 * P.STEP_MM / 1000, abs=3e-3)
