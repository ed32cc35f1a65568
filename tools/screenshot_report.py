"""Open an HTML preview in headless Chromium (Debian's `chromium`) and save a screenshot.

    python tools/screenshot_report.py DATASET/preview/report.html shot.png

Fails when Chromium is missing, the page cannot be rendered, or the screenshot is blank.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image


def main(page: str, out: str, height: int = 6000) -> None:
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        sys.exit("chromium not found: apt-get install chromium")
    with tempfile.TemporaryDirectory() as profile:
        subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                        "--no-first-run", "--disable-background-networking", "--disable-component-update",
                        "--disable-sync", f"--user-data-dir={profile}", f"--window-size=1400,{height}",
                        f"--screenshot={Path(out).resolve()}", Path(page).resolve().as_uri()],
                       check=True, capture_output=True, timeout=120)
    with Image.open(out) as im:
        gray = np.asarray(im.convert("L"))
    if gray.std() < 5:
        sys.exit(f"{out}: the screenshot is blank")
    print(f"{out}: {gray.shape[1]}x{gray.shape[0]}, contrast {gray.std():.0f}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
