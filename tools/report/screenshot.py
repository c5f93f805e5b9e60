"""Screenshot a report with headless Chromium (to check it renders, and for docs)."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

from tools.report.errors import ReportError

__all__ = ["CHROMIUM_NAMES", "find_chromium", "screenshot_html"]

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")
"""Executables tried, in order."""


def find_chromium() -> str | None:
    """Return the path of a Chromium executable on PATH, or None."""
    return next((path for name in CHROMIUM_NAMES if (path := shutil.which(name))), None)


def screenshot_html(page: str | Path, png: str | Path, width_px: int = 1400,
                    height_px: int = 2000, timeout_s: float = 90.0) -> Path:
    """Render a local HTML page in headless Chromium and save the viewport as PNG.

    The browser runs with a throwaway profile and its background networking off, so the
    screenshot shows only what the page itself carries.

    Args:
        page: the HTML file.
        png: the screenshot to write.
        width_px: viewport width, px.
        height_px: viewport height, px.
        timeout_s: give up after this long, s.

    Returns:
        The PNG path.

    Raises:
        ReportError: if Chromium is missing, fails or times out.
    """
    browser = find_chromium()
    if browser is None:
        raise ReportError("chromium is not installed (e.g. apt-get install chromium)")
    target = Path(png).resolve()
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as profile:
        command = [browser, "--headless", "--no-sandbox", "--disable-gpu",
                   "--disable-background-networking", "--disable-component-update",
                   "--disable-sync", "--no-first-run", f"--user-data-dir={profile}",
                   f"--screenshot={target}", f"--window-size={width_px},{height_px}",
                   Path(page).resolve().as_uri()]
        try:
            subprocess.run(command, check=True, capture_output=True, timeout=timeout_s)
        except subprocess.TimeoutExpired as exc:
            raise ReportError(f"chromium did not finish within {timeout_s:.0f} s") from exc
        except subprocess.CalledProcessError as exc:
            last = (exc.stderr or b"").decode(errors="replace").strip().splitlines()[-1:]
            raise ReportError(f"chromium failed ({' '.join(last) or exc.returncode})") from exc
    if not target.exists():
        raise ReportError(f"chromium wrote no screenshot to {target}")
    return target
