"""Headless Chromium for driving the dashboard: Debian's browser and the flags that keep it quiet and offline.

Used by the browser tests, the Runs-page benchmark and the screenshot script (Playwright's own browser
download does not work on the machines Canary is built on, so it launches this one by path). It is test
infrastructure, so it lives with the tests and not in the `web` package that ships the dashboard.
"""

from __future__ import annotations

CHROMIUM = "/usr/bin/chromium"
LAUNCH_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]
