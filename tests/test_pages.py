"""Every Meshcat page the tools save with --html opens framed on the scene.

Each page is made with the cheapest settings that still make it, opened in
headless Chromium (software WebGL) and screenshot; the middle of the view must
show the page's own colours (the opponent's targets, the servos, the
calibration markers) in amounts that Meshcat's default far camera, where the
scene fills a twentieth of the view, does not reach (test_unframed_page_fails).
"""

import os
import shutil
import signal
import subprocess

import numpy as np
import pytest
from matplotlib.image import imread

from shunjun_drake import scene
from shunjun_drake.cli import main

CHROMIUM = shutil.which("chromium")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="no `chromium` to open the Meshcat pages in (apt-get install chromium)")

#: Colours a page is checked for (rgb; "servo" is the servos' black, told by darkness).
#: "measured" and "predicted" are calibration/report.py's markers.
COLOURS = {**{kind: rgba[:3] for kind, rgba in scene.TARGET_RGBA.items()},
           "measured": scene.MARKER_GREEN[:3], "predicted": (0.1, 0.3, 0.9)}
WINDOW = (1024, 768)


def plan_page(tmp_path):
    assert main(["plan", "--technique", "men", "--html", str(tmp_path / "plan.html")]) == 0
    return tmp_path / "plan.html"


def perceive_page(tmp_path):
    assert main(["perceive", "snapshot", "-o", str(tmp_path / "s.png"), "--html",
                 str(tmp_path / "perceive.html")]) == 0
    return tmp_path / "perceive.html"


def calibrate_page(tmp_path):
    samples = tmp_path / "samples.jsonl"
    assert main(["calibrate", "synth", "-o", str(samples), "-n", "20"]) == 0
    assert main(["calibrate", "solve", str(samples), "-o", str(tmp_path / "c.yaml"), "--folds", "0",
                 "--html", str(tmp_path / "calibrate.html")]) == 0
    return tmp_path / "calibrate.html"


def demo_page(tmp_path):
    assert main(["demo", "--poses", "12", "--techniques", "men", "--out", str(tmp_path),
                 "--html", str(tmp_path / "demo.html")]) == 0
    return tmp_path / "demo.html"


# (make the page, colours that must be in the middle of the view, pixels of each at least).
# Framed, each colour covers 2.5 times its minimum or more; from the default camera
# at most a third of it (plan: men 144, kote 94, do 236, servo 362 px against 800;
# perceive: 56 of 300; calibrate: 4 of 60).
PAGES = {
    "plan": (plan_page, ("men", "kote", "do", "servo"), 800),
    "perceive": (perceive_page, ("men", "kote", "do"), 300),
    "calibrate": (calibrate_page, ("measured", "predicted"), 60),
    "demo": (demo_page, ("men", "kote", "do", "servo"), 800),
}


def screenshot(page, profile) -> np.ndarray:
    """(768, 1024, 3) floats in [0, 1]: `page` in headless Chromium after 15 s of virtual time."""
    png = page.with_suffix(".png")
    cmd = [CHROMIUM, "--headless=new", "--no-sandbox", "--use-gl=swiftshader",
           "--enable-unsafe-swiftshader", f"--user-data-dir={profile}", f"--screenshot={png}",
           "--window-size={},{}".format(*WINDOW), "--virtual-time-budget=15000", page.as_uri()]
    for attempt in range(2):  # on a loaded machine a headless Chromium now and then never returns
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                start_new_session=True)
        try:
            _, err = proc.communicate(timeout=120)
            break
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            if attempt:
                raise
    assert proc.returncode == 0 and png.is_file(), err.decode(errors="replace")[-2000:]
    return imread(png)[..., :3]


def colour_pixels(rgb: np.ndarray) -> dict[str, int]:
    """Pixels of each of COLOURS (and "servo") in the middle 60 % of the view.

    A pixel has a colour when it points the colour's way (shading scales it) and
    is not much darker; servo black is anything darker than the darkest background.
    """
    h, w, _ = rgb.shape
    mid = rgb[h // 5: 4 * h // 5, w // 5: 4 * w // 5].reshape(-1, 3).astype(float)
    norm = np.linalg.norm(mid, axis=1) + 1e-9
    counts = {}
    for name, colour in COLOURS.items():
        c = np.asarray(colour) / np.linalg.norm(colour)
        counts[name] = int(((mid @ c / norm > 0.97) & (norm > 0.3 * np.linalg.norm(colour))).sum())
    counts["servo"] = int((mid.max(axis=1) < 0.2).sum())
    return counts


def shortfalls(rgb: np.ndarray, colours, min_px: int) -> list[str]:
    """What the screenshot lacks to show the scene framed ([] when nothing)."""
    out = []
    distinct = len(np.unique((rgb.reshape(-1, 3) * 31).round().astype(int), axis=0))
    if distinct < 200:  # one flat colour, or little more than the background and grid
        out.append(f"only {distinct} distinct colours")
    counts = colour_pixels(rgb)
    out += [f"{name}: {counts[name]} px in the middle of the view, want >= {min_px}"
            for name in colours if counts[name] < min_px]
    return out


@pytest.mark.parametrize("name", [pytest.param(name, marks=pytest.mark.slow) if name == "demo"
                                  else name for name in PAGES])
def test_page_opens_framed_on_the_scene(name, tmp_path):
    """The demo is slow: its page needs a whole (short) demo, about 13 s."""
    make, colours, min_px = PAGES[name]
    rgb = screenshot(make(tmp_path), tmp_path / "profile")
    assert rgb.shape == (WINDOW[1], WINDOW[0], 3)
    assert shortfalls(rgb, colours, min_px) == []


def test_unframed_page_fails(tmp_path, monkeypatch):
    """The check tells: the plan page from Meshcat's default camera does not pass."""
    monkeypatch.setattr("shunjun_drake.cli.plan.frame_scene", lambda meshcat, **_: None)
    make, colours, min_px = PAGES["plan"]
    rgb = screenshot(make(tmp_path), tmp_path / "profile")
    assert len(shortfalls(rgb, colours, min_px)) == len(colours)  # every colour falls short
