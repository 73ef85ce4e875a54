"""The README's screenshot of the console, taken in headless Chromium (and the browser helpers the e2e test uses).

``python -m sats_jax.console.screenshot --out docs/console.png`` starts a
console with three simulated robots on the demo's model (``--checkpoint`` for
another one), drives it from the page as an operator would (robot 2: a grip
and a few moves, then left, so it needs attention; robot 1: a grip and a few
moves, then the row with the longest accept length n* accepted with its
number key (runs n* steps; with Shift, to its drop, where no n* reaches 2):
the page shows it running, its row framed in the list; robot 3: untouched),
and saves the page.

The browser is the system's Chromium (Debian's ``chromium`` package) driven
by Playwright's Python package; Playwright's own browser downloads are not
used, so nothing is fetched.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

from sats_jax import fileio

CHROMIUM_PATHS = ("/usr/bin/chromium", "/usr/bin/chromium-browser")
VIEWPORT = {"width": 1600, "height": 900}
# Headless flags: no sandbox (CI runs as root), no GPU, and nothing fetched in the background.
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


def find_chromium() -> str | None:
  """The system Chromium's path (``$SATS_CHROMIUM`` first), or None."""
  for candidate in (os.environ.get("SATS_CHROMIUM"), *CHROMIUM_PATHS, shutil.which("chromium")):
    if candidate and Path(candidate).is_file() and os.access(candidate, os.X_OK):
      return candidate
  return None


def launch_browser(playwright, executable: str):
  """Headless Chromium at ``executable`` (``CHROMIUM_ARGS``; Playwright gives it a new empty profile)."""
  return playwright.chromium.launch(executable_path=executable, headless=True, args=CHROMIUM_ARGS)


def wait_for_state(page, expression: str, timeout_ms: float = 30_000) -> None:
  """Waits until ``expression`` (JavaScript over ``state``, the last state message) is true."""
  page.wait_for_function(f"() => {{ const state = window.consoleState && window.consoleState(); "
                         f"return !!state && ({expression}); }}", timeout=timeout_ms)


def press(page, key: str, robot: int = 0) -> None:
  """Presses ``key`` and waits until the server has the robot's next step."""
  step = page.evaluate(f"() => window.consoleState().robots[{robot}].steps")
  page.keyboard.press(key)
  wait_for_state(page, f"state.robots[{robot}].steps !== {step}")


def take(out, checkpoint=None, robots: int = 3) -> Path:
  """Starts a console, drives it from the page and writes the screenshot to ``out``."""
  from playwright.sync_api import sync_playwright  # pylint: disable=g-import-not-at-top
  from sats_jax.console.launch import build_session  # pylint: disable=g-import-not-at-top
  from sats_jax.console.server import ConsoleServer  # pylint: disable=g-import-not-at-top
  executable = find_chromium()
  if executable is None:
    raise FileNotFoundError("no Chromium found: apt-get install chromium (or set SATS_CHROMIUM)")
  session = build_session(robots, checkpoint, pace_s=3.0, log=lambda text: print(text, file=sys.stderr))
  out = Path(out)
  with ConsoleServer(session, port=0) as server, sync_playwright() as p:
    browser = launch_browser(p, executable)
    page = browser.new_page(viewport=VIEWPORT)
    page.goto(server.url)
    wait_for_state(page, "state.version >= 0")
    page.click(".robot[data-robot='1']")
    wait_for_state(page, "state.selected === 1")
    for key in ("g", "ArrowLeft", "ArrowLeft"):
      press(page, key, robot=1)
    page.click(".robot[data-robot='0']")
    wait_for_state(page, "state.selected === 0")
    for key in ("g", "ArrowRight", "ArrowRight", "ArrowRight", "ArrowUp"):
      press(page, key, robot=0)
    wait_for_state(page, "state.robots[0].suggestions !== null && state.robots[0].suggestions.rows.length > 0")
    rows = page.evaluate("() => window.consoleState().robots[0].suggestions.rows")
    # the longest hand-over (two steps at least, so that it is seen running), else the longest run to a drop
    plain = [n for n in range(len(rows)) if rows[n]["accept_steps"] >= 2]
    if plain:
      page.keyboard.press(f"Digit{max(plain, key=lambda n: rows[n]['accept_steps']) + 1}")
    else:
      page.keyboard.press(f"Shift+Digit{max(range(len(rows)), key=lambda n: rows[n]['steps']) + 1}")
    wait_for_state(page, "state.robots[0].progress !== null && state.robots[0].progress.done >= 1")
    page.wait_for_selector(".suggestion.executing img[src^='data:image/png']")
    out.parent.mkdir(parents=True, exist_ok=True)
    fileio.write_bytes(out, page.screenshot())       # atomic: a half-written PNG is never left at ``out``
    browser.close()
  return out


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", default="docs/console.png")
  parser.add_argument("--checkpoint", default=None, help="a `sats train` workdir (default: the demo's model)")
  parser.add_argument("--robots", type=int, default=3)
  args = parser.parse_args(argv)
  print(f"wrote {take(args.out, args.checkpoint, args.robots)}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
