"""The console end to end: headless Chromium against a console on a tiny model and two simulated cranes.

The console is started by the test on a free loopback port (``--port 0``'s
library form) with a tiny, untrained network (16x16 frames, c = 3, L = 4, as
``test_assist_model.py``), so its suggestions are arbitrary: the checks are
about the operator's loop, not the model.  Such a network's fork
probabilities are about 1/8, so P(first m right) is about 0.1 for one step
and 0.02 for two: the console runs at confidence ``THETA`` = 0.05, where a
row's accept length n* is 1 and a two-step row runs 2 to its drop, so that
"n* steps" and "to the drop" differ.  The browser is Debian's ``chromium`` driven by Playwright's Python
package (``.ci/run`` installs both); without them the test is skipped and
says why, except under ``CI=true``, where a browser test that cannot run is a
failure.  The page's screenshot is saved under the test's ``tmp_path``.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sats_jax.console import screenshot as SH

try:
  from playwright import sync_api
except ImportError:
  sync_api = None
CHROMIUM = SH.find_chromium()
THETA = 0.05   # the confidence of n* (see the module docstring)
MISSING = ("the console e2e test needs `pip install playwright`" if sync_api is None
           else "the console e2e test needs Chromium: apt-get install chromium (or set SATS_CHROMIUM)"
           if CHROMIUM is None else None)


@pytest.fixture(scope="module", autouse=True)
def browser_available():
  """Skips without Playwright or Chromium; under ``CI=true`` that is a failure (CI must run this test)."""
  if MISSING is None:
    return
  if os.environ.get("CI") == "true":
    pytest.fail(f"{MISSING}; CI=true, where the browser test must run, not be skipped", pytrace=False)
  pytest.skip(MISSING)


@pytest.fixture(scope="module")
def predictor():
  """A tiny untrained network as a ``ModelPredictor``: shapes by ``eval_shape``, weights drawn by NumPy.

  (Flax's jitted init of even this network compiles for 15-20 s on a busy 2-core CPU; the forward
  pass the console runs compiles in a few.  Restoring from a checkpoint is ``test_assist_model.py``'s.)
  """
  from sats_jax.assist.predictor import ModelPredictor  # pylint: disable=g-import-not-at-top
  from sats_jax.model import configs as C  # pylint: disable=g-import-not-at-top
  from sats_jax.model import network  # pylint: disable=g-import-not-at-top
  tiny = C.get_config("small", image_size=16, c=3, L=4, conv_features=8, mlp_features=32, visual_features=16,
                      lstm_layers=2, lstm_features=32, batch_size=8)
  shapes = jax.eval_shape(lambda key: network.init_params(tiny.model, key), jax.random.key(0))
  rng = np.random.default_rng(0)
  params = jax.tree.map(lambda s: jnp.asarray(rng.normal(0.0, 0.1, s.shape).astype(s.dtype)), shapes)
  return ModelPredictor(params, tiny.model)


@pytest.fixture
def console(predictor):
  from sats_jax.console.launch import build_session  # pylint: disable=g-import-not-at-top
  from sats_jax.console.server import ConsoleServer  # pylint: disable=g-import-not-at-top
  session = build_session(2, predictor=predictor, pace_s=0.5, log=lambda text: None, confidence=THETA)
  server = ConsoleServer(session, port=0).start()
  yield server, session
  server.stop()
  assert session.closed


def _rows(page) -> list[dict]:
  """The selected robot's suggestion rows, as the page last received them."""
  return page.evaluate("() => window.consoleState().robots[0].suggestions.rows")


def _longest(rows) -> int:
  """The position of the row with the most actions (it must have two: room for an interrupt)."""
  position = max(range(len(rows)), key=lambda n: rows[n]["steps"])
  assert rows[position]["steps"] >= 2, rows
  return position


def _short_hand_over(rows) -> int:
  """The position of a row whose n* is at least 1 but short of its drop (a plain accept stops early)."""
  positions = [n for n, row in enumerate(rows) if 1 <= row["accept_steps"] < row["steps"]]
  assert positions, [(row["accept_steps"], row["steps"], row["step_probs"]) for row in rows]
  return positions[0]


def _text(page, selector):
  return page.inner_text(selector).strip()


def _back_in_manual(page, autonomous: int) -> None:
  """Waits until robot 1 is back in manual control after ``autonomous`` autonomous commands in all; then, if a
  drop ended its task (the next one shows no list before c steps), drives it by hand until a list is shown."""
  SH.wait_for_state(page, f"state.robots[0].control === 'manual' && state.tally.autonomous === {autonomous}",
                    timeout_ms=30_000)
  for _ in range(4):
    if page.evaluate("() => window.consoleState().robots[0].steps") >= 3:
      break
    SH.press(page, "ArrowUp")
  SH.wait_for_state(page, "state.robots[0].suggestions !== null && state.robots[0].suggestions.rows.length > 0")


def _fresh_list(page, after: int, autonomous: int) -> None:
  """Waits until robot 1 is back in manual control with ``autonomous`` autonomous commands and a list newer than
  ``after``."""
  SH.wait_for_state(page, f"state.robots[0].control === 'manual' && state.tally.autonomous === {autonomous} && "
                          f"state.robots[0].suggestions !== null && state.robots[0].suggestions.list > {after} && "
                          "state.robots[0].suggestions.rows.length > 0", timeout_ms=30_000)


def test_operator_drives_accepts_watches_and_interrupts_in_chromium(console, tmp_path):
  server, session = console
  assert server.address[0] == "127.0.0.1"
  errors = []
  with sync_api.sync_playwright() as p:
    browser = SH.launch_browser(p, CHROMIUM)
    page = browser.new_page(viewport=SH.VIEWPORT)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url)

    # The page loads: two robots, robot 1 selected, robot 2 waiting and marked as needing attention, once.
    SH.wait_for_state(page, "state.version >= 0")
    page.wait_for_selector("#camera[src^='data:image/png']")
    assert page.locator(".robot").count() == 2
    assert "attention" in page.get_attribute(".robot[data-robot='1']", "class")
    assert _text(page, ".robot[data-robot='1']").lower().count("needs attention") == 1
    assert _text(page, "#mode") == "manual"

    # A key press moves the robot: its frame changes.
    frame = page.get_attribute("#camera", "src")
    SH.press(page, "ArrowRight")
    page.wait_for_function(f"document.getElementById('camera').getAttribute('src') !== {frame!r}")
    assert page.get_attribute("#camera", "data-step") == "1" and _text(page, "#tally-manual") == "1"
    for key in ("g", "ArrowUp", "ArrowUp"):
      SH.press(page, key)

    # Suggestions appear, best first, each a strip of predicted frames with its hand-over and probabilities.
    page.wait_for_selector(".suggestion img[src^='data:image/png']")
    rows = _rows(page)
    probs = [row["prob"] for row in rows]
    assert probs == sorted(probs, reverse=True) and page.locator(".suggestion").count() == len(rows)
    # Each row: its rank, n* and P(first n* right) as text and as a bar, the whole p in small type, the step
    # numbers over the frames, the letters and the confidence cells (P(first m right) per step) under them.
    drawn = page.evaluate("""() => [...document.querySelectorAll('.suggestion')].map((li) => ({
        key: li.querySelector('.key').textContent, headline: li.querySelector('.headline').textContent,
        prob: li.querySelector('.prob').textContent, bar: li.querySelector('.pbar div').style.width,
        steps: [...li.querySelectorAll('.steps span')].map((s) => s.textContent).join(' '),
        letters: [...li.querySelectorAll('.letters span')].map((s) => s.textContent).join(''),
        conf: [...li.querySelectorAll('.conf span')].map((s) => s.textContent).join(' ').trim(),
        stop: [...li.querySelectorAll('.conf span')].findIndex((s) => s.classList.contains('stop'))}))""")
    for n, (row, shown) in enumerate(zip(rows, drawn)):
      word = "step" if row["accept_steps"] == 1 else "steps"
      assert shown["key"] == f"#{n + 1}"
      assert shown["headline"] == (f"{row['accept_steps']} {word} · P {row['accept_prob']:.2f}"
                                   if row["accept_steps"] else f"0 steps · P < {THETA:g}")
      assert float(shown["bar"].rstrip("%")) == pytest.approx(max(2, 100 * min(1, row["accept_prob"] or 0)), abs=1e-3)
      assert shown["prob"] == f"p {row['prob']:.2f} whole row"
      assert shown["steps"] == " ".join(str(j + 1) for j in range(len(row["columns"])))
      assert shown["letters"] == "".join(c["letter"] for c in row["columns"])
      assert shown["letters"].startswith(row["letters"][:len(row["columns"])])
      assert shown["conf"] == " ".join(f"{p:.2f}" for p in row["step_probs"][:len(row["columns"])])
      assert shown["stop"] == row["accept_steps"] - 1                       # the bar after step n*
      assert row["step_probs"] == sorted(row["step_probs"], reverse=True)

    # A number key runs the row's first n* steps, stops, and fresh suggestions follow.
    position = _short_hand_over(rows)
    row, list_id = rows[position], page.evaluate("() => window.consoleState().robots[0].suggestions.list")
    page.keyboard.press(f"Digit{position + 1}")
    _fresh_list(page, list_id, row["accept_steps"])
    page.wait_for_timeout(700)                                              # more than a pace: nothing more runs
    assert int(_text(page, "#tally-autonomous")) == row["accept_steps"] == session.assistant.counts()[1].sum()
    ran = [e for e in session.assistant.events if e.source == "autonomous"]
    assert "".join("GFBLRDPN"[e.action] for e in ran) == row["letters"][:row["accept_steps"]]
    assert _text(page, "#mode") in ("needs attention", "manual")
    assert any(f"accept #{row['row'] + 1} for {row['accept_steps']} step" in line
               for line in page.evaluate("() => window.consoleState().log"))

    # Shift+number runs the row to its drop: all its executable actions.
    rows = _rows(page)
    position = _longest(rows)
    done, list_id = int(_text(page, "#tally-autonomous")), page.evaluate(
        "() => window.consoleState().robots[0].suggestions.list")
    page.keyboard.press(f"Shift+Digit{position + 1}")
    _back_in_manual(page, done + rows[position]["steps"])
    assert session.assistant.counts()[1].sum() == done + rows[position]["steps"]
    assert page.evaluate("() => window.consoleState().robots[0].suggestions.list") > list_id

    # The row's "to drop" button does the same; while it runs, the accepted list stays with the row framed.
    rows = _rows(page)
    position = _longest(rows)
    done = int(_text(page, "#tally-autonomous"))
    page.click(f".suggestion >> nth={position} >> .to-drop")
    page.wait_for_selector(f".suggestion.executing[data-row='{rows[position]['row']}']")
    assert page.locator(".suggestion.executing").count() == 1
    _back_in_manual(page, done + rows[position]["steps"])

    # A click on a row runs its n* steps, as its number key does.
    rows = _rows(page)
    position = _short_hand_over(rows)
    done, list_id = int(_text(page, "#tally-autonomous")), page.evaluate(
        "() => window.consoleState().robots[0].suggestions.list")
    page.click(f".suggestion >> nth={position} >> img")
    _fresh_list(page, list_id, done + rows[position]["accept_steps"])

    # Shift+number, then Escape: the run to the drop is interrupted between two actions.
    rows = _rows(page)
    position = _longest(rows)
    done = int(_text(page, "#tally-autonomous"))
    page.keyboard.press(f"Shift+Digit{position + 1}")
    page.wait_for_function("document.getElementById('mode').textContent === 'autonomous'")
    page.keyboard.press("Escape")
    SH.wait_for_state(page, "state.robots[0].control === 'manual' && state.tally.interrupts === 1")
    assert _text(page, "#mode") == "manual" and _text(page, "#tally-interrupts") == "1"
    ran = int(_text(page, "#tally-autonomous")) - done
    assert 0 <= ran < rows[position]["steps"]

    # Control is back: a manual command goes through.
    manual = int(session.assistant.counts()[0].sum())
    SH.press(page, "ArrowDown")
    assert session.assistant.counts()[0].sum() == manual + 1

    # A row whose first step already falls short of the confidence has no n*: its key says so and runs nothing;
    # Shift still runs it to its drop.
    session.assistant.confidence = 0.999
    SH.press(page, "ArrowDown")
    SH.wait_for_state(page, "state.robots[0].suggestions !== null && state.robots[0].suggestions.rows.length > 0 "
                            "&& state.robots[0].suggestions.rows.every((row) => row.accept_steps === 0)")
    assert page.locator(".suggestion.no-accept").count() == len(_rows(page))
    assert _text(page, ".suggestion >> nth=0 >> .headline") == "0 steps · P < 0.999"
    done = int(_text(page, "#tally-autonomous"))
    page.keyboard.press("Digit1")
    page.wait_for_selector("#error:not([hidden])")
    assert "no step reaches P 0.999" in _text(page, "#error") and "Shift+1" in _text(page, "#error")
    page.wait_for_timeout(700)
    assert int(_text(page, "#tally-autonomous")) == done and _text(page, "#mode") != "autonomous"
    page.screenshot(path=str(tmp_path / "console.png"))
    steps = _rows(page)[0]["steps"]
    page.keyboard.press("Shift+Digit1")
    _back_in_manual(page, done + steps)
    browser.close()
  assert (tmp_path / "console.png").stat().st_size > 10_000
  assert not errors
