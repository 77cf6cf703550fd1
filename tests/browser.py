"""A real headless Chromium for the tests: Debian's ``chromium`` driven by its ``chromedriver``
through Selenium, with the network cut off but for the loopback address.

Every host name but ``127.0.0.1`` fails to resolve (``--host-resolver-rules``), so a page that
reached for a CDN or any other site would miss it; the tests also read the browser's own list of
the resources a page loaded (:func:`loaded_resources`).
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
T = TypeVar("T")


def require_chromium() -> None:
    """Skip without chromium and its driver, except in CI (``.ci/run`` installs both)."""
    missing = [path for path in (CHROMIUM, CHROMEDRIVER) if not os.access(path, os.X_OK)]
    if missing and not os.environ.get("CI"):
        pytest.skip(f"{missing} not installed (apt-get install chromium chromium-driver)")


@contextlib.contextmanager
def chromium(profile: Path, downloads: Path | None = None) -> Iterator[Any]:
    """A headless Chromium with a fresh profile in ``profile``, saving downloads in
    ``downloads``; quit after the block."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    require_chromium()
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        "--window-size=1400,1000",
        f"--user-data-dir={profile}",
        "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
    ):
        options.add_argument(flag)
    if downloads is not None:
        downloads.mkdir(parents=True, exist_ok=True)
        options.add_experimental_option(
            "prefs",
            {
                "download.default_directory": str(downloads),
                "download.prompt_for_download": False,
                "safebrowsing.enabled": False,
            },
        )
    driver = webdriver.Chrome(options=options, service=Service(executable_path=CHROMEDRIVER))
    try:
        driver.set_page_load_timeout(30)
        yield driver
    finally:
        driver.quit()


def wait_for(driver: Any, check: Callable[[Any], T], timeout: float = 20.0, what: str = "") -> T:
    """``check(driver)``'s first truthy value within ``timeout`` seconds."""
    from selenium.common.exceptions import StaleElementReferenceException
    from selenium.webdriver.support.ui import WebDriverWait

    wait = WebDriverWait(
        driver, timeout, poll_frequency=0.2, ignored_exceptions=(StaleElementReferenceException,)
    )
    result: T = wait.until(check, message=what)
    return result


def loaded_resources(driver: Any) -> list[str]:
    """The URLs of the page and of every resource it loaded, as the browser lists them."""
    urls: list[str] = driver.execute_script(
        "return [location.href, ...performance.getEntriesByType('resource').map(e => e.name)]"
    )
    return urls
