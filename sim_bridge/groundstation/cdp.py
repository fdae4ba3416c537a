"""A headless chromium driven over the Chrome DevTools Protocol: open a page, evaluate
JavaScript in it, take a screenshot. The browser test, the bench and the README screenshot use
it; it needs only the browser (Debian's ``chromium``) and aiohttp's WebSocket client."""

from __future__ import annotations

import asyncio
import base64
import itertools
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import aiohttp

BROWSERS = ("chromium", "chromium-browser", "google-chrome")


def find_chromium() -> str | None:
    """The path of an installed chromium, or None."""
    return next((p for p in map(shutil.which, BROWSERS) if p), None)


class Browser:
    """One headless chromium showing ``url``; a context manager that ends it on exit."""

    def __init__(self, url: str, width: int = 1280, height: int = 860, timeout: float = 30.0) -> None:
        exe = find_chromium()
        if exe is None:
            raise FileNotFoundError(f"no chromium found (looked for {', '.join(BROWSERS)})")
        # chromium's helper processes may still write into the profile after the browser has
        # exited: a leftover file there is no reason to fail the caller
        self.profile = tempfile.TemporaryDirectory(prefix="usv-chromium-", ignore_cleanup_errors=True)
        # --no-sandbox: CI runs as root, where chromium's sandbox refuses to start
        self.proc = subprocess.Popen(
            [
                exe,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-dev-shm-usage",
                "--no-first-run",
                "--no-default-browser-check",
                "--hide-scrollbars",
                f"--user-data-dir={self.profile.name}",
                "--remote-debugging-port=0",
                f"--window-size={width},{height}",
                url,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        self.loop = asyncio.new_event_loop()
        self.ids = itertools.count(1)
        try:
            port = self._port(Path(self.profile.name) / "DevToolsActivePort", timeout)
            self.http, self.ws = self.loop.run_until_complete(self._attach(port, timeout))
            # the viewport itself (a headless window's size includes no page area guarantee)
            self.call(
                "Emulation.setDeviceMetricsOverride",
                width=width,
                height=height,
                deviceScaleFactor=1,
                mobile=False,
            )
            if not self.wait_for("document.readyState === 'complete'", timeout):
                raise RuntimeError(f"{url} did not load within {timeout:.0f} s")
        except BaseException:
            self.close()
            raise

    def _port(self, path: Path, timeout: float) -> int:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"chromium exited ({self.proc.returncode}) before it was ready")
            lines = path.read_text().split() if path.exists() else []
            if lines:
                return int(lines[0])
            time.sleep(0.05)
        raise RuntimeError(f"chromium did not open its DevTools port within {timeout:.0f} s")

    async def _attach(self, port: int, timeout: float):
        http = aiohttp.ClientSession()
        deadline = time.monotonic() + timeout
        while True:
            async with http.get(f"http://127.0.0.1:{port}/json/list") as r:
                pages = [t for t in await r.json() if t.get("type") == "page"]
            if pages or time.monotonic() > deadline:
                break
            await asyncio.sleep(0.1)
        if not pages:
            await http.close()
            raise RuntimeError("chromium shows no page")
        return http, await http.ws_connect(pages[0]["webSocketDebuggerUrl"], max_msg_size=0)

    async def _call(self, method: str, params: dict) -> dict:
        i = next(self.ids)
        await self.ws.send_json({"id": i, "method": method, "params": params})
        while True:
            msg = await self.ws.receive_json(timeout=30)
            if msg.get("id") == i:  # anything else is an event we did not ask for
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg["result"]

    def call(self, method: str, **params: Any) -> dict:
        """One DevTools command; its result."""
        return self.loop.run_until_complete(self._call(method, params))

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page (JSON types)."""
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression}: {r['exceptionDetails'].get('text')}")
        return r["result"].get("value")

    def wait_for(self, expression: str, timeout: float, every: float = 0.1) -> Any:
        """Poll ``expression`` until it is truthy; its value, or None after ``timeout``. An
        expression that throws (the element it reads is not there yet) counts as not yet."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                value = self.evaluate(expression)
            except RuntimeError:
                value = None
            if value or time.monotonic() > deadline:
                return value
            time.sleep(every)

    def screenshot(self) -> bytes:
        """The page as PNG."""
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def close(self) -> None:
        if getattr(self, "ws", None) is not None:
            self.loop.run_until_complete(self.ws.close())
        if getattr(self, "http", None) is not None:
            self.loop.run_until_complete(self.http.close())
        self.loop.close()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.profile.cleanup()

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
