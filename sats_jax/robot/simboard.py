"""The crane's firmware on a simulated board: the sketch built with the Arduino core, run under simavr.

``SimulatedBoard`` builds ``firmware/`` with its Makefile (the sketch for the
Uno, with Debian's ``arduino-core-avr`` and ``gcc-avr``, and the simavr harness
``firmware/sim_board.c``), runs the ELF on a simulated ATmega328P in real time
with UART0 on a pseudo-terminal, and bridges that pty to TCP with ``socat``
exactly as ``docs/own_crane.md`` tells users to bridge a real board's
``/dev/ttyACM0``.  The project's client (``client.CraneClient``), the CLI
(``sats robot status --link``) and the assistant then drive it as they drive a
real crane.  The harness traces the servo and magnet pins: ``pulses`` and
``levels`` read what the board put on them.

``play`` sends a driver script (``fuzz.board_script``) at the line rate
(115200 baud, 8N1: 86.8 us a byte) and returns every reply, for the comparison
with the emulator's controller on the same script (``controller.run_script``).

Needs (Debian/Ubuntu): ``apt-get install gcc-avr avr-libc arduino-core-avr
libsimavr-dev libsimavrparts1 libelf-dev socat``; ``missing_tools`` says what is
absent.
"""

from __future__ import annotations

import os
import pathlib
import re
import shutil
import signal
import socket
import subprocess
import threading
import time

FIRMWARE = pathlib.Path(__file__).resolve().parent / "firmware"
ARDUINO_CORE = pathlib.Path("/usr/share/arduino/hardware/arduino/avr/cores/arduino")
SIMAVR_HEADER = pathlib.Path("/usr/include/simavr/sim_avr.h")
APT_PACKAGES = ("gcc-avr", "avr-libc", "arduino-core-avr", "libsimavr-dev", "libsimavrparts1", "libelf-dev", "socat")
BAUD = 115200
BYTE_S = 10.0 / BAUD  # one 8N1 frame
# -t 0: a bridge process whose client has gone ends at once; with socat's default 0.5 s linger it goes on
# reading the pty and takes the first bytes of the replies meant for a client that reconnects sooner.
# nodelay: each reply goes out as the board sends it (without, Nagle's algorithm holds a reply's tail until
# the client's delayed ACK, tens of ms on every round trip).  hupcl=0: DTR stays up between clients, so a
# real Uno is not reset by each new connection.
BRIDGE = "-t 0 TCP-LISTEN:{port},bind={host},reuseaddr,fork,nodelay FILE:{pty},b115200,raw,echo=0,hupcl=0"
_SIZE = re.compile(r"^(\w+): flash (\d+) B \(max (\d+)\), static RAM (\d+) B \(max (\d+)\)$", re.M)


def missing_tools() -> list[str]:
  """What the build and the simulated board need and this machine lacks (empty: all there)."""
  missing = [t for t in ("make", "cc", "avr-gcc", "avr-g++", "avr-size", "socat") if shutil.which(t) is None]
  if not ARDUINO_CORE.is_dir():
    missing.append(f"the Arduino AVR core ({ARDUINO_CORE})")
  if not SIMAVR_HEADER.is_file():
    missing.append(f"libsimavr's headers ({SIMAVR_HEADER})")
  return missing


def _make(build_dir: pathlib.Path, *targets: str, board: str = "uno") -> str:
  cmd = ["make", "-s", "-C", str(FIRMWARE), f"BUILD={build_dir}", f"BOARD={board}", *targets]
  run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
  if run.returncode != 0:
    raise RuntimeError(f"`{' '.join(cmd)}` failed ({run.returncode}):\n{run.stdout}\n{run.stderr}")
  return run.stdout


def build(build_dir: str | os.PathLike, board: str = "uno") -> dict:
  """Builds the sketch for ``board`` (``uno`` or ``mega``) and checks its size (the Makefile's limits).

  Returns:
    ``{"board", "elf", "hex", "flash", "flash_max", "ram", "ram_max"}``: sizes in bytes (flash = .text +
    .data, static RAM = .data + .bss).

  Raises:
    RuntimeError: the build failed or the sketch is over a limit (make's output says which).
  """
  build_dir = pathlib.Path(build_dir).resolve()
  out = _make(build_dir, "all", board=board)
  m = _SIZE.search(out)
  if m is None:
    raise RuntimeError(f"the firmware's Makefile printed no size line:\n{out}")
  return {"board": m[1], "elf": build_dir / board / "sats_crane.elf", "hex": build_dir / board / "sats_crane.hex",
          "flash": int(m[2]), "flash_max": int(m[3]), "ram": int(m[4]), "ram_max": int(m[5])}


def _free_port(host: str) -> int:
  with socket.socket() as s:
    s.bind((host, 0))
    return s.getsockname()[1]


class SimulatedBoard:
  """The Uno sketch on a simulated ATmega328P behind ``socat``, as a context manager.

  Args:
    build_dir: where the Makefile builds (``BUILD=``).
    host: the address the bridge listens on (default: this machine only).
    port: its TCP port (0: a free one).
    elf: a firmware ELF to run instead of building the shipped sketch.

  Attributes:
    address: ``(host, port)`` of the bridge, once entered.
    trace_path: the pin trace (``firmware/sim_board.c`` documents its lines).
    size: ``build``'s result for the sketch (None with ``elf``).
  """

  def __init__(self, build_dir: str | os.PathLike, host: str = "127.0.0.1", port: int = 0,
               elf: str | os.PathLike | None = None):
    self.build_dir = pathlib.Path(build_dir).resolve()
    self.host, self.port, self._elf = host, port, elf
    self.trace_path = self.build_dir / "pins.txt"
    self.log_path = self.build_dir / "sim_board.log"
    self.size = None
    self._sim = self._bridge = self._drain = None
    self.pty = None

  @property
  def address(self) -> tuple[str, int]:
    return self.host, self.port

  def __enter__(self) -> "SimulatedBoard":
    try:
      self.start()
    except BaseException:
      self.close()
      raise
    return self

  def __exit__(self, *exc) -> None:
    self.close()

  def start(self) -> None:
    missing = missing_tools()
    if missing:
      raise RuntimeError("the simulated board needs " + ", ".join(missing) +
                         f" (apt-get install {' '.join(APT_PACKAGES)})")
    if self._elf is None:
      self.size = build(self.build_dir)
      elf = self.size["elf"]
    else:
      elf = pathlib.Path(self._elf)
    _make(self.build_dir, "sim")
    # Its output goes to a file: simavr logs every byte the UART drops, which would fill a pipe.
    with open(self.log_path, "w") as log:
      self._sim = subprocess.Popen([str(self.build_dir / "sim_board"), str(elf), "--trace", str(self.trace_path)],
                                   stdout=log, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 10.0
    while self.pty is None:
      said = re.search(r"^sim_board: pty (\S+)$", self.log_path.read_text(), re.M)
      if said:
        self.pty = said[1]
      elif self._sim.poll() is not None or time.monotonic() > deadline:
        raise RuntimeError(f"sim_board did not start:\n{self.log_path.read_text()}")
      else:
        time.sleep(0.02)
    self.port = self.port or _free_port(self.host)
    # -d -d: socat says when it listens (a probe connection would open the pty and race the first client's).
    self._bridge = subprocess.Popen(["socat", "-d", "-d", *BRIDGE.format(port=self.port, host=self.host,
                                                                         pty=self.pty).split()],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    said = []
    while not any("listening on" in line for line in said):
      line = self._bridge.stderr.readline()
      if not line or time.monotonic() > deadline:
        raise RuntimeError(f"socat did not listen on {self.host}:{self.port}: {''.join(said)}")
      said.append(line)
    self._drain = threading.Thread(target=self._bridge.stderr.read, daemon=True)  # keep its pipe drained
    self._drain.start()

  def close(self) -> None:
    """Stops the bridge and the simulator (idempotent)."""
    for proc in (self._bridge, self._sim):
      if proc is not None and proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
          proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
          proc.kill()
          proc.wait()
    if self._drain is not None:
      self._drain.join(timeout=5)  # socat has exited: its stderr is at its end
    if self._bridge is not None and self._bridge.stderr is not None:
      self._bridge.stderr.close()
    self._drain = None
    self._bridge = self._sim = None

  def reset(self, timeout: float = 5.0) -> None:
    """Resets the MCU (the reset button) and waits until the firmware answers again."""
    self._sim.send_signal(signal.SIGUSR1)
    time.sleep(0.05)
    deadline = time.monotonic() + timeout
    with socket.create_connection(self.address, timeout=timeout) as sock:
      reader = LineReader(sock)
      while True:
        send_paced(sock, b"0 PING\n")
        try:
          if reader.line(0.3) == "0 OK":
            return
        except TimeoutError:
          if time.monotonic() > deadline:
            raise

  @property
  def running(self) -> bool:
    return self._sim is not None and self._sim.poll() is None

  def _trace(self, kind: str, name: str) -> list[tuple[float, float]]:
    out = []
    for line in self.trace_path.read_text().splitlines():
      parts = line.split()
      if len(parts) == 4 and parts[0] == kind and parts[1] == name:
        out.append((float(parts[2]), float(parts[3])))
    return out

  def pulses(self, name: str) -> list[tuple[float, float]]:
    """``(t_us, width_us)`` of every pulse so far on servo pin ``name`` (``x z h r``), in simulated time."""
    return self._trace("P", name)

  def levels(self, name: str) -> list[tuple[float, int]]:
    """``(t_us, level)`` of every change so far on level pin ``name`` (``mag``)."""
    return [(t, int(v)) for t, v in self._trace("L", name)]


def send_paced(sock: socket.socket, data: bytes, chunk: int = 16) -> None:
  """Sends ``data`` no faster than the line rate (BAUD, 8N1), in chunks of ``chunk`` bytes."""
  t = time.monotonic()
  for i in range(0, len(data), chunk):
    part = data[i:i + chunk]
    sock.sendall(part)
    t += len(part) * BYTE_S
    wait = t - time.monotonic()
    if wait > 0:
      time.sleep(wait)


class LineReader:
  """Reply lines from a socket, one at a time, with a timeout."""

  def __init__(self, sock: socket.socket):
    self.sock, self.buf = sock, b""

  def line(self, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    while b"\n" not in self.buf:
      left = deadline - time.monotonic()
      if left <= 0:
        raise TimeoutError(f"no reply line within {timeout} s (got {self.buf[:80]!r} so far)")
      self.sock.settimeout(left)
      try:
        data = self.sock.recv(4096)
      except socket.timeout:
        continue
      if not data:
        raise ConnectionError("the board's bridge closed the connection")
      self.buf += data
    line, self.buf = self.buf.split(b"\n", 1)
    return line.decode("ascii", "replace")


def play(address: tuple[str, int], script: bytes, timeout: float = 15.0) -> list[str]:
  """Runs a timing-free driver script (``fuzz.board_script``) on the board at ``address``.

  Each ``>`` request goes out at the line rate and its reply is read before
  the next; ``@settle`` waits for the final reply (DONE or ERR) of the motion
  the last ACK started, if any.

  Returns:
    Every reply line, in order (what ``controller.run_script`` returns for the same script).
  """
  out, running = [], None
  with socket.create_connection(address, timeout=timeout) as sock:
    reader = LineReader(sock)
    for record in script.split(b"\n")[:-1]:
      if record[:1] == b">":
        send_paced(sock, record[1:] + b"\n")
        reply = reader.line(timeout)
        out.append(reply)
        words = reply.split(" ")
        if len(words) > 1 and words[1] == "ACK":
          running = words[0]
      elif record == b"@settle" and running is not None:
        while True:
          reply = reader.line(timeout)
          out.append(reply)
          words = reply.split(" ")
          if words[0] == running and words[1] in ("DONE", "ERR"):
            break
        running = None
      elif record[:1] == b"@" and record != b"@settle":
        raise ValueError(f"play runs timing-free scripts only (fuzz.board_script), not {record!r}")
  return out
