"""Headless Chromium for the viewer's browser tests: installed from Debian's packages if missing
(apt-get, as root), then used through its command line: ``screenshot`` (``--screenshot`` after
a virtual-time budget) or ``watching`` (the page stays open in real time, as a person's would)."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np

CHROMIUM = Path("/usr/bin/chromium")
# WebGL on a machine without a GPU: ANGLE over SwiftShader (Chromium refuses it unless asked).
GL_FLAGS = ("--enable-unsafe-swiftshader", "--use-gl=angle", "--use-angle=swiftshader")


def ensure_chromium() -> Path:
    """Chromium's path, installing Debian's ``chromium`` package first if it is not there."""
    if CHROMIUM.is_file():
        return CHROMIUM
    if shutil.which("apt-get") is None:
        raise RuntimeError(f"{CHROMIUM} is missing and there is no apt-get to install it: "
                           "install Chromium (Debian package 'chromium') by hand")  # fmt: skip
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    steps = (["apt-get", "update", "-qq"], ["apt-get", "install", "-y", "-qq", "chromium"])
    for cmd in steps:
        done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
        if done.returncode != 0:
            raise RuntimeError(f"`{' '.join(cmd)}` failed ({done.returncode}); the browser "
                               f"tests need Debian's chromium (run as root):\n{done.stderr}")
    if not CHROMIUM.is_file():
        raise RuntimeError(f"apt-get installed chromium but {CHROMIUM} is still missing")
    return CHROMIUM


def screenshot(
    url: str, out: Path, size: tuple[int, int] = (900, 600), budget_ms: int = 4000,
    extra: tuple[str, ...] = (),
) -> np.ndarray:  # fmt: skip
    """Load ``url`` headless, let its page run ``budget_ms`` of (virtual) time, screenshot it to
    ``out``; returns the image as (H, W, 3) uint8."""
    from PIL import Image

    cmd = [
        str(ensure_chromium()), "--headless", "--no-sandbox", "--disable-gpu-sandbox",
        *GL_FLAGS, "--hide-scrollbars", "--no-first-run", "--disable-extensions",
        f"--window-size={size[0]},{size[1]}", f"--virtual-time-budget={budget_ms}",
        f"--screenshot={out}", *extra, url,
    ]  # fmt: skip
    if out.exists():
        out.unlink()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if done.returncode != 0 or not out.is_file():
        raise RuntimeError(f"chromium failed ({done.returncode}): {done.stderr[-2000:]}")
    return np.asarray(Image.open(out).convert("RGB"))


def dump_dom(url: str, extra: tuple[str, ...] = ()) -> str:
    """Load ``url`` headless and return its DOM as Chromium serialises it (``--dump-dom``)."""
    cmd = [
        str(ensure_chromium()), "--headless", "--no-sandbox", "--disable-gpu-sandbox",
        *GL_FLAGS, "--no-first-run", "--disable-extensions", *extra, "--dump-dom", url,
    ]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        raise RuntimeError(f"chromium failed ({done.returncode}): {done.stderr[-2000:]}")
    return done.stdout


@contextlib.contextmanager
def watching(
    url: str, size: tuple[int, int] = (900, 600), extra: tuple[str, ...] = ()
) -> Iterator[subprocess.Popen]:
    """Headless Chromium with ``url`` open (in real time) until the block ends."""
    cmd = [
        str(ensure_chromium()), "--headless", "--no-sandbox", "--disable-gpu-sandbox",
        *GL_FLAGS, "--hide-scrollbars", "--no-first-run", "--disable-extensions",
        f"--window-size={size[0]},{size[1]}", *extra, url,
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
