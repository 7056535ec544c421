"""Screenshot a page (an exported kneepin scene or a live meshcat viewer) in headless Chromium.

WebGL runs on the CPU (SwiftShader), so this works on a machine without a GPU or display:

    python scripts/browser_screenshot.py scene.html scene.png
    python scripts/browser_screenshot.py http://127.0.0.1:7000/static/ live.png --dom live.html
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import tempfile
from pathlib import Path

CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    # WebGL without a GPU: ANGLE on SwiftShader (the automatic fallback is deprecated)
    "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--hide-scrollbars",
)


def find_chromium() -> str | None:
    """Path of a Chromium executable, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def _run(url: str, action: list[str], size: tuple[int, int], budget_ms: int,
         timeout_s: float) -> subprocess.CompletedProcess:
    executable = find_chromium()
    if executable is None:
        raise FileNotFoundError("no Chromium found on PATH (apt-get install chromium)")
    if "://" not in url:
        url = Path(url).resolve().as_uri()
    with tempfile.TemporaryDirectory(prefix="kneepin-chromium-") as profile:
        command = [executable, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                   f"--window-size={size[0]},{size[1]}", f"--virtual-time-budget={budget_ms}",
                   *action, url]
        result = subprocess.run(command, capture_output=True, text=True, timeout=timeout_s,
                                cwd=profile)
    if result.returncode != 0:
        raise RuntimeError(f"chromium exited with {result.returncode}: {result.stderr[-2000:]}")
    return result


def screenshot(url: str, png: str | Path, size: tuple[int, int] = (1024, 768),
               budget_ms: int = 5000, timeout_s: float = 60.0) -> Path:
    """Render a page and save a PNG.

    Args:
        url: a URL, or a path to an HTML file.
        png: where to write the screenshot.
        size: window size [px].
        budget_ms: virtual time the page gets to load and render [ms].
        timeout_s: wall-clock limit [s].

    Returns:
        The PNG path.
    """
    png = Path(png).resolve()
    _run(url, [f"--screenshot={png}"], size, budget_ms, timeout_s)
    if not png.is_file():
        raise RuntimeError(f"chromium wrote no screenshot to {png}")
    return png


def dump_dom(url: str, size: tuple[int, int] = (1024, 768), budget_ms: int = 5000,
             timeout_s: float = 60.0) -> str:
    """The page's DOM after it ran (meshcat's control panel lists the scene tree)."""
    return _run(url, ["--dump-dom"], size, budget_ms, timeout_s).stdout


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("url", help="URL or path of an HTML file")
    parser.add_argument("png", help="screenshot to write")
    parser.add_argument("--size", type=int, nargs=2, default=(1024, 768), metavar=("W", "H"))
    parser.add_argument("--budget-ms", type=int, default=5000,
                        help="virtual time given to the page [ms]")
    parser.add_argument("--dom", help="also write the DOM after load to this file")
    args = parser.parse_args(argv)
    print(screenshot(args.url, args.png, tuple(args.size), args.budget_ms))
    if args.dom:
        Path(args.dom).write_text(dump_dom(args.url, tuple(args.size), args.budget_ms))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
