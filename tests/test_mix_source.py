"""``data.source: mix`` (robustcalib.data.build.ConcatSource): parts with different cameras in one training set,
each frame paired with its own cameras only; per-epoch parts refreshed; bad specs named."""

import sys
from pathlib import Path

import numpy as np
import torch
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from conftest import shared_subdir  # noqa: E402
from test_augment import toy_frame  # noqa: E402
from robustcalib.config import load_config  # noqa: E402
from robustcalib.data.build import ConcatSource, build_dataset, build_source  # noqa: E402
from robustcalib.data.samples import CalibrationDataset  # noqa: E402
from robustcalib.errors import RobustCalibError  # noqa: E402


class Renamed:
    """toy frames whose one camera is called ``name``."""

    def __init__(self, name, n):
        self.name, self.n, self.camera_names = name, n, [name]

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        f = toy_frame()
        cam = f.cameras["cam"]
        import dataclasses

        return dataclasses.replace(f, images={self.name: f.images["cam"]},
                                   cameras={self.name: dataclasses.replace(cam, name=self.name)})


def test_each_frame_is_paired_with_its_own_cameras():
    src = ConcatSource([Renamed("cam", 2), Renamed("image_02", 3)])
    assert len(src) == 5 and src.camera_names == ["cam", "image_02"]
    ds = CalibrationDataset(src, image_size=(32, 48), max_points=300)
    assert ds.pairs == [(0, "cam"), (1, "cam"), (2, "image_02"), (3, "image_02"), (4, "image_02")]
    assert ds[3]["rgb"].shape == (3, 32, 48)
    only = CalibrationDataset(src, image_size=(32, 48), cameras=["image_02"])
    assert [c for _, c in only.pairs] == ["image_02"] * 3


def test_wrappers_keep_each_frames_cameras():
    from robustcalib.data.augment import HomographyRigSource
    from robustcalib.data.build import CachedSource, RepeatSource, SubsetSource

    mix = ConcatSource([Renamed("cam", 2), Renamed("image_02", 1)])
    for src, want in ((CachedSource(mix), ["cam", "cam", "image_02"]), (SubsetSource(mix, [2, 0]), ["image_02", "cam"]),
                      (RepeatSource(mix, 2), ["cam", "cam", "image_02"] * 2),
                      (HomographyRigSource(mix, 2.0), ["cam", "cam", "image_02"])):
        assert [c for _, c in CalibrationDataset(src, image_size=(32, 48)).pairs] == want, type(src).__name__


def test_mix_config_builds_parts_and_refreshes_homography_parts():
    cfg = load_config(None, ["data.source=mix", "data.image_size=[32,64]", "data.max_points=300",
                             "data.train={parts: [{source: simulator, n_frames: 2, render_scale: 0.1}, "
                             "{source: simulator, n_frames: 1, render_scale: 0.1, seed: 7, repeat: 2, "
                             "homography_deg: 5}]}"])
    ds = build_dataset(cfg, "train")
    assert len(ds) == 4 and [ds.source.varies_per_epoch(i) for i in range(4)] == [False, False, True, True]
    a, b = ds[0], ds[2]
    ds.set_epoch(1)
    assert np.array_equal(ds[0]["T_gt"], a["T_gt"])          # the simulated part: the same rig every epoch
    assert not np.allclose(ds[2]["T_gt"], b["T_gt"])         # the homography part: a new one


@pytest.mark.parametrize("train, match", [({}, "needs 'parts'"), ({"parts": []}, "needs 'parts'"),
                                          ({"parts": [{"n_frames": 2}]}, r"parts\[0\]"),
                                          ({"parts": [{"source": "mix"}]}, r"parts\[0\]"),
                                          ({"parts": [{"source": "simulator", "bogus": 1}]},
                                           r"data.train.parts\[0\].*unknown key")])
def test_bad_mix_specs(train, match):
    with pytest.raises(RobustCalibError, match=match):
        build_source({"source": "mix", "train": train}, "train")


def test_rig_path_takes_any_reader():
    root = shared_subdir("kitti_raw") / "2011_09_26"
    src = build_source({"source": "rig", "train": {"path": f"kitti-raw:{root}", "limit": 2}}, "train")
    assert len(src) == 2 and src.camera_names == ["image_02"]
    with pytest.raises(RobustCalibError, match="not found"):
        build_source({"source": "rig", "train": {"path": "kitti-raw:/nonexistent/x"}}, "train")


def test_a_camera_name_in_no_frame_is_an_error():
    with pytest.raises(RobustCalibError, match=r"data.cameras.*\['CAM_FRONTT'\]"):
        CalibrationDataset(ConcatSource([Renamed("cam", 1)]), image_size=(32, 48), cameras=["CAM_FRONTT"])


def test_color_jitter_is_seeded_and_leaves_the_cached_view_alone():
    from robustcalib.data.samples import CalibrationDataset

    src = Renamed("cam", 2)
    plain = CalibrationDataset(src, image_size=(32, 48), max_points=300)
    ds = CalibrationDataset(src, image_size=(32, 48), max_points=300, color_jitter=[0.4, 0.4, 0.4, 0.05])
    a, again = ds[0], ds[0]
    assert torch.equal(a["rgb"], again["rgb"]) and not torch.allclose(a["rgb"], plain[0]["rgb"])
    assert torch.equal(ds.view(0)["rgb"], plain.view(0)["rgb"])        # the cache holds the untouched image
    assert torch.equal(a["points"], plain[0]["points"]) and torch.equal(a["T_init"], plain[0]["T_init"])
    ds.set_epoch(1)
    assert not torch.allclose(ds[0]["rgb"], a["rgb"])
    with pytest.raises(RobustCalibError, match="color_jitter"):
        load_config(None, ["data.color_jitter=[0.4, 0.4]"])
    cfg = load_config(None, ["data.source=simulator", "data.image_size=[32,64]", "data.color_jitter=[0.3,0.3,0.3,0.02]",
                             "data.train={n_frames: 1, render_scale: 0.1}", "data.val={n_frames: 1, render_scale: 0.1}"])
    assert build_dataset(cfg, "train").color_jitter is not None and build_dataset(cfg, "val").color_jitter is None


def test_intensity_gamma_is_a_seeded_power_that_keeps_geometry_order_and_range():
    from robustcalib.data.samples import CalibrationDataset

    src = Renamed("cam", 2)
    plain = CalibrationDataset(src, image_size=(32, 48), max_points=300)
    ds = CalibrationDataset(src, image_size=(32, 48), max_points=300, intensity_gamma=[0.5, 2.5])
    a, p = ds[0], plain[0]
    assert torch.equal(a["points"], ds[0]["points"])                          # seeded: the same sample twice
    assert torch.equal(a["points"][:, :3], p["points"][:, :3]) and torch.equal(a["T_init"], p["T_init"])
    assert torch.equal(ds.view(0)["points"], plain.view(0)["points"])          # the cache keeps the raw scan
    i0, i1 = p["points"][:, 3].double(), a["points"][:, 3].double()
    inner = (i0 > 0.01) & (i0 < 0.99)
    g = torch.log(i1[inner]) / torch.log(i0[inner])                           # one power for the whole sample
    assert g.min() > 0.5 - 1e-3 and g.max() < 2.5 + 1e-3 and (g.max() - g.min()) < 1e-3 and abs(g.mean() - 1) > 1e-3
    assert bool((torch.diff(i1[torch.argsort(i0)]) >= 0).all())                # monotone: the order is kept
    assert i1.min() >= 0 and i1.max() <= 1
    ds.set_epoch(1)
    assert not torch.equal(ds[0]["points"][:, 3], a["points"][:, 3])          # a new power each epoch
    for bad in ("[0.5]", "[2.0, 0.5]", "[0, 1]", "true"):
        with pytest.raises(RobustCalibError, match="intensity_gamma"):
            load_config(None, [f"data.intensity_gamma={bad}"])
    cfg = load_config(None, ["data.source=simulator", "data.image_size=[32,64]", "data.intensity_gamma=[0.5,2]",
                             "data.train={n_frames: 1, render_scale: 0.1}", "data.val={n_frames: 1, render_scale: 0.1}"])
    assert build_dataset(cfg, "train").intensity_gamma == (0.5, 2.0) and build_dataset(cfg, "val").intensity_gamma is None


def test_sharpness_and_noise_are_seeded_image_only_and_in_range():
    from robustcalib.data.samples import CalibrationDataset

    src = Renamed("cam", 2)
    plain = CalibrationDataset(src, image_size=(32, 48), max_points=300)
    p = plain[0]
    assert torch.equal(CalibrationDataset(src, image_size=(32, 48), max_points=300, sharpness=[1, 1])[0]["rgb"], p["rgb"])

    def tv(img):  # total variation: smoothing lowers it, sharpening and noise raise it
        return float((img[:, 1:] - img[:, :-1]).abs().mean() + (img[:, :, 1:] - img[:, :, :-1]).abs().mean())

    soft = CalibrationDataset(src, image_size=(32, 48), max_points=300, sharpness=[0, 0])[0]["rgb"]
    sharp = CalibrationDataset(src, image_size=(32, 48), max_points=300, sharpness=[3, 3])[0]["rgb"]
    assert tv(soft) < tv(p["rgb"]) < tv(sharp)
    ds = CalibrationDataset(src, image_size=(32, 48), max_points=300, sharpness=[0, 2], noise_std=0.05)
    a = ds[0]
    assert torch.equal(a["rgb"], ds[0]["rgb"]) and not torch.allclose(a["rgb"], p["rgb"])      # seeded, and it acts
    assert a["rgb"].min() >= 0 and a["rgb"].max() <= 1 and a["rgb"].shape == p["rgb"].shape
    assert torch.equal(a["points"], p["points"]) and torch.equal(a["T_init"], p["T_init"])    # image only
    assert torch.equal(ds.view(0)["rgb"], plain.view(0)["rgb"])                               # the cache is untouched
    noisy = CalibrationDataset(src, image_size=(32, 48), max_points=300, noise_std=0.05)[0]["rgb"]
    assert 0 < float((noisy - p["rgb"]).std()) <= 0.05
    ds.set_epoch(1)
    assert not torch.equal(ds[0]["rgb"], a["rgb"])                                            # new draws each epoch
    for bad in ("data.sharpness=[2, 1]", "data.sharpness=[-1, 1]", "data.sharpness=[1]", "data.noise_std=0.9",
                "data.noise_std=true"):
        with pytest.raises(RobustCalibError, match=bad.split("=")[0]):
            load_config(None, [bad])
    cfg = load_config(None, ["data.source=simulator", "data.image_size=[32,64]", "data.sharpness=[0,2]",
                             "data.noise_std=0.03", "data.train={n_frames: 1, render_scale: 0.1}",
                             "data.val={n_frames: 1, render_scale: 0.1}"])
    train, val = build_dataset(cfg, "train"), build_dataset(cfg, "val")
    assert (train.sharpness, train.noise_std) == ((0.0, 2.0), 0.03) and (val.sharpness, val.noise_std) == (None, 0.0)


def test_mismatch_swaps_in_another_frames_image_and_flags_it():
    from robustcalib.data.samples import CalibrationDataset, collate_samples

    class Seeded(Renamed):  # a different image per frame
        def __getitem__(self, i):
            import dataclasses

            f = super().__getitem__(i)
            return dataclasses.replace(f, images={k: np.roll(v, 9 * i, axis=1) for k, v in f.images.items()})

    src = Seeded("cam", 6)
    plain = CalibrationDataset(src, image_size=(32, 48), max_points=300)
    ds = CalibrationDataset(src, image_size=(32, 48), max_points=300, mismatch=0.5)
    flags = [bool(ds[i]["image_matches"]) for i in range(len(ds))]
    assert 0 < sum(flags) < len(flags)                                   # some of each at a share of 1/2
    for i, ok in enumerate(flags):
        s, p = ds[i], plain[i]
        assert torch.equal(s["points"], p["points"]) and torch.equal(s["T_gt"], p["T_gt"])  # labels untouched
        others = [plain.view(j)["rgb"] for j in range(len(ds)) if j != i]
        assert torch.equal(s["rgb"], p["rgb"]) == ok
        assert ok or any(torch.equal(s["rgb"], o) for o in others)        # another frame's image, as it is
    batch = collate_samples([ds[i] for i in range(len(ds))])
    assert batch["image_matches"].tolist() == flags
    assert "image_matches" not in collate_samples([plain[0], plain[1]])  # off: no flag, the batch as before
    assert [bool(ds[i]["image_matches"]) for i in range(len(ds))] == flags  # seeded
    with pytest.raises(RobustCalibError, match="mismatch"):
        CalibrationDataset(src, image_size=(32, 48), mismatch=0.9)
    with pytest.raises(RobustCalibError, match="mismatch"):
        load_config(None, ["data.mismatch=0.8"])
    cfg = load_config(None, ["data.source=simulator", "data.image_size=[32,64]", "data.mismatch=0.2",
                             "data.train={n_frames: 2, render_scale: 0.1}", "data.val={n_frames: 1, render_scale: 0.1}"])
    assert build_dataset(cfg, "train").mismatch == 0.2 and build_dataset(cfg, "val").mismatch == 0.0
