"""The firmware's parser and state machine, built for the host with g++, answer as the emulator does.

The module fixture compiles ``firmware/host_driver.cpp`` with the sketch's
``protocol.cpp`` into a temporary folder (skipped when g++ is absent); each
test feeds the same driver script to the binary and to
``controller.run_script`` (the emulator's controller on a counted clock) and
compares every reply line.
"""

import pathlib
import random
import shutil
import subprocess

import pytest

from sats_jax.robot import controller as C
from sats_jax.robot import fuzz
from sats_jax.robot import protocol as P

FIRMWARE = pathlib.Path(C.__file__).parent / "firmware"


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
  gxx = shutil.which("g++")
  if gxx is None:
    pytest.skip("g++ is not installed: the firmware's host build cannot be tested")
  exe = tmp_path_factory.mktemp("firmware") / "host_driver"
  cmd = [gxx, "-std=c++11", "-O1", "-Wall", "-Wextra", "-Werror", "-o", str(exe),
         str(FIRMWARE / "host_driver.cpp"), str(FIRMWARE / "sats_crane" / "protocol.cpp")]
  build = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
  assert build.returncode == 0, build.stderr
  return exe


def _both(driver, script: bytes, dof=3, watchdog_ms=3000, token=None):
  argv = [str(driver), str(dof), str(watchdog_ms)] + ([token] if token else [])
  run = subprocess.run(argv, input=script, capture_output=True, timeout=60)
  assert run.returncode == 0, run.stderr
  firmware = run.stdout.decode("ascii").splitlines()
  config = C.ControllerConfig(dof=dof, watchdog_ms=watchdog_ms, token=token, name="sats-crane")
  return firmware, C.run_script(script, config)


def test_a_session_by_hand(driver):
  script = b"".join(r + b"\n" for r in [
      b">1 HELLO 1", b">2 R", b"@500", b">3 STATUS", b"@settle", b">2 R", b">4 G 1000", b"@500",
      b">5 STOP", b">6 P", b">7 SERVO z -300", b"@1200", b">8 MAG 0", b"@stuck x", b">9 L", b"@settle",
      b">10 HOME", b"@settle", b">" + b"9" * 200, b">11 PING\x07", b">12 JUMP"])
  firmware, emulator = _both(driver, script)
  assert firmware == emulator == [
      "1 OK proto=1 dof=3 wd=3000 cam=0 name=sats-crane",
      "2 ACK ms=1000",
      "3 OK x=12 z=0 h=0 r=0 mag=0 held=0 busy=1 err=NONE",
      "2 DONE x=25 z=0 h=0 r=0 mag=0 held=0 clamped=0 noop=0",
      "2 DONE x=25 z=0 h=0 r=0 mag=0 held=0 clamped=0 noop=0",
      "4 ACK ms=1000",
      "4 ERR STOPPED x=25 z=0 h=150 r=0 mag=1 held=1",
      "5 OK x=25 z=0 h=150 r=0 mag=1 held=1 busy=0 err=STOPPED",
      "6 ERR UNSUPPORTED",
      "7 ACK ms=1200",
      "7 DONE x=25 z=-300 h=150 r=0 mag=1 held=1 clamped=0 noop=0",
      "8 OK mag=0 held=0",
      "9 ACK ms=1000",
      "9 ERR STUCK axis=x x=25 z=-300 h=150 r=0 mag=0 held=0",
      "10 ACK ms=1200",
      "10 ERR STUCK axis=x x=25 z=0 h=0 r=0 mag=0 held=0",
      "- ERR TOOLONG",
      "11 ERR BADCHAR",
      "12 ERR UNKNOWN",
  ]


@pytest.mark.parametrize("seed, dof, watchdog_ms, token", [
    (0, 3, 3000, None), (1, 4, 500, "t0k"), (2, 3, 0, None), (3, 4, 3000, None)])
def test_random_sessions_match_the_emulator(driver, seed, dof, watchdog_ms, token):
  script = fuzz.random_script(random.Random(seed), 3000, dof=dof, token=token)
  firmware, emulator = _both(driver, script, dof, watchdog_ms, token)
  assert len(firmware) == len(emulator) > 2000
  mismatch = next((i for i, (a, b) in enumerate(zip(firmware, emulator)) if a != b), None)
  assert mismatch is None, (firmware[mismatch], emulator[mismatch])
  kinds = {line.split()[1] for line in emulator} | {line.split()[2] for line in emulator if " ERR " in line}
  assert {"ACK", "DONE", "OK", "BUSY", "STOPPED", "STUCK", "SEQ", "TOOLONG", "BADCHAR"} <= kinds


def test_ten_thousand_malformed_lines_match(driver):
  lines = fuzz.malformed_lines(random.Random(99), 10_000, dof=3)
  script = b"".join(b">" + line + b"\n" for line, _, _ in lines)
  firmware, emulator = _both(driver, script)
  assert firmware == emulator
  for (line, seq, code), reply in zip(lines, firmware):
    r = P.parse_reply(reply)
    assert r.code == code and (seq is None or reply.split()[0] == seq), (line, reply)
