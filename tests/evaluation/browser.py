"""Headless Chromium for the HTML tests: screenshots, the DOM, and every network request."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium is not installed "
                                    "(apt-get install -y chromium)")
#: XML namespace identifiers look like URLs but are never fetched.
_NAMESPACES = re.compile(r"https?://www\.w3\.org/[0-9]{4}/[A-Za-z/]+")
_URL = re.compile(r"https?://[^\s\"'<>)]+")


def _flags(tmp: Path, budget_ms: int = 1000) -> list[str]:
    return [CHROMIUM, "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
            "--no-first-run", "--disable-extensions", f"--user-data-dir={tmp / 'profile'}",
            # the browser's own traffic (updates, time, sync) is not the page's: switch it off
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--disable-domain-reliability", "--no-default-browser-check", "--disable-client-side-phishing-detection",
            "--window-size=1000,700", f"--virtual-time-budget={budget_ms}"]


def remote_urls(text: str) -> list[str]:
    """http(s) URLs in a page, XML namespaces left out."""
    return [u for u in _URL.findall(_NAMESPACES.sub("", text))]


def screenshot(page: Path, tmp: Path, *, net_log: Path | None = None, budget_ms: int = 1000,
               console: list[str] | None = None) -> np.ndarray:
    """RGB screenshot (H, W, 3) of ``page`` opened from disk, ``budget_ms`` of (virtual) time
    after loading (WebGL in software needs ~2 s here); the page's console messages are
    appended to ``console`` when given."""
    from PIL import Image

    shot = tmp / "shot.png"
    extra = [f"--log-net-log={net_log}", "--net-log-capture-mode=Default"] if net_log else []
    out = subprocess.run(_flags(tmp, budget_ms) + extra + ["--enable-logging=stderr", "--v=0", f"--screenshot={shot}",
                                                           page.resolve().as_uri()],
                         check=True, capture_output=True, timeout=120, text=True)
    if console is not None:
        console.extend(line.split("] ", 1)[-1] for line in out.stderr.splitlines() if ":CONSOLE" in line)
    return np.asarray(Image.open(shot).convert("RGB"))


def dump_dom(page: Path, tmp: Path, budget_ms: int = 1000) -> tuple[str, list[str]]:
    """The DOM after loading ``page``, and the page's console messages."""
    out = subprocess.run(_flags(tmp, budget_ms) + ["--enable-logging=stderr", "--v=0", "--dump-dom",
                                                   page.resolve().as_uri()],
                         check=True, capture_output=True, timeout=120, text=True)
    console = [line.split("] ", 1)[-1] for line in out.stderr.splitlines() if ":CONSOLE" in line]
    return out.stdout, console


def console_errors(console: list[str]) -> list[str]:
    """Console messages that report an error (uncaught exceptions, failed loads, console.error text)."""
    return [m for m in console if re.search(r"Uncaught|Error|Failed to load|net::ERR", m)]


def requested_urls(net_log: Path) -> list[str]:
    """Every URL the page asked for, from the browser's net log: requests whose initiator
    is an origin (the page's; the browser's own update, time and sync traffic has the
    initiator "not an origin"), local schemes left out."""
    events = json.loads(net_log.read_text(errors="replace")).get("events", [])
    urls = set()
    for ev in events:
        params = ev.get("params") or {}
        url = params.get("url", "")
        if "initiator" in params and params["initiator"] != "not an origin" and \
                not url.startswith(("chrome", "data:", "file:", "about:", "blob:")):
            urls.add(url)
    return sorted(urls)


def non_blank_fraction(image: np.ndarray, background: tuple[int, int, int] | None = None) -> float:
    """Fraction of pixels that differ from the background (the most common colour) by > 30."""
    flat = image.reshape(-1, 3).astype(int)
    if background is None:
        values, counts = np.unique(flat, axis=0, return_counts=True)
        background = tuple(values[np.argmax(counts)])
    return float(np.mean(np.abs(flat - np.asarray(background)).sum(axis=1) > 30))
