"""Seeded generators of request lines for fuzzing a crane controller (emulator or board).

``malformed_lines`` builds lines that are wrong *by construction*, each with
the reply it must get (the echoed sequence number and the error code), so a
fuzz run checks every answer exactly without an oracle.  ``random_script``
mixes them with valid requests, retries, clock steps and stuck servos, in the
record format that ``controller.run_script`` and ``firmware/host_driver.cpp``
both read, for the firmware-vs-emulator comparison.
"""

from __future__ import annotations

import random
import string

from sats_jax.robot import protocol as P

_WORD = string.ascii_letters + string.digits + "_"
_PRINTABLE = bytes(range(0x20, 0x7F))
_CONTROL = bytes(b for b in list(range(0x20)) + [0x7F] if b not in (0x0A, 0x0D))
_BAD_SEQS = ("012", "00", "1234567890", "-5", "+3", "1a", "a1", "1.0", "0x1f", "9999999999")
_BAD_INTS = ("1.5", "abc", "1e3", "--1", "1234567", "-", "+5", "0x10", "1_000")


def _case(rng: random.Random, word: str) -> str:
  return "".join(c.lower() if rng.random() < 0.3 else c for c in word)


def _join(rng: random.Random, tokens) -> bytes:
  gaps = [" " * rng.choice((1, 1, 1, 2, 3)) for _ in tokens]
  lead = " " * rng.choice((0, 0, 0, 1, 2))
  line = lead + "".join(t + g for t, g in zip(tokens, gaps)).rstrip(" ")
  return line.encode("ascii")


def malformed_lines(rng: random.Random, n: int, dof: int = 3) -> list[tuple[bytes, str | None, str]]:
  """``n`` malformed request lines with the reply each must get.

  Args:
    rng: the seeded generator.
    n: how many lines.
    dof: the controller's DoF (P/N are only wrong on 3-DoF).

  Returns:
    ``(line, seq, code)`` triples: the line without its newline (never
    containing one), the sequence number text the reply must start with (``-``
    for none; None where not checked) and the ERR code it must carry.
  """
  actions = list(P.ACTION_COMMANDS if dof == 4 else "GFBLRD")
  out = []
  for _ in range(n):
    seq = str(rng.randrange(0, P.MAX_SEQ + 1) if rng.random() < 0.5 else rng.randrange(1000))
    kind = rng.randrange(15)
    if kind == 0:    # random bytes with at least one non-ASCII byte
      raw = bytearray(rng.randbytes(rng.randint(1, P.MAX_LINE)).replace(b"\n", b"?"))
      raw[rng.randrange(len(raw))] = rng.randint(0x80, 0xFF)
      out.append((bytes(raw), None, "BADCHAR"))
    elif kind == 1:  # too long
      head = f"{seq} PING "
      length = rng.choice((P.MAX_LINE + 1, P.MAX_LINE + 2, rng.randint(P.MAX_LINE + 1, 3000)))
      raw = head.encode() + bytes(rng.choice(_PRINTABLE) for _ in range(length - len(head)))
      out.append((raw + (b"\r" if rng.random() < 0.2 else b""), seq, "TOOLONG"))
    elif kind == 2:  # bad sequence number
      out.append((_join(rng, [rng.choice(_BAD_SEQS), _case(rng, rng.choice(list(P.COMMANDS)))]), "-", "SYNTAX"))
    elif kind == 3:  # only a sequence number, or nothing
      if rng.random() < 0.5:
        out.append((_join(rng, [seq]), seq, "SYNTAX"))
      else:
        out.append((b" " * rng.randint(0, 5), "-", "SYNTAX"))
    elif kind == 4:  # unknown command
      while True:
        word = "".join(rng.choice(_WORD) for _ in range(rng.randint(1, 8)))
        if word.upper() not in P.COMMANDS:
          break
      out.append((_join(rng, [seq, word]), seq, "UNKNOWN"))
    elif kind == 5:  # wrong number of arguments
      command = rng.choice(list(P.COMMANDS))
      lo, hi = P.COMMANDS[command]
      count = rng.choice([c for c in (lo - 1, hi + 1, hi + 2, 7, 9) if c >= 0 and c != lo and not lo <= c <= hi])
      args = [str(rng.randint(0, 9)) for _ in range(count)]
      out.append((_join(rng, [seq, _case(rng, command), *args]), seq, "ARGS"))
    elif kind == 6:  # an action with a malformed tau
      out.append((_join(rng, [seq, rng.choice(actions), rng.choice(_BAD_INTS)]), seq, "ARGS"))
    elif kind == 7:  # an action with tau out of range
      tau = rng.choice((P.TAU_MS_MIN - 1, P.TAU_MS_MAX + 1, 0, -5, 999_999, -999_999))
      out.append((_join(rng, [seq, _case(rng, rng.choice(list(P.ACTION_COMMANDS))), str(tau)]), seq, "RANGE"))
    elif kind == 8:  # SERVO: bad axis, bad value, out of range
      axis = rng.choice(P.AXES if dof == 4 else P.AXES[:3])
      lo, hi = P.AXIS_LIMITS[axis]
      case = rng.randrange(3)
      if case == 0:
        line = [seq, "SERVO", rng.choice(("q", "xx", "1", "-", "X1")), "10"]
      elif case == 1:
        line = [seq, "SERVO", _case(rng, axis.upper()), rng.choice(_BAD_INTS)]
      else:
        line = [seq, "SERVO", axis, str(rng.choice((lo - 1, hi + 1, 999_999)))]
      out.append((_join(rng, line), seq, "RANGE" if case == 2 else "ARGS"))
    elif kind == 9:  # MAG
      if rng.random() < 0.5:
        out.append((_join(rng, [seq, "MAG", rng.choice(("2", "-1", "10"))]), seq, "RANGE"))
      else:
        out.append((_join(rng, [seq, "mag", rng.choice(("on", "1.0", "x"))]), seq, "ARGS"))
    elif kind == 10:  # HELLO
      case = rng.randrange(3)
      if case == 0:
        out.append((_join(rng, [seq, "HELLO", rng.choice(("0", "2", "-1", "999"))]), seq, "VERSION"))
      elif case == 1:
        out.append((_join(rng, [seq, "HELLO", rng.choice(_BAD_INTS)]), seq, "ARGS"))
      else:
        token = "".join(rng.choice(_WORD) for _ in range(P.MAX_AUTH_TOKEN + 1))
        out.append((_join(rng, [seq, "HELLO", "1", token]), seq, "ARGS"))
    elif kind == 11 and dof == 3:  # turns on a 3-DoF crane
      out.append((_join(rng, [seq, _case(rng, rng.choice("PN"))]), seq, "UNSUPPORTED"))
    elif kind == 12:  # FRAME on a controller without a camera, or a bad format
      if rng.random() < 0.5:
        out.append((_join(rng, [seq, "FRAME"]), seq, "NOFRAME"))
      else:
        out.append((_join(rng, [seq, "FRAME", rng.choice(("JPG", "png8", "1"))]), seq, "ARGS"))
    else:            # a control byte inside an otherwise valid line
      raw = bytearray(_join(rng, [seq, rng.choice(("STATUS", "PING", "HOME", "R 500"))]))
      at = raw.index(b" ", raw.index(seq.encode())) + 1
      raw.insert(rng.randint(at, len(raw) - 1), rng.choice(_CONTROL))
      out.append((bytes(raw), seq, "BADCHAR"))
  return out


def random_script(rng: random.Random, n: int, dof: int = 3, token: str | None = None) -> bytes:
  """A random driver script: valid and malformed requests, retries, time, stuck servos.

  Args:
    rng: the seeded generator.
    n: how many records.
    dof: the controller's DoF.
    token: the controller's token (HELLOs use it, or a wrong one).

  Returns:
    The script (records as ``controller.run_script`` documents).
  """
  records, recent, seq = [], [], rng.randrange(1000)
  for _ in range(n):
    roll = rng.random()
    if roll < 0.22:
      records.append(b"@settle" if rng.random() < 0.4 else b"@%d" % rng.choice((1, 5, 50, 300, 600, 1200)))
      continue
    if roll < 0.24:
      records.append(b"@stuck " + "".join(a for a in P.AXES if rng.random() < 0.2).encode())
      continue
    if roll < 0.40:
      line = malformed_lines(rng, 1, dof)[0][0]
      records.append(b">" + line)
      continue
    seq += 1
    cmd = rng.choice(["R", "L", "F", "B", "G", "D", "P", "N", "SERVO", "MAG", "HOME", "STATUS", "STATUS", "STOP",
                      "PING", "HELLO", "FRAME", "retry"])
    if cmd == "retry" and recent:
      line = rng.choice(recent)
      if rng.random() < 0.3:     # the same seq with another request
        line = line.split(" ")[0] + rng.choice((" R", " MAG 1", " HOME", " L 500"))
    elif cmd in P.ACTION_COMMANDS:
      line = f"{seq} {cmd}" + (f" {rng.choice((100, 250, 1000, 1500, 10000, 50))}" if rng.random() < 0.5 else "")
    elif cmd == "SERVO":
      axis = rng.choice(P.AXES)
      lo, hi = P.AXIS_LIMITS[axis]
      line = f"{seq} SERVO {axis} {rng.randint(lo - 10, hi + 10)}"
    elif cmd == "MAG":
      line = f"{seq} MAG {rng.choice((0, 1, 1, 2))}"
    elif cmd == "HELLO":
      given = token if token and rng.random() < 0.7 else rng.choice(("wrong", ""))
      line = f"{seq} HELLO 1 {given}".rstrip()
    else:
      line = f"{seq} {'STATUS' if cmd == 'retry' else cmd}"
    recent = (recent + [line])[-20:]
    records.append(b">" + line.encode())
  return b"".join(r + b"\n" for r in records)


def board_script(rng: random.Random, n: int, dof: int = 3) -> bytes:
  """A driver script whose replies do not depend on timing: for a board that runs on the wall clock.

  ``random_script`` steps a counted clock (``@50``) and asks STATUS in the
  middle of motions, which a board answers by the millisecond it reads the
  line.  Here every motion is followed by ``@settle`` (wait for its DONE or
  ERR), so what a board answers is fixed by the requests alone: the same
  malformed lines, valid requests (actions with short taus, SERVO, MAG, HOME,
  STATUS, STOP, PING, HELLO, FRAME) and retries of finished requests (the
  replay, or ERR SEQ for another request under a used seq).  A SERVO move may
  last longer than the watchdog, whose trip is then part of the script (the
  clock starts at the line's end on both sides).  No ``@N`` and no stuck
  servos.

  Args:
    rng: the seeded generator.
    n: how many request records (each ``@settle`` comes on top).
    dof: the controller's DoF.

  Returns:
    The script (records as ``controller.run_script`` documents).
  """
  records, done, seq = [], [], rng.randrange(1000)
  actions = list(P.ACTION_COMMANDS if dof == 4 else "GFBLRD")
  for _ in range(n):
    roll = rng.random()
    if roll < 0.3:
      records.append(b">" + malformed_lines(rng, 1, dof)[0][0])
      continue
    if roll < 0.4 and done:
      line = rng.choice(done)
      if rng.random() < 0.4:
        line = line.split(" ")[0] + rng.choice((" R", " MAG 1", " HOME", " L 500"))
      records += [b">" + line.encode(), b"@settle"]  # a seq no longer remembered starts a motion
      continue
    seq += 1
    cmd = rng.choice(actions + ["SERVO", "SERVO", "MAG", "HOME", "STATUS", "STOP", "PING", "HELLO", "FRAME"])
    motion = cmd in P.ACTION_COMMANDS or cmd in ("SERVO", "HOME")
    if cmd in P.ACTION_COMMANDS:
      line = f"{seq} {cmd}" + (f" {rng.choice((100, 150, 200, 300))}" if rng.random() < 0.8 else "")
    elif cmd == "SERVO":
      axis = rng.choice(P.AXES if dof == 4 else P.AXES[:3])
      lo, hi = P.AXIS_LIMITS[axis]
      line = f"{seq} SERVO {axis} {rng.randint(lo, hi)}"
    elif cmd == "MAG":
      line = f"{seq} MAG {rng.choice((0, 1))}"
    elif cmd == "HELLO":
      line = f"{seq} HELLO 1"
    else:
      line = f"{seq} {cmd}"
    records.append(b">" + line.encode())
    if motion:
      records.append(b"@settle")
    done.append(line)
    done = done[-10:]
  return b"".join(r + b"\n" for r in records)
