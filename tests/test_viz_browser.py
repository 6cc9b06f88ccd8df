"""The pages open in headless Chromium (Debian's ``chromium`` package, WebGL through SwiftShader)
without JavaScript errors, and draw: the screenshot shows the scene's points, not a blank page."""

import html
import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from fixtures_data import make_demo
from fixtures_models import CAMS, tiny_checkpoint
from PIL import Image

from act3d.data.store import DemoReader, DemoWriter
from act3d.viz.demo_sample import demo_sample
from act3d.viz.demo_viz import write_demo_viz
from act3d.viz.prediction import visualize_prediction

CHROMIUM = shutil.which("chromium")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium package (apt-get install chromium)")

FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader",  # software WebGL: no GPU needed
    "--virtual-time-budget=15000",  # run the page's timers (plotly draws asynchronously) before dumping
]

# Inserted first in <head>: records errors, then after load writes what it found into the DOM.
PROBE = """<script>
window.__errors = [];
window.addEventListener('error', function (e) { window.__errors.push(String(e.message)); });
window.addEventListener('unhandledrejection', function (e) { window.__errors.push('rejection: ' + e.reason); });
window.addEventListener('load', function () { setTimeout(function () {
  var fig = document.getElementById('figure');
  var out = document.createElement('pre');
  out.id = 'probe';
  out.style.cssText = 'position:fixed;left:0;top:0;width:1px;height:1px;overflow:hidden';  // no relayout
  out.textContent = JSON.stringify({
    errors: window.__errors,
    traces: fig && fig.data ? fig.data.length : -1,
    canvases: document.querySelectorAll('#figure canvas').length,
    text: document.body.innerText
  });
  document.body.appendChild(out);
}, 2000); });
</script>"""


def chromium(page: Path, *args: str) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory() as profile:
        cmd = [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args, page.resolve().as_uri()]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=180)


def open_page(page: Path, tmp: Path) -> tuple[dict, np.ndarray]:
    """Load ``page`` with :data:`PROBE` injected, in one Chromium run: (what the probe found, an
    800x600 screenshot as (600, 800, 3) uint8)."""
    probed = tmp / f"probed_{page.name}"
    probed.write_text(page.read_text().replace("<head>", "<head>" + PROBE, 1))
    shot = tmp / f"{page.stem}.png"
    r = chromium(probed, "--dump-dom", f"--screenshot={shot}", "--window-size=800,600", "--hide-scrollbars")
    m = re.search(r'<pre id="probe"[^>]*>(.*?)</pre>', r.stdout, re.S)
    assert m, f"probe did not run (rc {r.returncode}): {r.stderr[-2000:]}"
    assert shot.is_file(), f"no screenshot (rc {r.returncode}): {r.stderr[-2000:]}"
    found = json.loads(html.unescape(m.group(1)))
    return found, np.asarray(Image.open(shot).convert("RGB"))


def red_pixels(img: np.ndarray) -> int:
    """Pixels of the fixture's red box (220, 20, 20): only the WebGL scene draws them."""
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return int(np.sum((r > 170) & (g < 70) & (b < 70)))


@pytest.fixture(scope="module")
def pages(tmp_path_factory):
    from act3d.policy import Act3DPolicy

    root = tmp_path_factory.mktemp("browser")
    data = root / "demos.hdf5"
    with DemoWriter(data) as w:
        w.append(make_demo(size=64))
    policy = Act3DPolicy.from_checkpoint(tiny_checkpoint(root / "ckpt"))
    with DemoReader(data) as reader:
        sample = demo_sample(reader[0], 1, cameras=CAMS)
    scene = visualize_prediction(policy, sample.observation, root / "out", truth=sample.truth).html
    demo = write_demo_viz(data, 0, root / "demo").html
    return {"scene": scene, "demo": demo}


@pytest.mark.parametrize("name", ["scene", "demo"])
def test_page_opens_without_errors_and_draws(pages, tmp_path, name):
    found, img = open_page(pages[name], tmp_path)
    assert found["errors"] == []
    assert "WebGL is not supported" not in found["text"]
    assert found["canvases"] >= 1 and found["traces"] >= 5
    assert img.shape == (600, 800, 3)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50  # not one colour
    assert red_pixels(img) > 30, "the WebGL scene did not draw the point cloud"


def test_broken_page_is_caught(tmp_path):
    """The probe really sees errors and a failed plot (so a passing test means something)."""
    page = tmp_path / "broken.html"
    page.write_text("<html><head></head><body><div id='figure'></div>"
                    "<script>undefinedFunction();</script></body></html>")
    found, img = open_page(page, tmp_path)
    assert found["errors"] and "undefinedFunction" in found["errors"][0] and found["traces"] == -1
    assert red_pixels(img) == 0
