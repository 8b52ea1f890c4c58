"""One name per number: the config defaults, the losses, PoseNet and the CLI defaults read robustcalib.constants."""

from __future__ import annotations

import inspect
import math

from robustcalib import constants as C
from robustcalib.cli import build_parser
from robustcalib.config import load_config
from robustcalib.evaluation import calibrate as cal
from robustcalib.losses.consistency import ConsistencyCriterion
from robustcalib.models.posenet import PoseNet


def test_values():
    assert C.ONE_DEGREE == math.pi / 180 and C.KITTI_INTENSITY_THRESHOLD == 30 / 255
    assert (C.MAX_TRANSLATION_M, C.MAX_ROTATION_DEG) == (0.10, 1.0)


def test_library_defaults_use_the_constants():
    cfg = load_config(None, [])
    assert cfg["data"]["intensity_threshold"] == C.KITTI_INTENSITY_THRESHOLD
    assert cfg["data"]["max_translation"] == C.MAX_TRANSLATION_M and cfg["data"]["max_rotation_deg"] == C.MAX_ROTATION_DEG
    assert cfg["model"]["posenet"]["rotation_scale"] == C.ONE_DEGREE
    assert inspect.signature(PoseNet).parameters["rotation_scale"].default == C.ONE_DEGREE
    crit = ConsistencyCriterion({"intensity": 1.0})
    assert crit.intensity_threshold == C.KITTI_INTENSITY_THRESHOLD
    assert crit.pose_scale == (C.MAX_TRANSLATION_M,) * 3 + (C.ONE_DEGREE,) * 3


def _defaults(command):
    parser = build_parser(command)
    return vars(parser.parse_args([command] + {"calibrate": ["rig.yaml"], "demo": []}[command]))


def test_cli_defaults_read_the_library():
    a = _defaults("calibrate")
    assert (a["threshold_cm"], a["threshold_deg"]) == (cal.CHECK_THRESHOLD_CM, cal.CHECK_THRESHOLD_DEG)
    d = _defaults("demo")
    assert d["max_translation_cm"] == C.MAX_TRANSLATION_M * 100 and d["max_rotation_deg"] == C.MAX_ROTATION_DEG
