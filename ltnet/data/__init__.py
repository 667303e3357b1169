"""Stereo data: file formats, datasets, training transforms and synthetic pairs.

Sample format
-------------
Every dataset (real or synthetic) yields a dict; DataLoader's default collate batches it (a
leading B dimension on every tensor, ``name`` becomes a list)::

    left, right    (3, H, W) float32 RGB. In [0, 1] as the dataset reads them; ImageNet-normalised
                   ((x - mean) / std) after train_transform / eval_transform, whose last step
                   is Normalize.
    disp           (1, H, W) float32, left-view disparity in pixels, 0 where invalid.
    valid          (1, H, W) bool, True where disp is ground truth (e.g. KITTI: > 0, Middlebury:
                   finite, USVInland: > 0, i.e. a LiDAR return; dense datasets: all True).
    name           str, the sample's id (the left image's path under the dataset root).
  optional, where the data has them:
    disp_right, valid_right    the right view's, the same layout (published right ground truth,
                               exact synthetic, or added by RightViewGroundTruth = the left one
                               forward-warped with ltnet.ops.forward_warp(..., to="right")).
    nocc           (1, H, W) bool, the pixel is visible in the other view (Middlebury, ETH3D,
                   KITTI with nocc=True, synthetic; nocc_right for the right view).
    water          (1, H, W) bool, water surface (USVInland, from the segmentation PNGs).
    left_clean, right_clean    synthetic pair before its photometric step (clean=True).
    disp_low, valid_low, disp_right_low, valid_right_low
                   (1, H/4, W/4): the ground truth at 1/4 resolution by nearest resize, values in
                   full-resolution pixels (added by LowResGroundTruth in train_transform).

Datasets without ground truth (test splits) have no ``disp`` / ``valid``. Transforms never
modify a sample in place.

Modules: :mod:`~ltnet.data.formats` (PFM, KITTI, USVInland, Spring, Middlebury readers and
writers), :mod:`~ltnet.data.datasets` (SceneFlow, USVInland, Spring, KITTI, Middlebury2014,
ETH3D, ListFileDataset, build_dataset), :mod:`~ltnet.data.transforms`,
:mod:`~ltnet.data.synthetic` (a package: both synthetic generators, v2's ray-cast scenes in
:mod:`~ltnet.data.synthetic.scenes`). Calibration files (``calib.txt``) are read by
:mod:`ltnet.io.calibration`.
"""

from .datasets import (
    DATASETS,
    ETH3D,
    KITTI,
    ListFileDataset,
    Middlebury2014,
    SceneFlow,
    Spring,
    StereoDataset,
    StereoPair,
    USVInland,
    build_dataset,
    make_sample,
    make_usvinland_folds,
    water_mask_from_segmentation,
    write_usvinland_split_files,
)
from .formats import (
    DataFormatError,
    read_disparity,
    read_eth3d_disparity,
    read_image,
    read_kitti_disparity,
    read_middlebury_disparity,
    read_pfm,
    read_spring_disparity,
    read_usvinland_disparity,
    write_kitti_disparity,
    write_pfm,
    write_spring_disparity,
    write_usvinland_disparity,
)
from .synthetic import SyntheticConfig, SyntheticStereo, SyntheticStereoDataset
from .transforms import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    ColorJitter,
    Compose,
    FixedCrop,
    LowResGroundTruth,
    MaxDisparity,
    Normalize,
    RandomCrop,
    RandomOcclusion,
    RightViewGroundTruth,
    eval_transform,
    paper_train_transform,
    train_transform,
)

__all__ = [
    # formats
    "DataFormatError",
    "read_image",
    "read_pfm",
    "write_pfm",
    "read_disparity",
    "read_kitti_disparity",
    "write_kitti_disparity",
    "read_usvinland_disparity",
    "write_usvinland_disparity",
    "read_spring_disparity",
    "write_spring_disparity",
    "read_middlebury_disparity",
    "read_eth3d_disparity",
    # datasets
    "StereoPair",
    "StereoDataset",
    "SceneFlow",
    "USVInland",
    "Spring",
    "KITTI",
    "Middlebury2014",
    "ETH3D",
    "ListFileDataset",
    "make_sample",
    "make_usvinland_folds",
    "write_usvinland_split_files",
    "water_mask_from_segmentation",
    "DATASETS",
    "build_dataset",
    # transforms
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "Compose",
    "RightViewGroundTruth",
    "RandomCrop",
    "FixedCrop",
    "ColorJitter",
    "RandomOcclusion",
    "LowResGroundTruth",
    "MaxDisparity",
    "Normalize",
    "train_transform",
    "paper_train_transform",
    "eval_transform",
    # synthetic
    "SyntheticConfig",
    "SyntheticStereo",
    "SyntheticStereoDataset",
]
