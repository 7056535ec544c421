"""Screenshot a kneepin scene (an exported HTML file or a live meshcat viewer) in headless Chromium.

WebGL runs on the CPU (ANGLE on SwiftShader), so this works without a GPU or a display. The
page is driven over the DevTools protocol (with tornado's websocket client, which meshcat
already needs): the screenshot is taken once the page's meshcat scene holds the expected nodes
and no more messages arrive, not after a fixed delay.

    python scripts/browser_screenshot.py scene.html scene.png
    python scripts/browser_screenshot.py http://127.0.0.1:7000/static/ live.png
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import contextlib
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    # WebGL without a GPU: ANGLE on SwiftShader (the automatic fallback is deprecated)
    "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--hide-scrollbars",
)
# JavaScript: the names of the muscle nodes of the first knee once the overlay (built after the
# knees) has arrived, else null.
KNEEPIN_SCENE_READY = """(() => {
  const m = window.viewer && viewer.scene_tree.children["meshcat"];
  if (!m || !m.children["overlay"] || !m.children["overlay"].children["legend"]) return null;
  return Object.keys(m.children["knee0"].children["muscles"].children);
})()"""


def find_chromium() -> str | None:
    """Path of a Chromium executable on PATH, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


class _DevTools:
    """A minimal DevTools-protocol client over one websocket."""

    def __init__(self, socket: Any) -> None:
        self.socket, self.last_id = socket, 0

    async def call(self, method: str, **params: Any) -> dict:
        self.last_id += 1
        await self.socket.write_message(json.dumps({"id": self.last_id, "method": method,
                                                    "params": params}))
        while True:
            message = await self.socket.read_message()
            if message is None:
                raise RuntimeError(f"DevTools connection closed during {method}")
            reply = json.loads(message)
            if reply.get("id") == self.last_id:  # other messages are events
                if "error" in reply:
                    raise RuntimeError(f"{method} failed: {reply['error']}")
                return reply["result"]

    async def evaluate(self, expression: str, await_promise: bool = False) -> Any:
        result = await self.call("Runtime.evaluate", expression=expression, returnByValue=True,
                                 awaitPromise=await_promise)
        if "exceptionDetails" in result:
            raise RuntimeError(f"page script failed: {result['exceptionDetails']}")
        return result["result"].get("value")


async def _capture(port: int, url: str, png: Path, size: tuple[int, int], ready: str,
                   timeout_s: float, settle_s: float) -> Any:
    from tornado.websocket import websocket_connect

    with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as reply:
        targets = json.load(reply)
    page = next(t for t in targets if t["type"] == "page")
    socket = await websocket_connect(page["webSocketDebuggerUrl"], max_message_size=1 << 28)
    tools = _DevTools(socket)
    try:
        await tools.call("Emulation.setDeviceMetricsOverride", width=size[0], height=size[1],
                         deviceScaleFactor=1, mobile=False)
        await tools.call("Page.navigate", url=url)
        deadline = time.monotonic() + timeout_s
        value, count, stable_since = None, None, time.monotonic()
        while True:
            value = await tools.evaluate(ready)
            new_count = await tools.evaluate("window.viewer ? viewer.num_messages_received : -1")
            now = time.monotonic()
            if new_count != count:
                count, stable_since = new_count, now
            if value and now - stable_since >= settle_s:
                break
            if now > deadline:
                raise TimeoutError(f"{url} not ready after {timeout_s:g} s: {ready} -> {value!r}"
                                   f" ({count} websocket messages)")
            await asyncio.sleep(0.1)
        await tools.evaluate("new Promise(r => requestAnimationFrame(() => "
                             "requestAnimationFrame(() => r(true))))", await_promise=True)
        shot = await tools.call("Page.captureScreenshot", format="png")
        png.write_bytes(base64.b64decode(shot["data"]))
        with contextlib.suppress(RuntimeError):  # the connection closes with the browser
            await tools.call("Browser.close")
        return value
    finally:
        socket.close()


def screenshot(url: str, png: str | Path, size: tuple[int, int] = (1024, 768),
               ready: str = KNEEPIN_SCENE_READY, timeout_s: float = 30.0,
               settle_s: float = 0.5) -> Any:
    """Open a page in headless Chromium, wait until it is ready and save a PNG.

    Args:
        url: a URL, or the path of an HTML file.
        png: where to write the screenshot.
        size: viewport [px].
        ready: JavaScript expression; the page is ready when it is truthy (default: a
            kneepin scene has arrived) and meshcat has received no message for settle_s.
        timeout_s: wall-clock limit [s].
        settle_s: quiet time before the shot [s].

    Returns:
        The JSON value of ``ready`` at the time of the shot (default: the names of the
        muscle nodes in the page's scene tree).

    Raises:
        FileNotFoundError: no Chromium on PATH.
        TimeoutError: the page was not ready in time.
    """
    executable = find_chromium()
    if executable is None:
        raise FileNotFoundError("no Chromium found on PATH (apt-get install chromium)")
    if "://" not in url:
        url = Path(url).resolve().as_uri()
    png = Path(png).resolve()
    profile = tempfile.mkdtemp(prefix="kneepin-chromium-")
    browser = subprocess.Popen(
        [executable, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--remote-debugging-port=0",
         f"--window-size={size[0]},{size[1]}", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        port_file = Path(profile) / "DevToolsActivePort"
        deadline = time.monotonic() + timeout_s
        while not port_file.is_file() or not port_file.read_text().strip():
            if browser.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"chromium did not start (exit code {browser.poll()})")
            time.sleep(0.05)
        port = int(port_file.read_text().split()[0])
        return asyncio.run(_capture(port, url, png, size, ready, timeout_s, settle_s))
    finally:
        try:  # closed over DevTools on success; otherwise stop it and its helpers (own group)
            browser.wait(timeout=5)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(browser.pid, signal.SIGTERM)
            try:
                browser.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(browser.pid, signal.SIGKILL)
                browser.wait()
        shutil.rmtree(profile, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("url", help="URL, or path of an HTML file")
    parser.add_argument("png", help="screenshot to write")
    parser.add_argument("--size", type=int, nargs=2, default=(1024, 768), metavar=("W", "H"))
    parser.add_argument("--ready", default=KNEEPIN_SCENE_READY,
                        help="JavaScript expression that is truthy once the page is ready "
                             "(default: a kneepin scene has arrived)")
    parser.add_argument("--timeout", type=float, default=30.0, help="limit [s]")
    args = parser.parse_args(argv)
    value = screenshot(args.url, args.png, tuple(args.size), args.ready, args.timeout)
    print(f"{args.png}: ready = {json.dumps(value)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
