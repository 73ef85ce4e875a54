"""How long does a new user wait for ``sats demo``?  Its wall time as a user runs it, on this machine.

  python benchmarks/demo_time.py [--out FILE] [--checkpoint DIR] [--tasks 3]
  python benchmarks/demo_time.py --quick              # 1 task, not written unless --out

Runs ``sats demo`` (the package's entry point, ``python -m sats_jax.cli demo``)
in a fresh process into a temporary folder, the way the README's first
command does after the install: interpreter start, imports, compiles, the
mission and its video, with an empty compilation cache (a first run).  ``--checkpoint`` times the demo on another model (say
one of the 64x64 ``operator`` architecture: the time depends on the shapes,
not the weights).  Target: <= 5 minutes for 3 tasks on 2 cores.

Writes ``benchmarks/results/demo_time.json``: ``wall_s``, the demo's own
``mission.json`` time (``demo_wall_s``, from its start to its last file), the
model's ``image_size``, ``tasks``, ``cpu_count``, the command, commit, device
and date.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common  # noqa: E402

TARGET_S = 300.0


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", default=None, help="results JSON (default benchmarks/results/demo_time.json)")
  parser.add_argument("--checkpoint", default=None, help="a bundle or `sats train` workdir (default: the shipped one)")
  parser.add_argument("--tasks", type=int, default=3)
  parser.add_argument("--quick", action="store_true", help="1 task; written only with --out")
  args = parser.parse_args(argv)
  tasks = 1 if args.quick else args.tasks

  with tempfile.TemporaryDirectory() as tmp:
    out = Path(tmp) / "demo"
    command = [sys.executable, "-m", "sats_jax.cli", "demo", "--out", str(out), "--tasks", str(tasks)]
    if args.checkpoint:
      command += ["--checkpoint", args.checkpoint]
    # An empty compilation cache: a new user's first run compiles everything (sats_jax.xla_cache).
    env = {**os.environ, "SATS_XLA_CACHE": str(Path(tmp) / "xla"), "PYTHONPATH": os.pathsep.join(filter(None, [str(Path(__file__).resolve().parent.parent),
                                                                      os.environ.get("PYTHONPATH")]))}
    start = time.perf_counter()
    done = subprocess.run(command, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
      print(done.stdout[-2000:] + done.stderr[-4000:], file=sys.stderr)
      print(f"sats demo failed (exit {done.returncode}); nothing written", file=sys.stderr)
      return 1
    mission = json.loads((out / "mission.json").read_text())

  model = mission.get("model") or {}
  image_size = ((model.get("config") or {}).get("model") or {}).get("image_size")
  record = {
      **common.header(),
      "demo_command": "sats demo --tasks %d" % tasks + (f" --checkpoint {args.checkpoint}" if args.checkpoint else ""),
      "model": model.get("id") or model.get("source"), "image_size": image_size, "tasks": tasks,
      "cpu_count": os.cpu_count(), "wall_s": wall, "demo_wall_s": mission.get("wall_s"),
      "car": mission.get("car"), "target_s": TARGET_S, "meets_target": wall <= TARGET_S,
      "note": "wall_s: the whole command in a fresh process with an empty compilation cache (interpreter "
              "start, imports, compiles, mission, video); demo_wall_s: the demo's own clock, from its start "
              "to its last file",
  }
  print(f"sats demo, {tasks} task(s), {image_size} images, {os.cpu_count()} CPUs: {wall:.1f} s "
        f"(the demo's own clock {record['demo_wall_s']:.1f} s); target {TARGET_S:.0f} s")
  if args.out or not args.quick:
    common.write_results(args.out or "benchmarks/results/demo_time.json", record)
  return 0


if __name__ == "__main__":
  sys.exit(main())
