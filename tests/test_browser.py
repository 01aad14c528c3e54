"""The run's pages in a real browser: Debian's Chromium, headless, driven by ChromeDriver.

``motion.html`` (the 3-D replay) must load with no console error, animate on its own and
draw the arm; ``report.html`` must show every figure. Skipped, with the reason, where
Chromium or ChromeDriver is not installed (``apt-get install chromium chromium-driver``;
``.ci/run`` installs them where it can).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from topto.app.cli import app
from topto.app.figures import FIGURES

pytest.importorskip("selenium", reason="selenium is in topto's [test] extra")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
pytestmark = pytest.mark.skipif(not (CHROMIUM and CHROMEDRIVER),
                                reason="Chromium and ChromeDriver are not installed (apt-get install chromium "
                                       "chromium-driver)")

#: Upper bound for a page event to happen; the waits end as soon as it does.
_EVENT_TIMEOUT = 120


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("pages") / "run"
    # The line with dp: a run on the plant, a violating step 1 and a clean final run, in seconds.
    result = CliRunner().invoke(app, ["plan", "--plant", "mujoco", "--path", "line", "--learner", "dp",
                                      "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture
def browser(tmp_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    # No GPU here: WebGL on SwiftShader. The network flags keep Chromium from calling out.
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
                 "--use-angle=swiftshader", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--window-size=1300,900",
                 f"--user-data-dir={tmp_path / 'profile'}"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    try:
        yield driver
    finally:
        driver.quit()


def _errors(driver) -> list[str]:
    return [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]


def _title(driver) -> str | None:
    return driver.execute_script("var g = document.getElementById('topto-motion');"
                                 "return g && g.layout && g.layout.title ? g.layout.title.text : null;")


def test_motion_page_loads_animates_and_draws_the_arm(run_dir, browser, tmp_path):
    from selenium.webdriver.support.ui import WebDriverWait

    page = run_dir / "motion.html"
    browser.get(page.as_uri())
    wait = WebDriverWait(browser, _EVENT_TIMEOUT)
    wait.until(lambda d: _title(d) is not None)
    first = _title(browser)
    # It plays on opening: the title names the time of the frame shown, and moves on.
    wait.until(lambda d: _title(d) != first)
    assert "t = " in _title(browser)
    shot = tmp_path / "motion.png"
    browser.save_screenshot(str(shot))
    import matplotlib.image

    rgb = matplotlib.image.imread(str(shot))[..., :3]
    assert (rgb.min(axis=2) < 0.9).mean() > 0.05, "the screenshot is blank"
    scene = rgb[:, : int(0.55 * rgb.shape[1])]         # the 3-D view: left of the colour bar and the bars
    # The arm's parts are coloured by |τ|/τmax on a green–yellow–red scale: pixels of those hues
    # (not the axes' greys, nor the blue of the tool's path) cover a good part of the view.
    r, g, b = scene[..., 0], scene[..., 1], scene[..., 2]
    arm = (np.maximum(r, g) - b > 0.3) & (np.maximum(r, g) > 0.35)
    assert arm.mean() > 0.02, f"no coloured arm in the 3-D view ({arm.mean():.4f} of its pixels)"
    assert _errors(browser) == []
    # Opened with no network: the page fetched nothing, its script is in it.
    fetched = browser.execute_script("return performance.getEntriesByType('resource').map(e => e.name);")
    assert [url for url in fetched if not url.startswith("file:")] == []


def test_report_page_shows_every_figure(run_dir, browser):
    page = run_dir / "report.html"
    browser.get(page.as_uri())
    sizes = browser.execute_script("return Array.from(document.images).map(i => [i.alt, i.naturalWidth]);")
    assert sorted(alt for alt, _ in sizes) == sorted(FIGURES)
    assert all(width > 300 for _, width in sizes), sizes
    assert browser.find_element("tag name", "h1").text.startswith("topto run")
    assert _errors(browser) == []
