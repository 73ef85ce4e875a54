"""How fast is the robot link?  The emulator's request rate, and the simulated board's round trip.

  python benchmarks/robot_link.py            # writes benchmarks/results/robot_link.json
  python benchmarks/robot_link.py --quick    # fewer requests; written only with --out

1. The emulator (``sats robot emulate``): ``--requests`` PING/STATUS requests
   pipelined (window 256) over ``--links`` TCP links at once, none lost:
   ``emulator.requests_per_s``.  Target: >= 1,000 requests/s (the console
   polls several robots; one 1-DoF-second action is one request).
2. The firmware on the simulated Uno (``sats_jax.robot.simboard``, real time,
   115200 baud behind ``socat``), when the toolchain is installed:
   ``board.ping_ms`` (p50 and p90 of one PING's round trip through the bridge;
   at the line rate a 7-byte request and its 5-byte reply take 1.0 ms on the
   wire) and ``board.requests_per_s`` for a pipelined run.

Wall-clock rates swing with the host's load: they are measured here, beside
the machine's CPU count, never asserted in a test.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common  # noqa: E402
from sats_jax.robot import client as CL  # noqa: E402
from sats_jax.robot import controller as C  # noqa: E402
from sats_jax.robot import emulator as EM  # noqa: E402
from sats_jax.robot import simboard as SB  # noqa: E402

TARGET_REQUESTS_PER_S = 1000.0
OUT = Path(__file__).resolve().parent / "results" / "robot_link.json"


def emulator_rate(requests: int, links: int) -> dict:
  per_link = requests // links
  config = C.ControllerConfig(time_scale=0.001)
  with EM.Emulator(config=config) as emu:
    start = time.perf_counter()
    results, failures = CL.pipelined_load(*emu.address, per_link, links)
    elapsed = time.perf_counter() - start
  failures = [repr(e) for e in failures]
  answered = sum(len(r) for r in results if r)
  return {"requests": per_link * links, "links": links, "answered": answered, "failures": failures,
          "seconds": elapsed, "requests_per_s": answered / elapsed, "target_requests_per_s": TARGET_REQUESTS_PER_S}


def board_round_trip(pings: int) -> dict:
  missing = SB.missing_tools()
  if missing:
    return {"skipped": "needs " + ", ".join(missing)}
  with tempfile.TemporaryDirectory() as tmp, SB.SimulatedBoard(tmp) as board:
    with socket.create_connection(board.address, timeout=5.0) as sock:
      reader = SB.LineReader(sock)
      times = []
      for i in range(pings):
        t0 = time.perf_counter()
        sock.sendall(b"%d PING\n" % i)
        assert reader.line(5.0) == f"{i} OK"
        times.append((time.perf_counter() - t0) * 1e3)
    with CL.CraneClient(*board.address, timeout=10.0) as crane:
      start = time.perf_counter()
      replies = crane.pipeline(["PING"] * pings, window=8)
      elapsed = time.perf_counter() - start
    times.sort()
    return {"pings": pings, "ping_ms": {"p50": statistics.median(times), "p90": times[int(0.9 * (len(times) - 1))]},
            "wire_ms_per_ping": (7 + 5) * SB.BYTE_S * 1e3, "requests_per_s": len(replies) / elapsed,
            "flash_bytes": board.size["flash"], "static_ram_bytes": board.size["ram"]}


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--requests", type=int, default=10_000, help="emulator requests in all (default 10,000)")
  parser.add_argument("--links", type=int, default=2)
  parser.add_argument("--pings", type=int, default=200, help="round trips to the simulated board")
  parser.add_argument("--quick", action="store_true", help="1,000 requests, 20 pings; written only with --out")
  parser.add_argument("--out", default=None, help=f"results JSON (default {OUT.relative_to(OUT.parents[2])})")
  args = parser.parse_args(argv)
  if args.requests < args.links or args.links < 1 or args.pings < 1:
    parser.error("--requests must be >= --links >= 1 and --pings >= 1")
  requests, pings = (1000, 20) if args.quick else (args.requests, args.pings)
  record = {**common.header(), "quick": args.quick, "cpu_count": os.cpu_count(),
            "emulator": emulator_rate(requests, args.links), "board": board_round_trip(pings)}
  emu = record["emulator"]
  print(f"emulator: {emu['answered']} of {emu['requests']} answered, {emu['requests_per_s']:,.0f} requests/s "
        f"(target >= {TARGET_REQUESTS_PER_S:,.0f})")
  if "ping_ms" in record["board"]:
    b = record["board"]
    print(f"simulated board: PING round trip p50 {b['ping_ms']['p50']:.2f} ms (wire {b['wire_ms_per_ping']:.2f} ms), "
          f"{b['requests_per_s']:,.0f} requests/s pipelined")
  if args.out or not args.quick:
    common.write_results(args.out or str(OUT), record)
  return 0 if not emu["failures"] and emu["answered"] == emu["requests"] else 1


if __name__ == "__main__":
  sys.exit(main())
