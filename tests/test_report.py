"""report: a self-contained HTML page with the three overlays per frame and camera, histograms, intensities."""

from __future__ import annotations

import base64
import io
import re
import shutil
import subprocess

import numpy as np
import pytest
import torch
from PIL import Image

from robustcalib.data.frame import Camera, Frame
from robustcalib.evaluation.calibrate import MethodContext, add_ground_truth, calibrate_rig, read_result, write_result
from robustcalib.evaluation.report import write_report
from robustcalib.geometry.transforms import invert_np, pose_to_matrix, pose_to_matrix_np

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


def make_report(tmp_path):
    src = Src(invert_np(pose_to_matrix_np(FIX)) @ T_BASE)
    ctx = MethodContext(posenet=FixNet(), cfg={"data": {"image_size": list(SIZE), "max_points": None}})
    gt = {"left": T_BASE, "right": T_BASE}
    result = add_ground_truth(calibrate_rig(src, "learned", ctx), gt)
    write_result(tmp_path / "result.yaml", result)
    return write_report(tmp_path / "report.html", src, read_result(tmp_path / "result.yaml"), gt, frames=2,
                        intensity_threshold=0.2)


def test_report_contents(tmp_path):
    page = make_report(tmp_path).read_text()
    uris = re.findall(r'src="data:image/jpeg;base64,([^"]+)"', page)
    assert len(uris) == 2 * 2 * 3                                       # frames x cameras x (initial, corrected, GT)
    img = Image.open(io.BytesIO(base64.b64decode(uris[0])))
    assert img.size == (SIZE[1], SIZE[0])
    assert page.count("<svg") == 2 * 2 + 1                              # 2 error histograms per camera + intensities
    assert "threshold 0.2" in page and "http://" not in page.replace("http://www.w3.org/2000/svg", "")
    assert "5.00 &rarr; 0.00 cm, 1.000 &rarr; 0.000 deg" in page       # the 5 cm / 1 deg error the fake model fixes
    assert "miscalibrated" in page


def test_corrected_overlay_differs_from_initial(tmp_path):
    page = make_report(tmp_path).read_text()
    uris = re.findall(r'src="data:image/jpeg;base64,([^"]+)"', page)
    ini, cor, gt = (np.asarray(Image.open(io.BytesIO(base64.b64decode(u)))).astype(int) for u in uris[:3])
    assert np.abs(ini - cor).mean() > 1.0 and np.abs(cor - gt).mean() < 0.5 * np.abs(ini - gt).mean()


def test_a_correction_not_applied_shows_its_candidate(tmp_path):
    """A model limit above the fake model's 5 cm / 1 deg: the table says it was not applied, the overlay is labelled
    the candidate, and the error row compares the initial extrinsic kept with the truth."""
    src = Src(invert_np(pose_to_matrix_np(FIX)) @ T_BASE)
    ctx = MethodContext(posenet=FixNet(), cfg={"data": {"image_size": list(SIZE), "max_points": None}},
                        model_limit={"translation_cm": 6.0, "rotation_deg": 1.5})
    gt = {"left": T_BASE, "right": T_BASE}
    result = add_ground_truth(calibrate_rig(src, "learned", ctx), gt)
    assert result["cameras"]["left"]["status"] == "not_significant"
    page = write_report(tmp_path / "report.html", src, result, gt, frames=1).read_text()
    assert page.count("candidate (not applied)") == 2 + 1             # one overlay per camera + the legend
    assert "not applied (initial kept)" in page and "not_significant" in page
    assert "5.00 &rarr; 5.00 cm" in page                              # the kept initial extrinsic's error


@pytest.mark.slow
def test_report_renders_in_chromium(tmp_path):
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("chromium is not installed (apt-get install chromium)")
    page = make_report(tmp_path)
    shot = tmp_path / "shot.png"
    subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={shot}", "--window-size=1000,1400",
                    page.as_uri()], check=True, timeout=60, capture_output=True)
    img = np.asarray(Image.open(shot).convert("RGB"))
    assert img.shape[:2] == (1400, 1000) and img.std() > 10             # not a blank page
