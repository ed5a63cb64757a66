"""Helpers of the browser tests of the view: Debian's chromium (installed on first use),
screenshots as arrays, colour masks."""
from __future__ import annotations

import os
from pathlib import Path
import shutil
import socket
import subprocess
import time

import numpy as np

CHROMIUM = '/usr/bin/chromium'


class ChromiumMissing(RuntimeError):
    """Debian's chromium is not installed and cannot be installed here."""


def ensure_chromium() -> str:
    """The path of Debian's chromium; installs it (apt-get, as root) when it is missing."""
    path = shutil.which('chromium') or (CHROMIUM if os.path.exists(CHROMIUM) else None)
    if path:
        return path
    if os.geteuid() != 0:
        raise ChromiumMissing('the browser tests need Debian\'s chromium: run as root '
                              '"apt-get update && apt-get install -y chromium"')
    env = dict(os.environ, DEBIAN_FRONTEND='noninteractive')
    for cmd in (['apt-get', 'update'], ['apt-get', 'install', '-y', 'chromium']):
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
        if r.returncode != 0:
            tail = '\n'.join((r.stdout + r.stderr).splitlines()[-8:])
            raise ChromiumMissing(f'{" ".join(cmd)} failed ({r.returncode}):\n{tail}')
    path = shutil.which('chromium')
    if not path:
        raise ChromiumMissing('apt-get installed chromium but it is not on PATH')
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def shot(page, path: Path) -> np.ndarray:
    """A screenshot saved to ``path``, as an (h, w, 3) uint8 array."""
    from PIL import Image
    page.screenshot(path=str(path))
    return np.asarray(Image.open(path).convert('RGB'))


def stable_shot(page, path: Path, crop: tuple[int, int], timeout: float = 15.0,
                period: float = 1.5) -> np.ndarray:
    """Screenshots until two in a row are equal inside rows/columns ``crop`` (the 3D view
    without the panel): the page has drawn everything it was sent. ``period`` is longer than
    the longest wait of the page's render budget between two frames (1 s), plus the
    viewer's refresh."""
    prev = None
    end = time.monotonic() + timeout
    while True:
        img = shot(page, path)
        view = img[:crop[0], :crop[1]]
        if prev is not None and np.array_equal(prev, view):
            return view
        if time.monotonic() > end:
            ys, xs = np.nonzero(changed(prev, view, 0))
            raise AssertionError(f'the view did not settle within {timeout} s ({path}): '
                                 f'{len(ys)} pixels in rows {ys.min()}-{ys.max()}, '
                                 f'columns {xs.min()}-{xs.max()}')
        prev = view
        time.sleep(period)


def _i(img: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = img.astype(int)
    return a[..., 0], a[..., 1], a[..., 2]


def blue(img: np.ndarray) -> np.ndarray:
    """Pixels of valid fingers (blue, any shading)."""
    r, g, b = _i(img)
    return (b > r + 50) & (b > g + 20)


def red(img: np.ndarray) -> np.ndarray:
    """Pixels of valid fingertip spheres."""
    r, g, b = _i(img)
    return (r > g + 80) & (r > b + 80)


def green(img: np.ndarray) -> np.ndarray:
    """Pixels of the reference fingertips (green, translucent)."""
    r, g, b = _i(img)
    return (g > r + 40) & (g > b + 20)


def grey(img: np.ndarray) -> np.ndarray:
    """Pixels of invalid parts (grey, shaded; not the near-white background)."""
    r, g, b = _i(img)
    return (np.abs(r - g) < 10) & (np.abs(g - b) < 10) & (r > 40) & (r < 215)


def skin(img: np.ndarray) -> np.ndarray:
    """Pixels of the palm and forearm (skin colour, shaded)."""
    r, g, b = _i(img)
    return (r > g + 15) & (g > b) & (r < g + 80) & (r > 60)


def dilate(mask: np.ndarray, k: int) -> np.ndarray:
    out = mask.copy()
    for _ in range(k):
        m = out.copy()
        m[1:] |= out[:-1]
        m[:-1] |= out[1:]
        m[:, 1:] |= out[:, :-1]
        m[:, :-1] |= out[:, 1:]
        out = m
    return out


def erode(mask: np.ndarray, k: int) -> np.ndarray:
    return ~dilate(~mask, k)


def changed(a: np.ndarray, b: np.ndarray, threshold: int = 30) -> np.ndarray:
    return (np.abs(a.astype(int) - b.astype(int)) > threshold).any(axis=-1)
