"""evaluate: hand-checked numbers on a tiny case (a fake model with a known, constant correction)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from robustcalib.data.frame import Camera, Frame
from robustcalib.errors import RobustCalibError
from robustcalib.evaluation.evaluate import (PAPER_TABLE1, evaluate_model, format_evaluation, summarize_evaluation,
                                             write_csv, write_json)
from robustcalib.geometry.transforms import pose_to_matrix

T_BASE = np.array([[0, -1, 0, 0.0], [0, 0, -1, 0.1], [1, 0, 0, 0.3], [0, 0, 0, 1.0]])
SIZE = (48, 64)


class ConstantCorrection(torch.nn.Module):
    def __init__(self, pose):
        super().__init__()
        self.pose = torch.tensor(pose, dtype=torch.float32)

    def forward(self, pseudo_image, T_init):
        pose = self.pose.expand(len(T_init), 6)
        D = pose_to_matrix(pose)
        return {"pose": pose, "T_delta": D, "T_pred": D @ T_init}


class Source:
    def __init__(self, n, cameras=("cam",)):
        self.camera_names = list(cameras)
        self.n = n

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        rng = np.random.default_rng(i)
        pts = np.stack([rng.uniform(5, 20, 2000), rng.uniform(-6, 6, 2000), rng.uniform(-2, 2, 2000),
                        rng.uniform(0, 1, 2000)], 1).astype(np.float32)
        cams = {c: Camera(c, SIZE[1], SIZE[0], [[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]], T_BASE)
                for c in self.camera_names}
        imgs = {c: np.zeros(SIZE + (3,), np.uint8) for c in self.camera_names}
        return Frame(pts, imgs, cams, name=f"f{i}")


def test_hand_checked_tiny_case(tmp_path):
    # Two samples. Perturbations (m, rad): s1 = +5 cm x; s2 = +5 cm x, +2 cm z, 0.5 deg yaw.
    # The "model" always removes 5 cm of x. Error = C @ dT: translation t_C + t_dT, rotation of dT.
    #   initial:   s1 |t| = (5, 0, 0), s2 = (5, 0, 2), yaw 0 / 0.5  -> X 5, Y 0, Z 1 -> mean 2.000 cm
    #   corrected: s1 (0, 0, 0), s2 (0, 0, 2)                     -> X 0, Y 0, Z 1 -> mean 0.333 cm
    #   rotation both: yaw mean 0.25, roll = pitch = 0 -> mean 0.0833 deg
    #   success (<1 cm & <0.1 deg): initial 0 / 2, corrected 1 / 2
    perts = np.array([[0.05, 0, 0, 0, 0, 0], [0.05, 0, 0.02, 0, 0, np.radians(0.5)]])
    run = evaluate_model(ConstantCorrection([-0.05, 0, 0, 0, 0, 0]), Source(2), SIZE, perts, batch_size=1)
    s = summarize_evaluation(run)
    ini, cor = s["overall"]["initial"], s["overall"]["corrected"]
    assert ini["t_mean_cm"] == pytest.approx(2.0, abs=1e-6) and ini["t_x_cm"] == pytest.approx(5.0, abs=1e-6)
    assert cor["t_mean_cm"] == pytest.approx(1 / 3, abs=1e-4) and cor["t_x_cm"] == pytest.approx(0.0, abs=1e-4)
    assert cor["t_z_cm"] == pytest.approx(1.0, abs=1e-4)
    assert cor["r_yaw_deg"] == pytest.approx(0.25, abs=1e-4) and cor["r_mean_deg"] == pytest.approx(0.25 / 3, abs=1e-4)
    assert ini["success_1cm_0.1deg"] == 0.0 and cor["success_1cm_0.1deg"] == 0.5
    text = format_evaluation(s, compare=True)
    assert "| corrected (ours) | 0.333 | 0.000 | 0.000 | 1.000 | 0.083 |" in text
    assert "RobustCalib (reported in the paper, not measured by us) | 0.806 | 0.820" in text
    rows = list(csv.DictReader(open(write_csv(tmp_path / "f.csv", run))))
    assert len(rows) == 2 and float(rows[1]["pred_tz_cm"]) == pytest.approx(2.0, abs=1e-4)
    data = json.loads(write_json(tmp_path / "s.json", s).read_text())
    assert data["overall"]["corrected"]["n"] == 2


def test_per_camera_tables_and_skips():
    src = Source(2, cameras=("left", "right"))
    perts = np.zeros((4, 6))
    perts[:, 0] = [0.01, 0.02, 0.03, 0.04]           # pairs: (f0,left) (f0,right) (f1,left) (f1,right)
    s = summarize_evaluation(evaluate_model(ConstantCorrection([0.0] * 6), src, SIZE, perts))
    assert s["per_camera"]["left"]["initial"]["t_x_cm"] == pytest.approx(2.0, abs=1e-5)
    assert s["per_camera"]["right"]["initial"]["t_x_cm"] == pytest.approx(3.0, abs=1e-5)
    assert "Camera right" in format_evaluation(s)


def test_too_few_perturbations():
    with pytest.raises(RobustCalibError, match="1 rows for 2"):
        evaluate_model(ConstantCorrection([0.0] * 6), Source(2), SIZE, np.zeros((1, 6)))


def test_paper_table_is_table1():
    assert PAPER_TABLE1["RobustCalib"][:2] == (0.806, 0.820) and PAPER_TABLE1["LCCNet"][1] is None
