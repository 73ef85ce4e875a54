"""The console's web server: one page, one WebSocket, one worker thread (aiohttp).

Routes: ``/`` the page (``static/index.html``), ``/static/*`` its script and
style, ``/ws`` the WebSocket, ``/state`` the current state as JSON (for
scripts and debugging).  Nothing is fetched from outside the machine.

Concurrency.  Everything that touches the ``Session`` (and so the assistant,
the model and the robots, none of them thread safe) runs on ONE worker thread
(``ThreadPoolExecutor(max_workers=1)``): messages from any number of browsers
and the autonomous steps queue up there and run one at a time, in arrival
order, while the event loop stays free to read the next message (so an
interrupt is read even while a step or a prediction runs, and runs right
after it).  After every change the new state goes to every connected
browser; then the stale suggestion lists are recomputed and sent again (the
page shows the move first, the suggestions a moment later).

Stopping (Ctrl-C / SIGTERM for ``serve_forever``, ``stop()`` for a server
started in a thread): the autonomous ticker stops first, then the browsers are
told and disconnected, then ``Session.close`` halts every autonomous
execution and closes the robots, after the action in progress (if any) ends.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import functools
import json
import signal
import threading
from pathlib import Path
from typing import Callable

from aiohttp import WSCloseCode, WSMsgType, web

STATIC = Path(__file__).with_name("static")
SEND_TIMEOUT_S = 5.0   # a browser that takes longer to take a state message is dropped


class ConsoleServer:
  """Serves one ``Session`` over HTTP and WebSocket (see the module docstring)."""

  def __init__(self, session, host: str = "127.0.0.1", port: int = 8000, *, tick_s: float = 0.05,
               announce: Callable[[str], None] | None = None):
    """Prepares the server (nothing is bound until ``start`` or ``serve_forever``).

    Args:
      session: the ``session.Session``; the server starts it and closes it.
      host: address to bind (default loopback only).
      port: TCP port (0: any free one; ``address`` tells which).
      tick_s: how often the autonomous ticker looks for due actions.
      announce: called with one-line messages (the URL, the shutdown).
    """
    self.session = session
    self.host, self.port, self.tick_s = host, int(port), float(tick_s)
    self.announce = announce or (lambda text: None)
    self.address: tuple[str, int] | None = None
    self._clients: set = set()
    self._worker: concurrent.futures.ThreadPoolExecutor | None = None
    self._runner: web.AppRunner | None = None
    self._ticker: asyncio.Task | None = None
    self._broadcast_lock: asyncio.Lock | None = None
    self._thread: threading.Thread | None = None
    self._loop: asyncio.AbstractEventLoop | None = None
    self._stop_event: asyncio.Event | None = None

  @property
  def url(self) -> str:
    host, port = self.address
    return f"http://{host if ':' not in host else f'[{host}]'}:{port}/"

  # --- lifecycle ---------------------------------------------------------------------------

  async def _setup(self) -> None:
    self._worker = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="sats-console")
    self._broadcast_lock = asyncio.Lock()
    await self._call(self.session.start)
    app = web.Application()
    app.router.add_get("/", self._index)
    app.router.add_get("/state", self._state)
    app.router.add_get("/ws", self._websocket)
    app.router.add_static("/static/", STATIC)
    self._runner = web.AppRunner(app, handle_signals=False, access_log=None)
    await self._runner.setup()
    site = web.TCPSite(self._runner, self.host, self.port)
    try:
      await site.start()
    except OSError:
      await self._runner.cleanup()
      await self._call(self.session.close)
      self._worker.shutdown(wait=True)
      raise
    self.address = tuple(self._runner.addresses[0][:2])
    self._ticker = asyncio.create_task(self._tick_loop())
    self.announce(f"sats console: serving on {self.url} (Ctrl-C stops it and halts the robots)")

  async def _teardown(self) -> None:
    if self._ticker is not None:
      self._ticker.cancel()
      try:
        await self._ticker
      except asyncio.CancelledError:
        pass
    for ws in list(self._clients):
      await ws.close(code=WSCloseCode.GOING_AWAY, message=b"the console is stopping")
    halted = await self._call(self.session.close)
    await self._runner.cleanup()
    self._worker.shutdown(wait=True)
    self.announce("sats console: stopped; robots closed"
                  + (f", autonomous execution halted on {', '.join(str(i + 1) for i in halted)}" if halted else ""))

  async def _serve(self, stop: asyncio.Event, ready: Callable[[BaseException | None], None]) -> None:
    try:
      await self._setup()
    except BaseException as e:  # pylint: disable=broad-except
      if self._worker is not None:
        self._worker.shutdown(wait=False)
      ready(e)
      return
    ready(None)
    try:
      await stop.wait()
    finally:
      await self._teardown()

  def serve_forever(self) -> None:
    """Serves until SIGINT or SIGTERM, then stops cleanly (blocking; the CLI's entry).

    Raises:
      OSError: the address cannot be bound.
    """
    async def main():
      stop = asyncio.Event()
      loop = asyncio.get_running_loop()
      for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
      failure = []
      await self._serve(stop, lambda error: failure.append(error) if error is not None else None)
      if failure:
        raise failure[0]
    asyncio.run(main())

  def start(self, timeout: float = 120.0) -> "ConsoleServer":
    """Serves from a background thread; returns once it listens (``address`` is set).

    Raises:
      OSError: the address cannot be bound (or whatever starting the session raised).
      TimeoutError: not listening within ``timeout`` seconds.
    """
    ready = threading.Event()
    failure: list = []

    def on_ready(error):
      failure.append(error)
      ready.set()

    def main():
      loop = asyncio.new_event_loop()
      self._loop = loop
      asyncio.set_event_loop(loop)
      self._stop_event = asyncio.Event()
      try:
        loop.run_until_complete(self._serve(self._stop_event, on_ready))
      finally:
        loop.close()

    self._thread = threading.Thread(target=main, name="sats-console-server", daemon=True)
    self._thread.start()
    if not ready.wait(timeout):
      raise TimeoutError(f"the console did not start within {timeout} s")
    if failure[0] is not None:
      self._thread.join()
      raise failure[0]
    return self

  def stop(self, timeout: float = 60.0) -> None:
    """Stops a server started with ``start`` (idempotent): halts and closes the robots."""
    if self._thread is None or not self._thread.is_alive():
      return
    self._loop.call_soon_threadsafe(self._stop_event.set)
    self._thread.join(timeout)

  def __enter__(self) -> "ConsoleServer":
    return self.start()

  def __exit__(self, *exc) -> None:
    self.stop()

  # --- the session, on its one thread ---------------------------------------------------------

  async def _call(self, fn, *args):
    return await asyncio.get_running_loop().run_in_executor(self._worker, functools.partial(fn, *args))

  async def _snapshot_text(self) -> str:
    return await self._call(lambda: json.dumps(self.session.snapshot()))

  async def _broadcast(self) -> None:
    async with self._broadcast_lock:
      if not self._clients:
        return
      text = await self._snapshot_text()
      await asyncio.gather(*(self._send(ws, text) for ws in list(self._clients)))

  async def _send(self, ws, text: str) -> None:
    try:
      await asyncio.wait_for(ws.send_str(text), SEND_TIMEOUT_S)
    except (ConnectionError, RuntimeError, asyncio.TimeoutError):
      self._clients.discard(ws)

  async def _changed(self) -> None:
    """Sends the new state, recomputes stale suggestions, sends again if they changed."""
    await self._broadcast()
    if await self._call(self.session.refresh):
      await self._broadcast()

  async def _tick_loop(self) -> None:
    while True:
      await asyncio.sleep(self.tick_s)
      try:
        if await self._call(self.session.tick):
          await self._changed()
      except asyncio.CancelledError:
        raise
      except Exception as e:  # pylint: disable=broad-except
        self.announce(f"sats console: autonomous step failed: {type(e).__name__}: {e}")

  # --- routes --------------------------------------------------------------------------------

  async def _index(self, request) -> web.FileResponse:
    del request
    return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

  async def _state(self, request) -> web.Response:
    del request
    return web.Response(text=await self._snapshot_text(), content_type="application/json")

  async def _websocket(self, request) -> web.WebSocketResponse:
    ws = web.WebSocketResponse(heartbeat=30.0, max_msg_size=1 << 16)
    await ws.prepare(request)
    self._clients.add(ws)
    try:
      await self._send(ws, await self._snapshot_text())
      async for msg in ws:
        if msg.type not in (WSMsgType.TEXT, WSMsgType.BINARY):
          continue
        handled = await self._call(self.session.handle, msg.data)
        for reply in handled.replies:
          await self._send(ws, json.dumps(reply))
        if handled.wants_state:
          await self._send(ws, await self._snapshot_text())
        if handled.changed:
          await self._changed()
    finally:
      self._clients.discard(ws)
    return ws
