"""The viewer in a real headless browser: Debian's chromium driven by Playwright.

A real mouse click at the projected position of a source patch centre must show that patch's
forward soft map (row of A, normalised) on the target; a click on the target, the backward map;
the superposition mode must colour the target with the same rule as the Python figures.
Skipped when /usr/bin/chromium or the playwright package is missing (never downloads a browser).
"""
from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

CHROMIUM = Path("/usr/bin/chromium")
if not CHROMIUM.exists():
    pytest.skip(f"{CHROMIUM} not found (install the Debian package: apt-get install chromium)",
                allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api",
                               reason="playwright is not installed (pip install playwright)")
pytest.importorskip("plotly")

from softmaps.examples import example_pair  # noqa: E402
from softmaps.softmap import SoftMap, soft_map  # noqa: E402
from softmaps.viz import superpose, write_view_html  # noqa: E402

ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"


@pytest.fixture(scope="module")
def page_case(tmp_path_factory):
    d = tmp_path_factory.mktemp("browser")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        src, tgt = example_pair()
        sm = soft_map(src, tgt, 10)
    sm.save(d / "map.npz")
    html = write_view_html(sm, src, tgt, d / "view.html")
    sm = SoftMap.load(d / "map.npz")  # compare with what the file says
    with sync_api.sync_playwright() as pw:
        try:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        except Exception as exc:  # pragma: no cover - a broken browser install
            pytest.skip(f"chromium does not start: {str(exc).splitlines()[0]}")
        page = browser.new_page(viewport={"width": 1280, "height": 820})
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        requests = []
        page.on("request", lambda r: requests.append(r.url))
        page.goto(html.as_uri())
        page.wait_for_selector("body[data-softmaps-ready='1']", state="attached",
                               timeout=60000)
        yield dict(page=page, sm=sm, errors=errors, requests=requests)
        browser.close()


def _clicks(page) -> int:
    return int(page.evaluate("window.softmapsState.clicks"))


def _frontmost_centre(page, side: str, centres) -> tuple[int, dict]:
    """The patch whose centre vertex is nearest to the camera, and its page position."""
    pos = [page.evaluate(f"window.softmaps.project('{side}', {int(c)})") for c in centres]
    box = page.evaluate(f"(() => {{ const r = document.getElementById('plot')"
                        f".getBoundingClientRect(); return [r.left, r.top, r.right, r.bottom]; }})()")
    inside = [k for k, p in enumerate(pos)
              if box[0] < p["x"] < box[2] and box[1] < p["y"] < box[3]]
    k = min(inside, key=lambda k: pos[k]["depth"])
    return k, pos[k]


def _real_click(page, x: float, y: float, side: str) -> None:
    """Move (plotly picks on hover), wait for the hover pick, then press and release there."""
    n = _clicks(page)
    curve = 0 if side == "source" else 2
    page.evaluate("""() => { window.__hover = null;
        const gd = document.getElementById('plot');
        if (!window.__hoverHooked) { window.__hoverHooked = true;
          gd.on('plotly_hover', e => { window.__hover = e.points[0].curveNumber; }); } }""")
    for dx in (-2, -1, 0):
        page.mouse.move(x + dx, y)
        page.wait_for_timeout(100)
    page.wait_for_function(f"window.__hover === {curve}", timeout=60000, polling=100)
    page.evaluate("document.body.removeAttribute('data-softmaps-pick')")
    page.mouse.down()  # plotly reports the pick while the button is down ...
    page.wait_for_selector("body[data-softmaps-pick]", state="attached", timeout=60000)
    page.mouse.up()  # ... and the viewer acts when it comes up at the same place
    page.wait_for_selector(f"body[data-softmaps-clicks='{n + 1}']", state="attached",
                           timeout=60000)


def test_loads_offline_without_errors(page_case):
    assert not page_case["errors"]
    assert all(not re.match(r"https?://", u) for u in page_case["requests"]), \
        page_case["requests"]
    st = page_case["page"].evaluate("window.softmapsState")
    assert st["selectedPatch"] is None and st["intensity"] is None


def test_click_source_patch_shows_forward_map(page_case):
    page, sm = page_case["page"], page_case["sm"]
    patch, pos = _frontmost_centre(page, "source", sm.source_patches.centers)
    _real_click(page, pos["x"], pos["y"], "source")
    st = page.evaluate("window.softmapsState")
    assert st["selectedSide"] == "source" and st["direction"] == "forward"
    assert st["selectedVertex"] is not None
    assert st["selectedPatch"] == sm.source_patches.labels[st["selectedVertex"]]
    assert st["selectedPatch"] == patch  # the click landed on the patch aimed at
    fwd = sm.A[patch] / sm.A[patch].sum()
    assert np.allclose(st["distribution"], fwd, rtol=1e-12, atol=1e-15)
    expected = fwd[sm.target_patches.labels]
    assert np.allclose(st["intensity"], expected, rtol=1e-6, atol=1e-9)
    # What is drawn is that intensity (the target trace's own data).
    drawn = page.evaluate("Array.from(document.getElementById('plot').data[2].intensity)")
    assert np.allclose(drawn, expected, rtol=1e-6, atol=1e-9)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "browser-forward.png"))


def test_click_target_patch_shows_backward_map(page_case):
    page, sm = page_case["page"], page_case["sm"]
    patch, pos = _frontmost_centre(page, "target", sm.target_patches.centers)
    _real_click(page, pos["x"], pos["y"], "target")
    st = page.evaluate("window.softmapsState")
    assert st["selectedSide"] == "target" and st["direction"] == "backward"
    assert st["selectedPatch"] == patch
    bwd = sm.A[:, patch] / sm.A[:, patch].sum()
    assert np.allclose(st["distribution"], bwd, rtol=1e-12, atol=1e-15)
    assert np.allclose(st["intensity"], bwd[sm.source_patches.labels], rtol=1e-6, atol=1e-9)


def test_superposition_matches_python_rule(page_case):
    page, sm = page_case["page"], page_case["sm"]
    page.click("#superpose")  # the UI toggle
    page.wait_for_function("window.softmapsState.mode === 'superpose'")
    chosen = [1, 4, 7]
    for p in chosen:
        n = _clicks(page)
        page.evaluate(f"window.softmaps.select('source', {p})")
        page.wait_for_selector(f"body[data-softmaps-clicks='{n + 1}']", state="attached")
    st = page.evaluate("window.softmapsState")
    assert st["selectedPatches"] == chosen and st["intensity"] is None
    colours = page.evaluate("document.getElementById('plot').data[2].vertexcolor")
    got = np.array([[int(v) for v in re.findall(r"\d+", c)] for c in colours])
    want = np.round(255 * superpose(sm.forward[chosen], sm.target_patches.labels))
    assert np.abs(got - want).max() <= 1
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "browser-superpose.png"))
    # Clicking an already selected patch removes it; "clear" resets everything.
    page.evaluate("window.softmaps.select('source', 4)")
    page.wait_for_function("window.softmapsState.selectedPatches.length === 2")
    page.click("#clear")
    page.wait_for_function("window.softmapsState.selectedSide === null")

