"""A screenshot of ``mi-nerf view`` in headless Chromium (the README's picture).

    .venv/bin/python scripts/screenshot_viewer.py RUN DATA OUT.png [--width 900 --height 520]

Starts the viewer on RUN with DATA's training cameras as frustums, opens it in Debian's
Chromium (through chromedriver, as tests/test_browser.py does), waits for the first full
frame and one more second for the page to draw it, and writes the window as a PNG.
"""
import argparse
import shutil
import socket
import time

import mi_nerf  # noqa: F401
from mi_nerf.apps import viewer
from selenium import webdriver
from selenium.webdriver.chrome.service import Service

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("run")
p.add_argument("data")
p.add_argument("out")
p.add_argument("--width", type=int, default=900)
p.add_argument("--height", type=int, default=520)
args = p.parse_args()

with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
v = viewer.Viewer(args.run, data=args.data, port=port, max_width=512)
full = []
show = v._show
v._show = lambda client, image, is_full: (show(client, image, is_full), full.append(is_full))
options = webdriver.ChromeOptions()
for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", f"--window-size={args.width},{args.height}",
            "--use-angle=swiftshader", "--enable-unsafe-swiftshader"):
    options.add_argument(arg)
options.binary_location = shutil.which("chromium")
driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
try:
    driver.get(v.url)
    end = time.monotonic() + 120
    while not any(full) and time.monotonic() < end:
        time.sleep(0.1)
    time.sleep(2.0)
    driver.save_screenshot(args.out)
    print(f"{args.out}: {args.width}x{args.height}")
finally:
    driver.quit()
    v.stop()
