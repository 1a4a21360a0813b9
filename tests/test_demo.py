"""demo/app.py for real: the Gradio app on a local port (127.0.0.1), driven by headless Chromium through
selenium; the default Motorcycle pair is submitted, the disparity image must appear at the right size with
non-uniform pixels, and a screenshot is saved (to docs/demo.png with SG_STEREO_UPDATE_DOCS=1).

Needs Debian's ``chromium`` and ``chromium-driver`` (``make test`` installs them as root); skipped only where
they are not installed, and never in CI (``CI`` set): there a missing browser fails the run.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import socket
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from helpers import load_module

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
CHROMEDRIVER = shutil.which("chromedriver")

if os.environ.get("CI") and (CHROMIUM is None or CHROMEDRIVER is None):  # CI must run it, never skip it
    raise RuntimeError("CI: no headless browser for tests/test_demo.py; `make test` installs chromium and "
                       "chromium-driver with apt-get as root: check that step's output")

pytestmark = [
    pytest.mark.skipif(CHROMIUM is None or CHROMEDRIVER is None,
                       reason="no headless browser: install Debian's chromium and chromium-driver (apt-get install "
                              "chromium chromium-driver; `make test` does it as root)"),
    pytest.mark.skipif(importlib.util.find_spec("gradio") is None or importlib.util.find_spec("selenium") is None,
                       reason="the demo extra is not installed (pip install -e '.[demo]')"),
]


def load_app():
    return load_module(REPO / "demo" / "app.py", "sg_stereo_demo_app")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def app_url(tmp_path_factory):
    app = load_app()
    import torch

    from sg_stereo import SGConfig, SGStereoModel

    model_dir = tmp_path_factory.mktemp("model") / "untrained"
    torch.manual_seed(0)
    SGStereoModel(SGConfig(backbone="msnet2d", max_disp=64)).save_pretrained(model_dir)
    (model_dir / "UNTRAINED").write_text(app.UNTRAINED_NOTE)
    demo = app.build_demo(str(model_dir))
    port = free_port()
    demo.launch(server_name="127.0.0.1", server_port=port, prevent_thread_lock=True, quiet=True)
    try:
        yield f"http://127.0.0.1:{port}/"
    finally:
        demo.close()


@pytest.fixture(scope="module")
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu", "--window-size=1400,1300"):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    try:
        yield driver
    finally:
        driver.quit()


def test_demo_in_a_browser(app_url, browser, tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as EC
    from selenium.webdriver.support.ui import WebDriverWait

    start = time.time()
    browser.get(app_url)
    wait = WebDriverWait(browser, 90)
    wait.until(EC.presence_of_element_located((By.CSS_SELECTOR, "#left img")))  # the default pair is shown
    assert "untrained" in browser.find_element(By.ID, "status").text
    wait.until(EC.element_to_be_clickable((By.CSS_SELECTOR, "#predict"))).click()
    image = wait.until(EC.presence_of_element_located((By.CSS_SELECTOR, "#disparity img")))
    wait.until(lambda d: d.execute_script("return arguments[0].complete && arguments[0].naturalWidth > 0", image))
    width, height = browser.execute_script("return [arguments[0].naturalWidth, arguments[0].naturalHeight]", image)
    assert (width, height) == (round(741 * 0.5), round(500 * 0.5))  # the Motorcycle pair at the default scale

    import cv2

    with urllib.request.urlopen(image.get_attribute("src"), timeout=30) as response:
        pixels = cv2.imdecode(np.frombuffer(response.read(), np.uint8), cv2.IMREAD_COLOR)
    assert pixels.shape == (height, width, 3)
    assert pixels.std() > 5 and len(np.unique(pixels.reshape(-1, 3), axis=0)) > 50  # a map, not a flat image
    wait.until(lambda d: "disparity" in d.find_element(By.ID, "status").text)  # the result's summary line
    wait.until(EC.presence_of_element_located((By.CSS_SELECTOR, "#cloud img")))
    downloads = "".join(browser.find_element(By.ID, "downloads").text.split())  # "disparity\n.pfm" per file
    for name in ("disparity.pfm", "disparity.png", "points.ply"):
        assert name in downloads, downloads
    browser.execute_script("window.scrollTo(0, 0)")
    # the README's picture: docs/demo.png with SG_STEREO_UPDATE_DOCS=1, else a temporary file (CI leaves the tree clean)
    shot = REPO / "docs" / "demo.png" if os.environ.get("SG_STEREO_UPDATE_DOCS") == "1" else tmp_path / "demo.png"
    assert browser.save_screenshot(str(shot))
    assert shot.stat().st_size > 10_000
    assert time.time() - start < 60
