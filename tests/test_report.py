"""report: a self-contained HTML page to judge the alignment from -- per camera the verdict in a sentence, the
per-axis correction with its 1-sigma, crops at native resolution that flip between the initial, corrected and true
extrinsic, the edge view, the drive's path -- and, in headless Chromium, a page that loads without a console error,
whose flip buttons change the image shown, and whose crops fit without scrolling sideways."""

from __future__ import annotations

import base64
import io
import os
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

sys.path.insert(0, str(Path(__file__).parent))
from toy_frames import T_GT, toy_frame  # noqa: E402
from robustcalib.data.frame import Camera, Frame, FrameList  # noqa: E402
from robustcalib.evaluation.calibrate import (MethodContext, add_ground_truth, calibrate_rig, read_result,  # noqa: E402
                                              write_result)
from robustcalib.evaluation.report import verdict, write_report  # noqa: E402
from robustcalib.geometry.perturbation import apply_perturbation  # noqa: E402
from robustcalib.geometry.transforms import invert_np, pose_to_matrix, pose_to_matrix_np  # noqa: E402

T_BASE = np.array([[0, -1, 0, 0.0], [0, 0, -1, 0.1], [1, 0, 0, 0.3], [0, 0, 0, 1.0]])
SIZE = (48, 64)
FIX = np.array([0.05, 0, 0, 0, 0, np.radians(1.0)])


class FixNet(torch.nn.Module):
    def forward(self, pseudo_image, T_init):
        pose = torch.tensor(FIX, dtype=torch.float32).expand(len(T_init), 6)
        D = pose_to_matrix(pose)
        return {"pose": pose, "T_delta": D, "T_pred": D @ T_init}


class Src:
    camera_names = ["left", "right"]

    def __init__(self, T):
        self.T = T

    def __len__(self):
        return 2

    def __getitem__(self, i):
        rng = np.random.default_rng(i)
        pts = np.stack([rng.uniform(5, 20, 2000), rng.uniform(-6, 6, 2000), rng.uniform(-2, 2, 2000),
                        rng.uniform(0, 1, 2000)], 1).astype(np.float32)
        cams = {c: Camera(c, SIZE[1], SIZE[0], [[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]], self.T) for c in self.camera_names}
        return Frame(pts, {c: np.full(SIZE + (3,), 90, np.uint8) for c in self.camera_names}, cams, name=f"f{i}")


def single_shot_report(tmp_path, model_limit=None):
    src = Src(invert_np(pose_to_matrix_np(FIX)) @ T_BASE)
    ctx = MethodContext(posenet=FixNet(), cfg={"data": {"image_size": list(SIZE), "max_points": None}},
                        model_limit=model_limit)
    gt = {"left": T_BASE, "right": T_BASE}
    result = add_ground_truth(calibrate_rig(src, "learned", ctx), gt)
    write_result(tmp_path / "result.yaml", result)
    return write_report(tmp_path / "report.html", src, read_result(tmp_path / "result.yaml"), gt, frames=2,
                        intensity_threshold=0.2)


def flips(page: str) -> list:
    """Per flip image: its variants' PNGs decoded, in button order."""
    out = []
    for tag in re.findall(r'<img class="flip"[^>]*>', page):
        uris = re.findall(r'data-v\d="data:image/png;base64,([^"]+)"', tag)
        out.append([np.asarray(Image.open(io.BytesIO(base64.b64decode(u)))).astype(int) for u in uris])
    return out


def test_single_shot_report(tmp_path):
    page = single_shot_report(tmp_path).read_text()
    assert "http://" not in page.replace("http://www.w3.org/2000/svg", "")       # self-contained
    assert "5.00 &rarr; 0.00 cm, 1.000 &rarr; 0.000 deg" in page                # the error the fake model fixes
    assert "Corrected (single shot)" in page and page.count("single-frame estimates") == 2  # histograms: single shot
    crops = flips(page)
    assert crops and all(len(v) == 3 for v in crops)                           # initial, corrected, truth
    ini, cor, gt = crops[0]
    assert ini.shape[:2] == cor.shape[:2] == SIZE                               # a tiny image: all of it, native
    assert np.abs(ini - cor).mean() > 1.0 and np.abs(cor - gt).mean() < 0.5 * np.abs(ini - gt).mean()


def test_a_correction_not_applied_reads_cannot_tell(tmp_path):
    """A model limit above the fake model's 5 cm / 1 deg: not applied, and the page says cannot tell with how far
    the candidate would move the extrinsic and what would settle it -- never that it looks fine."""
    page = single_shot_report(tmp_path, {"translation_cm": 6.0, "rotation_deg": 1.5}).read_text()
    assert "looks fine" not in page and "cannot tell" in page and "not_significant" in page
    assert "would move the extrinsic by 5.0 cm / 1.00 deg" in page and "What would settle it: a drive" in page
    assert "5.00 &rarr; 5.00 cm" in page                                        # the kept initial extrinsic's error
    assert "candidate (not applied)" in page


def test_joint_not_applied_says_cannot_tell_with_the_move():
    """The issue's kitti_raw case: a close candidate that the held-back frames did not confirm (t 3.9 < 4)."""
    e = {"status": "no_improvement", "reason": "held-back cost improvement is within 4 x its standard error",
         "applied": False, "frames_used": 7, "frames_prepared": 39,
         "heldout": {"t": 3.9, "fold_means": [1e-3, 2e-3, -1e-4]},
         "candidate_correction": {"translation_cm": [-5.95, 5.94, -7.51], "rotation_deg": [-0.35, 0.43, -0.84]},
         "uncertainty": {"sigma_cm": [3.0, 9.0, 8.0], "sigma_deg": [0.6, 0.3, 0.4]}}
    word, css, sentence = verdict(e)
    assert word == "cannot tell" and css != "ok" and "fine" not in sentence
    assert "would move it by 11.3 cm / 1.01 deg" in sentence and "7 independent views" in sentence
    assert "second drive" in sentence and "applying needs > 4" in sentence


@pytest.fixture(scope="module")
def drive_report(tmp_path_factory):
    """A toy drive (six views 2 m apart, with ego poses) decalibrated by 3.6 cm / 0.6 deg, jointly calibrated."""
    tmp = tmp_path_factory.mktemp("drive")
    T_init = apply_perturbation(T_GT, [0.03, -0.02, 0.0, 0.006, -0.005, 0.0])
    frames = []
    for s in range(6):
        f = toy_frame(s, width=160, height=112, n_points=3000)
        c = f.cameras["cam"]
        pose = np.eye(4)
        pose[:2, 3] = [2.0 * s, 0.1 * s * s]
        frames.append(Frame(f.points, f.images, {"cam": Camera("cam", c.width, c.height, c.K, T_init)}, f"d{s}",
                            ego_pose=pose))
    src = FrameList(frames)
    result = add_ground_truth(calibrate_rig(src, "joint", MethodContext()), {"cam": T_GT})
    return write_report(tmp / "report.html", src, result, {"cam": T_GT}, frames=2), result


def test_drive_report(drive_report):
    path, result = drive_report
    page = path.read_text()
    e = result["cameras"]["cam"]
    assert e["applied"] and "Corrected: over 6 independent views in 3 folds" in page
    assert "single-frame estimates" not in page.replace("the single-frame estimates are not shown", "")
    assert "green: frames the fit used" in page                                 # the drive's path
    assert "1-sigma (whisker)" in page and "right correction (blue tick)" in page
    crops = flips(page)
    assert len(crops) >= 2 * 2 and len(crops) % 2 == 0                          # 2 frames x crops x (overlay, edges)
    assert crops[0][0].shape[:2] == (112 // 2, 160 // 3)                          # a zoomed-in crop, native pixels
    ini, cor, gt = crops[1]                                                     # an edge view
    assert np.abs(ini - cor).mean() > 0.5 and np.abs(cor - gt).mean() < np.abs(ini - gt).mean()


def _browser():
    """A headless Chromium driven by selenium, or the reason there is none."""
    exe, drv = shutil.which("chromium") or "/usr/bin/chromium", shutil.which("chromedriver") or "/usr/bin/chromedriver"
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        return None, "selenium is not installed (pip install -e '.[test]')"
    if not (os.path.exists(exe) and os.path.exists(drv)):
        return None, "chromium / chromedriver are not installed (`make test` installs them: apt-get install chromium chromium-driver)"
    return (webdriver, Service, exe, drv), ""


def test_report_in_headless_chromium(drive_report, tmp_path):
    """The page loads with no console error, a flip button changes the image shown, and the crops are visible
    without scrolling sideways (a 1280 px wide window)."""
    tools, why = _browser()
    if tools is None:
        if os.environ.get("CI"):
            pytest.fail(why)
        pytest.skip(why)
    webdriver, Service, exe, drv = tools
    from selenium.webdriver.common.by import By

    opts = webdriver.ChromeOptions()
    opts.binary_location = exe
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1280,1000"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    browser = webdriver.Chrome(service=Service(drv), options=opts)
    try:
        browser.set_page_load_timeout(60)
        browser.get(drive_report[0].as_uri())
        errors = [m for m in browser.get_log("browser") if m["level"] == "SEVERE"]
        assert not errors, errors
        img = browser.find_elements(By.CSS_SELECTOR, "img.flip")[0]
        shown = img.get_attribute("src")
        assert shown == img.get_attribute("data-v1")                            # corrected by default
        browser.find_element(By.CSS_SELECTOR, "button.flipbtn[data-i='0']").click()
        assert img.get_attribute("src") == img.get_attribute("data-v0") != shown
        assert img.get_attribute("data-shown") == "0"
        browser.find_element(By.CSS_SELECTOR, "button.flipbtn[data-i='2']").click()
        assert img.get_attribute("src") == img.get_attribute("data-v2")         # the truth
        width = browser.execute_script("return document.documentElement.clientWidth")
        assert browser.execute_script("return document.documentElement.scrollWidth") <= width
        for crop in browser.find_elements(By.CSS_SELECTOR, "img.flip"):
            box = browser.execute_script("var r = arguments[0].getBoundingClientRect(); "
                                         "return [r.left, r.right, r.width, arguments[0].naturalWidth];", crop)
            assert box[0] >= 0 and box[1] <= width and box[2] > 0 and box[3] > 0
        assert not [m for m in browser.get_log("browser") if m["level"] == "SEVERE"]
    finally:
        browser.quit()
