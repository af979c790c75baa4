"""The report opened in a real headless browser: it renders, every image loads, the headline
shows evaluate's numbers, and nothing is fetched from a network.

Driver: Selenium with Debian's ``chromium`` and ``chromium-driver`` packages
(``/usr/bin/chromium``, ``/usr/bin/chromedriver``). Browser builds cannot be downloaded here
(``playwright install`` fails), and Debian's chromedriver is built from the same source as its
Chromium, so the two always match; Playwright's Python package would drive that Chromium only
through its own pinned protocol version. ``.ci/run`` installs both packages where ``chromium``
is missing; this test is skipped, saying why, only where they could not be installed.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from cablecal.report.markup import fmt_mm

from .report_artefacts import artefacts, cli

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"


def _browser_or_skip() -> None:
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not Path(p).is_file()]
    try:
        import selenium  # noqa: F401
    except ImportError:
        missing.append("selenium (pip install -e '.[dev]')")
    if not missing:
        return
    pytest.skip(
        f"no browser to test the report in: {', '.join(missing)} missing "
        "(apt-get install chromium chromium-driver; .ci/run installs them where it can)"
    )


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """A report of a small model (its test file, table and closed-loop JSON) and the CLI's
    evaluate result on the same test file."""
    _browser_or_skip()
    art = artefacts(tmp_path_factory.mktemp("browser_art"))
    out = tmp_path_factory.mktemp("browser") / "report.html"
    summary = cli(
        "report",
        art["model"],
        "--data",
        art["calib"],
        "--test",
        art["test"],
        "--table",
        art["table_csv"],
        "--verify",
        art["verify"],
        "--out",
        out,
        "--json",
    )
    return out, summary, art["evaluate"]


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    _browser_or_skip()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    profile = tmp_path_factory.mktemp("chromium-profile")
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--window-size=1300,900",
        f"--user-data-dir={profile}",
        "--host-resolver-rules=MAP * ~NOTFOUND",  # no host resolves: the page must not need one
    ):
        opts.add_argument(arg)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    driver.set_page_load_timeout(30)
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def page(report, browser):
    out, _, _ = report
    browser.get(out.resolve().as_uri())
    logs = browser.get_log("browser")
    return browser, logs


def test_renders_without_console_errors(page, report):
    driver, logs = page
    severe = [e for e in logs if e.get("level") == "SEVERE"]
    assert not severe, severe
    _, summary, _ = report
    ids = driver.execute_script("return [...document.querySelectorAll('section')].map(s => s.id)")
    assert ids == summary["sections"]
    assert driver.title.startswith("cablecal report")


def test_every_image_loads(page):
    driver, _ = page
    images = driver.execute_script(
        "return [...document.images].map(i => [i.alt, i.complete, i.naturalWidth])"
    )
    assert len(images) >= 4
    for alt, complete, width in images:
        assert complete and width > 0, alt
    fetched = driver.execute_script(
        "return performance.getEntriesByType('resource').map(e => e.name)"
        ".filter(n => !n.startsWith('data:'))"
    )
    assert fetched == []


def test_headline_shows_evaluates_numbers(page, report):
    from selenium.webdriver.common.by import By

    driver, _ = page
    _, _, ev = report
    for method, by in (("raw", ""), ("linear", "m17"), ("model", "m17")):
        row = driver.find_element(
            By.CSS_SELECTOR, f'#headline tr[data-method="{method}"][data-by="{by}"]'
        )
        for key in ("mae_mm", "euclid_mm", "p95_mm", "max_mm"):
            cell = row.find_element(By.CSS_SELECTOR, f'td[data-key="{key}"]')
            assert cell.text == fmt_mm(ev[method][key]), (method, key)
            assert cell.is_displayed()


def test_screenshot(page, tmp_path):
    driver, _ = page
    height = driver.execute_script("return document.body.scrollHeight")
    driver.set_window_size(1300, min(int(height), 12000))
    shot = tmp_path / "report.png"
    assert driver.save_screenshot(str(shot))
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 50_000
