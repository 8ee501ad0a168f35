"""The operator's web page (``graphmap online --serve [HOST:PORT]``), served from the
laptop at the pit while the pass streams in.

Libraries, and why:

- **aiohttp** (aio-libs; HTTP server and client on asyncio, maintained since 2013) is the
  server: one dependency that is a complete production HTTP/1.1 server with streaming
  responses, which is all that Server-Sent Events need (no ASGI framework + server pair,
  no extra SSE package). It runs in a thread of its own with its own event loop
  (``LiveServer``), so the estimator keeps the main thread (signals, GTSAM) and the two
  meet only in ``graphmap.live.feed.LiveFeed``.
- **Server-Sent Events** (``GET /events``, ``text/event-stream``) push the updates: one
  direction is all the page needs, the browser's ``EventSource`` reconnects by itself,
  and a new page first gets the whole state so far (the feed's snapshot).
- **plotly.js** draws the plan and the profile (zoom, pan, hover, bands as filled
  traces). It comes from the ``plotly`` PyPI package, which ships ``plotly.min.js`` in
  its package data (MIT licence): served from there at ``/static/plotly.min.js``, so the
  page needs no internet (no CDN) and the repository carries no vendored copy.
  graphmap's own page is ``graphmap/live/static/`` (``index.html``, ``live.js``,
  ``live.css``; package data).

The server binds to 127.0.0.1 unless told otherwise (``--serve 0.0.0.0:8765`` to reach
it from a tablet on the laptop's network). ``stop()`` ends every event stream, closes
the listening socket and joins the thread; ``graphmap online`` calls it on every way
out (end of the pass, Ctrl-C, an error), so no port or thread is left behind.

Routes: ``/`` the page, ``/static/<file>``, ``/events`` the SSE stream, ``/state`` the
snapshot as JSON (for scripts and tests).
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
from importlib import resources
from pathlib import Path

from aiohttp import web

from graphmap.live.feed import LiveFeed

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "LiveServer", "parse_address", "plotly_js_path"]

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
KEEPALIVE_S = 10.0  # a comment line on an idle event stream (proxies, dead-peer detection)
STATIC_FILES = ("index.html", "live.js", "live.css")


def parse_address(text: str | None) -> tuple[str, int]:
    """``HOST:PORT``, ``HOST`` or ``:PORT`` (or None) -> (host, port); defaults 127.0.0.1:8765."""
    if text is None or text == "":
        return DEFAULT_HOST, DEFAULT_PORT
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = text, ""
    host = host.strip("[]") or DEFAULT_HOST
    if port == "":
        return host, DEFAULT_PORT
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"--serve: {text!r}: the port must be a number (HOST:PORT)") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"--serve: {text!r}: the port must be 0..65535")
    return host, p


def plotly_js_path() -> Path:
    """plotly.min.js as the plotly package ships it."""
    import plotly

    p = Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"
    if not p.is_file():  # pragma: no cover - a broken plotly install
        raise FileNotFoundError(f"{p}: plotly.min.js is missing from the plotly package")
    return p


def _static_dir() -> Path:
    return Path(str(resources.files("graphmap.live") / "static"))


class LiveServer:
    """The page and its event stream for one ``LiveFeed``, in a background thread.

    ``start()`` binds (an OSError, e.g. the port in use, is raised in the caller) and
    returns the page's URL; ``stop()`` shuts everything down. A context manager too."""

    def __init__(self, feed: LiveFeed, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT):
        self.feed = feed
        self.host, self.port = host, port
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._runner: web.AppRunner | None = None
        self._queues: set[asyncio.Queue] = set()
        self._started = threading.Event()
        self._error: BaseException | None = None
        self.url: str | None = None

    # --- life cycle -------------------------------------------------------------------------
    def start(self) -> str:
        if self._thread is not None:
            raise RuntimeError("the live server is already running")
        self._thread = threading.Thread(target=self._run, name="graphmap-live-server", daemon=True)
        self._thread.start()
        self._started.wait()
        if self._error is not None:
            self._thread.join()
            self._thread = None
            raise self._error
        log.info("live view at %s", self.url)
        return self.url

    def stop(self) -> None:
        """End the event streams, close the socket, join the thread (idempotent)."""
        if self._thread is None:
            return
        loop = self._loop
        if loop is not None and loop.is_running():
            fut = asyncio.run_coroutine_threadsafe(self._shutdown(), loop)
            try:
                fut.result(timeout=10)
            except Exception as exc:  # noqa: BLE001 - a shutdown that failed must still end the thread
                log.warning("live server shutdown: %s", exc)
            loop.call_soon_threadsafe(loop.stop)
        self._thread.join(timeout=10)
        self._thread = None

    def __enter__(self) -> "LiveServer":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _run(self) -> None:
        loop = self._loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(self._startup())
        except BaseException as exc:  # noqa: BLE001 - handed to start()'s caller
            self._error = exc
            self._started.set()
            loop.run_until_complete(self._cleanup_runner())
            loop.close()
            return
        self._started.set()
        try:
            loop.run_forever()
        finally:
            loop.run_until_complete(self._cleanup_runner())
            loop.close()

    async def _startup(self) -> None:
        app = web.Application()
        static = _static_dir()
        app.router.add_get("/", self._index)
        app.router.add_get("/events", self._events)
        app.router.add_get("/state", self._state)
        app.router.add_get("/static/plotly.min.js", self._plotly)
        for name in STATIC_FILES[1:]:
            app.router.add_get(f"/static/{name}", self._file_handler(static / name))
        self._runner = web.AppRunner(app, access_log=None, shutdown_timeout=1.0)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        sock = site._server.sockets[0]  # the bound port (port 0: the one the OS chose)
        self.port = sock.getsockname()[1]
        host = f"[{self.host}]" if ":" in self.host else self.host
        self.url = f"http://{host}:{self.port}/"

    async def _shutdown(self) -> None:
        for q in list(self._queues):
            q.put_nowait(None)  # every event stream ends
        await self._cleanup_runner()

    async def _cleanup_runner(self) -> None:
        if self._runner is not None:
            runner, self._runner = self._runner, None
            await runner.cleanup()

    # --- handlers -----------------------------------------------------------------------------
    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(_static_dir() / "index.html", headers={"Cache-Control": "no-cache"})

    def _file_handler(self, path: Path):
        async def handler(request: web.Request) -> web.StreamResponse:
            return web.FileResponse(path, headers={"Cache-Control": "no-cache"})
        return handler

    async def _plotly(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(plotly_js_path(), headers={"Cache-Control": "max-age=86400"})

    async def _state(self, request: web.Request) -> web.Response:
        return web.json_response(self.feed.snapshot())

    async def _events(self, request: web.Request) -> web.StreamResponse:
        loop = asyncio.get_running_loop()
        q: asyncio.Queue = asyncio.Queue()
        self._queues.add(q)
        token = self.feed.add_listener(lambda msg: loop.call_soon_threadsafe(q.put_nowait, msg))
        resp = web.StreamResponse(headers={"Content-Type": "text/event-stream", "Cache-Control": "no-cache",
                                           "X-Accel-Buffering": "no"})
        try:
            await resp.prepare(request)
            snap = self.feed.snapshot()
            seen = snap["seq"]
            await resp.write(_sse(snap))
            while True:
                try:
                    msg = await asyncio.wait_for(q.get(), KEEPALIVE_S)
                except asyncio.TimeoutError:
                    await resp.write(b": keep-alive\n\n")
                    continue
                if msg is None:
                    break
                if msg["seq"] <= seen:
                    continue  # already in the snapshot
                await resp.write(_sse(msg))
        except (ConnectionResetError, ConnectionError):
            pass
        finally:
            self.feed.remove_listener(token)
            self._queues.discard(q)
        return resp


def _sse(msg: dict) -> bytes:
    return f"data: {json.dumps(msg, separators=(',', ':'))}\n\n".encode()
