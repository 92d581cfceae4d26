"""A real headless browser for the web view's tests: Debian's chromium driven by Selenium
through chromium-driver (.ci/browser.sh installs both). No browser can be downloaded here,
so the test skips, saying why, only when the system has none."""

from __future__ import annotations

import shutil

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")


def chromium():
    """A headless Chromium under Selenium; the caller quits it (its driver process with it)."""
    if CHROMIUM is None or CHROMEDRIVER is None:
        pytest.skip("no browser: Debian's chromium and chromium-driver are not installed "
                    "(.ci/browser.sh installs them: apt-get install chromium chromium-driver)")
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (the test extra)")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1400,1000", "--no-first-run", "--disable-extensions"):
        options.add_argument(arg)
    # the driver Debian ships with this chromium, named outright: Selenium then looks nothing up
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
