"""Datasets of ltnet.data.datasets on their published layouts: the real SceneFlow and Middlebury
samples where we have them, small files in the exact formats otherwise."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from ltnet.data.datasets import (
    ETH3D,
    KITTI,
    ListFileDataset,
    Middlebury2014,
    SceneFlow,
    Spring,
    USVInland,
    build_dataset,
    make_usvinland_folds,
    write_usvinland_split_files,
)
from ltnet.data.formats import (
    DataFormatError,
    read_pfm,
    write_kitti_disparity,
    write_pfm,
    write_spring_disparity,
)

H, W = 8, 12  # size of the images the tests write


def _image(path: Path, seed: int = 0, size: tuple[int, int] = (H, W)) -> np.ndarray:
    path.parent.mkdir(parents=True, exist_ok=True)
    image = np.random.default_rng(seed).integers(0, 256, size + (3,), dtype=np.uint8)
    cv2.imwrite(str(path), image)
    return image


def _disp(seed: int = 0, size: tuple[int, int] = (H, W)) -> np.ndarray:
    return np.random.default_rng(seed).uniform(1, 20, size).astype(np.float32)


def _pfm(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_pfm(path, array)


def _check_sample(sample: dict, size: tuple[int, int] = (H, W), gt: bool = True) -> None:
    for key in ("left", "right"):
        assert sample[key].shape == (3,) + size and sample[key].dtype == torch.float32
        assert 0 <= sample[key].min() and sample[key].max() <= 1
    if gt:
        assert sample["disp"].shape == (1,) + size and sample["disp"].dtype == torch.float32
        assert sample["valid"].shape == (1,) + size and sample["valid"].dtype == torch.bool
        assert (sample["disp"][~sample["valid"]] == 0).all()
    else:
        assert "disp" not in sample and "valid" not in sample
    assert isinstance(sample["name"], str)


# -------------------------------------------------------------------------------------- SceneFlow


@pytest.fixture
def sceneflow_root(tmp_path: Path, samples: Path) -> Path:
    """The real FlyingThings3D sample frame placed in the published layout, plus tiny Driving and
    Monkaa frames merged into the same root."""
    root = tmp_path / "SceneFlow"
    frame = "A-0032-0006"
    ft = root / "FlyingThings3D"
    for view in ("left", "right"):
        target = ft / "frames_cleanpass" / "TRAIN" / "A" / "0032" / view / "0006.png"
        target.parent.mkdir(parents=True)
        shutil.copy(samples / "sceneflow" / "RGB_cleanpass" / view / f"{frame}.png", target)
        disp = ft / "disparity" / "TRAIN" / "A" / "0032" / view / "0006.pfm"
        disp.parent.mkdir(parents=True)
        shutil.copy(samples / "sceneflow" / "disparity" / view / f"{frame}.pfm", disp)
    # A test frame, a Driving frame and a Monkaa frame, tiny.
    tiny = {
        "FlyingThings3D": "TEST/B/0100/{}/0010",
        "Driving": "15mm_focallength/scene_forwards/fast/{}/0001",
        "Monkaa": "treeflight_x2/{}/0003",
    }
    for subset, rel in tiny.items():
        base = root / subset
        for view in ("left", "right"):
            _image(base / "frames_cleanpass" / (rel.format(view) + ".png"))
            _pfm(base / "disparity" / (rel.format(view) + ".pfm"), _disp())
    return root


class TestSceneFlow:
    def test_reads_the_real_frame_in_the_published_layout(self, sceneflow_root, samples):
        ds = SceneFlow(sceneflow_root, subset="flyingthings3d", render_pass="cleanpass")
        assert len(ds) == 1
        sample = ds[0]
        _check_sample(sample, (540, 960))
        expected = read_pfm(samples / "sceneflow" / "disparity" / "left" / "A-0032-0006.pfm")
        np.testing.assert_array_equal(sample["disp"][0].numpy(), expected)
        assert sample["valid"].all()
        assert sample["name"] == "FlyingThings3D/frames_cleanpass/TRAIN/A/0032/left/0006"

    def test_reads_the_published_right_disparity_on_request(self, sceneflow_root, samples):
        ds = SceneFlow(sceneflow_root, "flyingthings3d", render_pass="cleanpass", right_disparity=True)
        sample = ds[0]
        expected = read_pfm(samples / "sceneflow" / "disparity" / "right" / "A-0032-0006.pfm")
        np.testing.assert_array_equal(sample["disp_right"][0].numpy(), expected)

    def test_splits_and_subsets_by_the_published_folders(self, sceneflow_root):
        train = SceneFlow(sceneflow_root, render_pass="cleanpass")
        assert len(train) == 3  # FlyingThings TRAIN, Driving, Monkaa
        test = SceneFlow(sceneflow_root, split="test", render_pass="cleanpass")
        assert [p.name for p in test.pairs] == ["FlyingThings3D/frames_cleanpass/TEST/B/0100/left/0010"]
        assert len(SceneFlow(sceneflow_root, subset=["driving", "monkaa"], render_pass="cleanpass")) == 2
        monkaa = SceneFlow(sceneflow_root / "Monkaa", subset="monkaa", render_pass="cleanpass")
        assert monkaa.pairs[0].disp.name == "0003.pfm"

    def test_raises_naming_the_folder_when_the_pass_is_absent(self, sceneflow_root):
        with pytest.raises(FileNotFoundError, match="no frames_finalpass folder"):
            SceneFlow(sceneflow_root)

    def test_raises_naming_the_file_when_a_disparity_is_missing(self, sceneflow_root):
        (sceneflow_root / "Monkaa" / "disparity" / "treeflight_x2" / "left" / "0003.pfm").unlink()
        ds = SceneFlow(sceneflow_root, subset="monkaa", render_pass="cleanpass")
        with pytest.raises(FileNotFoundError, match="treeflight_x2/left/0003.pfm"):
            ds[0]

    def test_rejects_unknown_subset(self, sceneflow_root):
        with pytest.raises(ValueError, match="subset must be"):
            SceneFlow(sceneflow_root, subset="kitti")


# -------------------------------------------------------------------------------------- USVInland

USV_NAMES = [f"H05_1_{i:010d}" for i in range(0, 500, 50)]


@pytest.fixture
def usv_root(tmp_path: Path) -> Path:
    root = tmp_path / "USVInland" / "Stereo Matching"
    images = root / "Low_Res_640_320"
    for i, name in enumerate(USV_NAMES):
        _image(images / "Left_Img_Rectified" / f"{name}.jpg", i)
        _image(images / "Right_Img_Rectified" / f"{name}.jpg", i + 100)
        raw = np.zeros((H, W), np.uint8)
        raw[2:5, 3:9] = 51 * (i % 5 + 1)  # sparse LiDAR: the rest has no return
        (images / "Disp_Map").mkdir(exist_ok=True)
        cv2.imwrite(str(images / "Disp_Map" / f"{name}.png"), raw)
        seg = np.full((H, W, 3), (0, 0, 128), np.uint8)  # BGR: red channel 128 = not water
        seg[H // 2 :] = (128, 0, 0)  # red channel 0 = water (the bottom half)
        (root / "Segmentation" / "Left_Img_Rectified_Seg_gt").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / "Segmentation" / "Left_Img_Rectified_Seg_gt" / f"{name}.png"), seg)
    return root


class TestUsvInland:
    def test_reads_all_pairs_with_sparse_disparity_and_water(self, usv_root):
        ds = USVInland(usv_root)
        assert len(ds) == len(USV_NAMES)
        sample = ds[1]
        _check_sample(sample)
        assert sample["valid"].sum() == 3 * 6
        torch.testing.assert_close(sample["disp"][0, 2, 3], torch.tensor(102 / 255 * 50))
        assert sample["water"].shape == (1, H, W)
        assert sample["water"][0, H // 2 :].all() and not sample["water"][0, : H // 2].any()

    def test_accepts_the_low_res_folder_as_root(self, usv_root):
        assert len(USVInland(usv_root / "Low_Res_640_320", water=False)) == len(USV_NAMES)

    def test_reads_the_published_fold_files(self, usv_root, tmp_path):
        files = write_usvinland_split_files(usv_root, tmp_path / "filenames", seed=3)
        assert len(files) == 10
        vals = [USVInland(usv_root, "val", fold, tmp_path / "filenames") for fold in range(1, 6)]
        val_names = [p.name for ds in vals for p in ds.pairs]
        assert sorted(val_names) == sorted(f"Left_Img_Rectified/{n}" for n in USV_NAMES)
        train1 = USVInland(usv_root, "train", 1, tmp_path / "filenames")
        assert len(train1) == len(USV_NAMES) - len(vals[0])
        assert not {p.name for p in train1.pairs} & {p.name for p in vals[0].pairs}
        _check_sample(train1[0])

    def test_folds_are_disjoint_equal_and_seeded(self):
        names = [f"n{i}" for i in range(180)]
        folds = make_usvinland_folds(names, 5, seed=1)
        assert [len(f) for f in folds] == [36] * 5
        assert sorted(sum(folds, [])) == sorted(names)
        assert folds == make_usvinland_folds(names, 5, seed=1)
        assert folds != make_usvinland_folds(names, 5, seed=2)

    def test_raises_naming_the_missing_split_file(self, usv_root):
        with pytest.raises(FileNotFoundError, match="usvinland_val_2.txt"):
            USVInland(usv_root, "val", 2)

    def test_raises_naming_the_missing_segmentation(self, usv_root):
        (usv_root / "Segmentation" / "Left_Img_Rectified_Seg_gt" / f"{USV_NAMES[0]}.png").unlink()
        with pytest.raises(FileNotFoundError, match=f"{USV_NAMES[0]}.png"):
            USVInland(usv_root)[0]


# ----------------------------------------------------------------------------------------- Spring


class TestSpring:
    def test_reads_the_published_layout_at_image_resolution(self, tmp_path):
        scene = tmp_path / "spring" / "train" / "0001"
        for frame in ("0001", "0002"):
            _image(scene / "frame_left" / f"frame_left_{frame}.png")
            _image(scene / "frame_right" / f"frame_right_{frame}.png", 1)
            for view in ("left", "right"):
                full = np.repeat(np.repeat(_disp(), 2, 0), 2, 1)  # GT at 2x resolution
                full[0, 0] = np.nan
                (scene / f"disp1_{view}").mkdir(exist_ok=True)
                write_spring_disparity(scene / f"disp1_{view}" / f"disp1_{view}_{frame}.dsp5", full)
        ds = Spring(tmp_path / "spring", right_disparity=True)
        assert len(ds) == 2
        sample = ds[1]
        _check_sample(sample)
        np.testing.assert_allclose(sample["disp"][0, 1:, 1:].numpy(), _disp()[1:, 1:])
        assert not sample["valid"][0, 0, 0] and sample["valid_right"].shape == (1, H, W)
        assert sample["name"] == "train/0001/frame_left/frame_left_0002"

    def test_test_split_has_no_ground_truth(self, tmp_path):
        _image(tmp_path / "test" / "0004" / "frame_left" / "frame_left_0001.png")
        _image(tmp_path / "test" / "0004" / "frame_right" / "frame_right_0001.png")
        _check_sample(Spring(tmp_path, "test")[0], gt=False)


# ------------------------------------------------------------------------------------------ KITTI


@pytest.mark.parametrize(
    "year,dirs",
    [
        (2012, ("colored_0", "colored_1", "disp_occ", "disp_noc")),
        (2015, ("image_2", "image_3", "disp_occ_0", "disp_noc_0")),
    ],
)
def test_kitti_reads_the_published_layout(tmp_path, year, dirs):
    left, right, occ, noc = dirs
    base = tmp_path / "training"
    for index in range(3):
        name = f"{index:06d}_10.png"
        _image(base / left / name, index)
        _image(base / right / name, index + 10)
        _image(base / left / f"{index:06d}_11.png")  # the next frame, no ground truth: skipped
        disp = _disp(index)
        valid = np.random.default_rng(index).random((H, W)) > 0.4
        for folder, mask in ((occ, valid), (noc, valid & (np.arange(W) > 3))):
            (base / folder).mkdir(exist_ok=True)
            write_kitti_disparity(base / folder / name, disp, mask)
    ds = KITTI(tmp_path, year=year, nocc=True)
    assert len(ds) == 3
    sample = ds[2]
    _check_sample(sample)
    valid = np.random.default_rng(2).random((H, W)) > 0.4
    np.testing.assert_array_equal(sample["valid"][0].numpy(), valid)
    np.testing.assert_allclose(sample["disp"][0].numpy()[valid], _disp(2)[valid], atol=1 / 512)
    np.testing.assert_array_equal(sample["nocc"][0].numpy(), valid & (np.arange(W) > 3))
    assert build_dataset(f"kitti{year}", root=tmp_path, nocc=True).pairs == ds.pairs


# ----------------------------------------------------------------------------- Middlebury, ETH3D


class TestMiddlebury2014:
    def test_reads_the_real_motorcycle_scene(self, samples):
        ds = Middlebury2014(samples / "middlebury2014", split="trainingQ", right_disparity=True)
        assert len(ds) == 1
        sample = ds[0]
        _check_sample(sample, (497, 741))
        assert 0.9 < sample["valid"].float().mean() < 1.0
        assert sample["nocc"].dtype == torch.bool and sample["nocc"].float().mean() > 0.7
        # Non-occluded pixels have ground truth.
        assert sample["valid"][sample["nocc"]].all()
        assert sample["disp_right"].shape == (1, 497, 741)
        assert ds.calib(0)["ndisp"] == 70
        assert sample["name"] == "trainingQ/Motorcycle/im0"

    def test_scene_folder_without_ground_truth_gives_no_disp(self, tmp_path):
        _image(tmp_path / "testQ" / "Australia" / "im0.png")
        _image(tmp_path / "testQ" / "Australia" / "im1.png")
        _check_sample(Middlebury2014(tmp_path, split="testQ")[0], gt=False)


def test_eth3d_reads_ground_truth_from_the_gt_folder(tmp_path):
    scene = tmp_path / "two_view_training" / "delivery_area_1l"
    grey = np.random.default_rng(0).integers(0, 256, (H, W), dtype=np.uint8)
    scene.mkdir(parents=True)
    cv2.imwrite(str(scene / "im0.png"), grey)
    cv2.imwrite(str(scene / "im1.png"), grey)
    disp = _disp()
    disp[0, :3] = np.inf
    _pfm(tmp_path / "two_view_training_gt" / "delivery_area_1l" / "disp0GT.pfm", disp)
    mask = np.full((H, W), 255, np.uint8)
    mask[:, :2] = 128
    cv2.imwrite(str(tmp_path / "two_view_training_gt" / "delivery_area_1l" / "mask0nocc.png"), mask)
    sample = ETH3D(tmp_path)[0]
    _check_sample(sample)
    torch.testing.assert_close(sample["left"][0], sample["left"][2])  # grey -> RGB
    assert not sample["valid"][0, 0, :3].any() and sample["valid"][0, 1:].all()
    assert not sample["nocc"][0, :, :2].any() and sample["nocc"][0, :, 2:].all()


# -------------------------------------------------------------------------------------- list file


class TestListFileDataset:
    def test_reads_pfm_and_png_disparity_relative_to_root(self, tmp_path):
        _image(tmp_path / "a" / "l.png")
        _image(tmp_path / "a" / "r.png", 1)
        _pfm(tmp_path / "a" / "d.pfm", _disp())
        write_kitti_disparity(tmp_path / "a" / "d.png", _disp())
        lines = "# left right disparity\na/l.png a/r.png a/d.pfm\n\na/l.png a/r.png a/d.png\n"
        (tmp_path / "list.txt").write_text(lines)
        ds = ListFileDataset(tmp_path, tmp_path / "list.txt")
        assert len(ds) == 2
        first, second = ds[0], ds[1]
        _check_sample(first)
        np.testing.assert_array_equal(first["disp"][0].numpy(), _disp())
        np.testing.assert_allclose(second["disp"][0].numpy(), _disp(), atol=1 / 512)
        assert first["name"] == "a/l"

    def test_without_disparity_gives_images_only(self, tmp_path):
        _image(tmp_path / "l.png")
        _image(tmp_path / "r.png")
        (tmp_path / "list.txt").write_text("l.png r.png\n")
        _check_sample(build_dataset("list", root=tmp_path, list_file=tmp_path / "list.txt")[0], gt=False)

    def test_raises_naming_file_and_line_on_a_bad_line(self, tmp_path):
        (tmp_path / "list.txt").write_text("l.png r.png d.pfm\nonly_one\n")
        with pytest.raises(DataFormatError, match=r"list.txt:2: expected 'left right \[disparity\]'"):
            ListFileDataset(tmp_path, tmp_path / "list.txt")

    def test_raises_when_lines_mix_with_and_without_disparity(self, tmp_path):
        (tmp_path / "list.txt").write_text("l.png r.png d.pfm\nl.png r.png\n")
        with pytest.raises(DataFormatError, match="list.txt:2: 2 fields"):
            ListFileDataset(tmp_path, tmp_path / "list.txt")

    def test_raises_naming_a_missing_image(self, tmp_path):
        _image(tmp_path / "l.png")
        (tmp_path / "list.txt").write_text("l.png gone.png\n")
        with pytest.raises(FileNotFoundError, match="gone.png"):
            ListFileDataset(tmp_path, tmp_path / "list.txt")[0]

    def test_raises_naming_the_sample_when_sizes_differ(self, tmp_path):
        _image(tmp_path / "l.png")
        _image(tmp_path / "r.png", size=(H, W + 2))
        (tmp_path / "list.txt").write_text("l.png r.png\n")
        with pytest.raises(DataFormatError, match=r"l.png.*right image is \(8, 14\)"):
            ListFileDataset(tmp_path, tmp_path / "list.txt")[0]


# ---------------------------------------------------------------------------------------- factory


def test_build_dataset_rejects_unknown_names():
    with pytest.raises(ValueError, match="unknown dataset 'kitty'.*'kitti2015'"):
        build_dataset("kitty", root=".")


def test_build_dataset_normalises_names(usv_root):
    assert len(build_dataset("USV-Inland", root=usv_root, water=False)) == len(USV_NAMES)


def test_index_out_of_range_raises_index_error(usv_root):
    ds = USVInland(usv_root)
    with pytest.raises(IndexError, match="out of range"):
        ds[len(ds)]


def test_default_collate_batches_samples(usv_root):
    batch = next(iter(DataLoader(USVInland(usv_root), batch_size=4)))
    assert batch["left"].shape == (4, 3, H, W)
    assert batch["water"].shape == (4, 1, H, W) and batch["water"].dtype == torch.bool
    assert len(batch["name"]) == 4
