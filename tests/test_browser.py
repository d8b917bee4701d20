"""The viewer in a real browser: headless Chromium (Debian's, through chromedriver) opens the
page, the field's frame shows on the canvas, a click on a training camera's frustum looks through
it, and the keys that orbit the camera bring the new view."""
import io
import shutil
import time

import imageio.v3 as iio
import numpy as np
import pytest

from mi_nerf.apps import viewer
from conftest import free_port


def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    missing = [p for p in ("chromium", "chromedriver") if shutil.which(p) is None]
    assert not missing, f"{' and '.join(missing)} missing: apt-get install chromium chromium-driver (scripts/setup.sh)"
    options = webdriver.ChromeOptions()
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1280,800",
                "--use-angle=swiftshader", "--enable-unsafe-swiftshader"):
        options.add_argument(arg)
    options.binary_location = shutil.which("chromium")
    return webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)


def wait_for(condition, seconds=60.0):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.1)
    return False


def screenshot(driver) -> np.ndarray:
    return iio.imread(io.BytesIO(driver.get_screenshot_as_png()))[..., :3].astype(np.float32)


@pytest.mark.slow
def test_the_page_shows_the_field_and_follows_the_camera(field_run, tiny_dataset):
    from selenium.webdriver import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    v = viewer.Viewer(field_run, data=tiny_dataset, port=free_port(), max_width=160)
    shown = []
    original = v._show
    v._show = lambda client, image, full: (original(client, image, full), shown.append((image, full)))
    driver = browser()
    try:
        driver.get(v.url)
        assert wait_for(lambda: any(full for _, full in shown)), "no full frame reached the page"
        time.sleep(1.0)   # the browser draws it
        first = screenshot(driver)
        frame = shown[-1][0]
        # The canvas (left of viser's control panel) shows the field's frame, not one flat
        # background: its colours span what the rendered frame spans.
        canvas = first[:, : first.shape[1] // 2]
        assert canvas.std() > 5.0 and frame.std() * 255 > 5.0
        # The page starts behind the first training camera, looking as it looks: its frustum's
        # apex is at the canvas's centre. A click there looks through that camera.
        ActionChains(driver).move_to_element(driver.find_element(By.TAG_NAME, "canvas")).click().perform()
        client = next(iter(v.server.get_clients().values()))
        assert wait_for(lambda: np.allclose(client.camera.position, v.split.poses[0][:3, 3], atol=1e-3), 20), \
            f"clicking the first camera's frustum did not look through it: {client.camera.position}"
        time.sleep(1.0)
        before = len(shown)
        for _ in range(4):   # viser's keys: the arrows orbit the camera
            ActionChains(driver).key_down(Keys.ARROW_LEFT).pause(0.3).key_up(Keys.ARROW_LEFT).perform()
        assert wait_for(lambda: len(shown) > before and shown[-1][1]), "the camera moved but no new frame came"
        time.sleep(1.0)
        moved = screenshot(driver)
        assert np.abs(moved - first).mean() > 1.0   # the page shows the new view
        assert not np.allclose(shown[-1][0], frame)
    finally:
        driver.quit()
        v.stop()
