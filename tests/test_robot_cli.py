"""``sats robot emulate|send|status``: bad input exits 2 with a clear message; a real session end to end."""

import argparse
import signal
import subprocess
import sys

import pytest

from sats_jax.robot import cli


def _run(argv):
  parser = argparse.ArgumentParser(prog="sats")
  cli.add_robot_commands(parser.add_subparsers(dest="command"))
  args = parser.parse_args(argv)
  return args.func(args)


@pytest.mark.parametrize("argv, message", [
    (["robot", "send", "--port", "7341", "R", "Q"], "unknown action 'Q'"),
    (["robot", "send", "--port", "7341", "--tau", "50", "R"], "--tau must be within"),
    (["robot", "emulate", "--host", "0.0.0.0", "--port", "0"], "without a shared token"),
    (["robot", "emulate", "--port", "0", "--faults", "drop=2"], "is a probability"),
    (["robot", "emulate", "--port", "0", "--faults", "lag=1"], "bad fault 'lag=1'"),
])
def test_bad_input_exits_2_with_a_message(argv, message, capsys):
  assert _run(argv) == 2
  assert message in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["robot"], ["robot", "fly"], ["robot", "send", "--port", "99999", "R"], ["robot", "send", "--port", "x", "R"],
    ["robot", "send", "--port", "7341"], ["robot", "status", "--timeout", "-1"], ["robot", "emulate", "--dof", "5"],
])
def test_bad_arguments_exit_2(argv, capsys):
  with pytest.raises(SystemExit) as bad:
    _run(argv)
  assert bad.value.code == 2 and "error:" in capsys.readouterr().err


def test_an_unreachable_crane_exits_1(capsys):
  assert _run(["robot", "status", "--port", "1", "--timeout", "0.2"]) == 1
  assert "cannot connect" in capsys.readouterr().err


_WITH_CTRL_C = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
                "sys.argv[0] = 'sats'; runpy.run_module('sats_jax.cli', run_name='__main__')")


def test_emulate_send_status_end_to_end(capsys):
  # Ctrl-C is how the emulator is stopped. A child inherits an ignored SIGINT (a run started in
  # the background of a shell without job control ignores it), and Python then installs no
  # KeyboardInterrupt handler, so the child gets SIGINT's default disposition back first.
  emulator = subprocess.Popen(
      [sys.executable, "-c", _WITH_CTRL_C, "robot", "emulate", "--port", "0", "--time-scale", "0.01"],
      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
  try:
    banner = emulator.stdout.readline()
    assert "listening on 127.0.0.1:" in banner, emulator.stderr.read() if emulator.poll() is not None else banner
    port = banner.split("127.0.0.1:")[1].split()[0]
    assert _run(["robot", "send", "--port", port, "R", "G,R", "F"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out] == ["R", "G", "R", "F"]
    assert out[-1].startswith("F  x=+0.050 z=-0.025") and "magnet=1" in out[-1]
    assert _run(["robot", "status", "--port", port]) == 0
    out = capsys.readouterr().out
    assert "protocol 1, dof 3" in out and "x=+0.050 z=-0.025" in out and "last_error=NONE" in out
    assert _run(["robot", "send", "--port", port, "P"]) == 1           # 3-DoF: unsupported
    assert "UNSUPPORTED" in capsys.readouterr().err
  finally:
    emulator.send_signal(signal.SIGINT)
    try:
      code = emulator.wait(timeout=10)
    except subprocess.TimeoutExpired:
      emulator.kill()
      code = emulator.wait()
    emulator.stdout.close()
    emulator.stderr.close()
  assert code == 0
