"""A real ``ApiServer`` on its own asyncio loop in a thread of the test process, with the test's handlers.

The handlers are the tests' own coroutines (they record what reached them), not stand-ins for the
daemon's. ``api_server(handlers, **api_keys)`` starts one on free loopback ports and stops it at
the end of the test.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import pytest
import yaml
from polling import WAIT_S

from robotd.config import ApiSection
from robotd.server import ApiServer


class ServerThread:
    """Runs ``ApiServer.start`` and ``serve`` on an event loop of its own; ``call`` runs code on that loop."""

    def __init__(self, api: ApiSection, handlers: dict, sim: bool) -> None:
        self.server = ApiServer(api, handlers, sim=sim)
        self.endpoints: tuple[str, str] = ("", "")
        self.loop: asyncio.AbstractEventLoop | None = None
        self._started = threading.Event()
        self._error: BaseException | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=asyncio.run, args=(self._main(),), daemon=True)

    @property
    def pub(self) -> str:
        return self.endpoints[0]

    @property
    def cmd(self) -> str:
        return self.endpoints[1]

    def start(self) -> ServerThread:
        self._thread.start()
        assert self._started.wait(WAIT_S), "server did not start"
        if self._error is not None:
            raise self._error
        return self

    async def _main(self) -> None:
        self.loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        try:
            self.endpoints = await self.server.start()
        except BaseException as exc:  # handed to the test thread by start()
            self._error = exc
            await self.server.close()
            self._started.set()
            return
        serving = asyncio.create_task(self.server.serve())
        self._started.set()
        await self._stop.wait()
        await self.server.close()
        assert serving.done()

    def call(self, function: Callable[[], Any], timeout_s: float = WAIT_S) -> Any:
        """``function()`` on the server's loop (the sockets belong to it); its result."""
        assert self.loop is not None
        done: Future = Future()

        def run() -> None:
            try:
                done.set_result(function())
            except BaseException as exc:
                done.set_exception(exc)

        self.loop.call_soon_threadsafe(run)
        return done.result(timeout_s)

    def counters(self) -> dict[str, int]:
        return self.call(self.server.counters)

    def stop(self) -> None:
        if self.loop is not None and self._stop is not None and self._thread.is_alive():
            self.loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(WAIT_S)


def loopback_api(**keys: Any) -> ApiSection:
    """An ``ApiSection`` on free 127.0.0.1 ports (``keys`` override fields)."""
    values: dict[str, Any] = {"pub_endpoint": "tcp://127.0.0.1:*", "cmd_endpoint": "tcp://127.0.0.1:*"}
    values.update(keys)
    return ApiSection(**values)


@pytest.fixture
def api_server() -> Iterator[Callable[..., ServerThread]]:
    """Factory: ``api_server(handlers, sim=False, **api_keys)`` -> a started ``ServerThread``."""
    started: list[ServerThread] = []

    def start(handlers: dict, sim: bool = False, **keys: Any) -> ServerThread:
        thread = ServerThread(loopback_api(**keys), handlers, sim)
        started.append(thread)
        return thread.start()

    yield start
    for thread in started:
        thread.stop()


class Recorder:
    """Handlers that record each request that reached them and answer with fixed results."""

    def __init__(self) -> None:
        self.requests: list = []

    def handler(self, result: Any = None) -> Callable:
        async def handle(request: Any) -> Any:
            self.requests.append(request)
            return result if result is not None else {"cmd": request.cmd, "args": request.args}
        return handle

    def handlers(self, *commands: str) -> dict:
        return {cmd: self.handler() for cmd in commands}


@pytest.fixture
def recorder() -> Recorder:
    return Recorder()


REPO_ROOT = Path(__file__).resolve().parents[2]
CAMERA_INFO = {
    "image_width": 640, "image_height": 480,
    "camera_matrix": {"rows": 3, "cols": 3, "data": [500.0, 0, 319.5, 0, 500.0, 239.5, 0, 0, 1]},
    "distortion_model": "plumb_bob", "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0, 0, 0, 0, 0]},
}


def _config_with_api(**api) -> dict:
    data = yaml.safe_load((REPO_ROOT / "robotd.example.yaml").read_text())
    data["camera"]["calibration"] = CAMERA_INFO
    data["api"] = api
    return data


@pytest.fixture
def config_with_api() -> Callable[..., dict]:
    """``config_with_api(**api_keys)``: the example config (inline calibration) with this api section."""
    return _config_with_api
