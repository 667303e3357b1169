"""ltnet.io.pairs: reading a stereo pair, pairing the files of two folders."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from ltnet.data.formats import DataFormatError
from ltnet.io.pairs import (
    ImagePair,
    UnpairedImageWarning,
    check_pairs,
    find_pairs,
    pair_folders,
    read_pair,
    read_pair_list,
)

H, W = 12, 20


def _write(path: Path, seed: int = 0, size: tuple[int, int] = (H, W)) -> np.ndarray:
    path.parent.mkdir(parents=True, exist_ok=True)
    image = np.random.default_rng(seed).integers(0, 256, (*size, 3), dtype=np.uint8)
    assert cv2.imwrite(str(path), image)
    return image


@pytest.fixture
def folders(tmp_path) -> tuple[Path, Path]:
    left, right = tmp_path / "left", tmp_path / "right"
    left.mkdir()
    right.mkdir()
    return left, right


class TestReadPair:
    def test_reads_both_images_as_float_rgb(self, tmp_path):
        bgr = _write(tmp_path / "l.png", seed=1)
        _write(tmp_path / "r.png", seed=2)
        left, right = read_pair(tmp_path / "l.png", tmp_path / "r.png")
        assert left.shape == right.shape == (H, W, 3) and left.dtype == np.float32
        np.testing.assert_allclose(left, bgr[..., ::-1] / 255.0, atol=1e-7)

    def test_raises_naming_both_files_when_sizes_differ(self, tmp_path):
        _write(tmp_path / "l.png")
        _write(tmp_path / "r.png", size=(H, W + 1))
        with pytest.raises(ValueError, match=r"same shape, got .*l.png 20 x 12 and .*r.png 21 x 12"):
            read_pair(tmp_path / "l.png", tmp_path / "r.png")

    def test_raises_naming_a_missing_or_broken_file(self, tmp_path):
        _write(tmp_path / "l.png")
        with pytest.raises(FileNotFoundError, match="r.png"):
            read_pair(tmp_path / "l.png", tmp_path / "r.png")
        (tmp_path / "r.png").write_bytes(b"not a png")
        with pytest.raises(DataFormatError, match="r.png"):
            read_pair(tmp_path / "l.png", tmp_path / "r.png")


class TestPairFolders:
    def test_pairs_same_named_images_in_name_order(self, folders):
        left, right = folders
        for name in ("b.png", "a.jpg", "C.PNG"):
            _write(left / name)
            _write(right / name)
        assert pair_folders(left, right) == [
            ImagePair("C", left / "C.PNG", right / "C.PNG"),
            ImagePair("a", left / "a.jpg", right / "a.jpg"),
            ImagePair("b", left / "b.png", right / "b.png"),
        ]

    def test_leaves_out_unpartnered_images_other_files_and_subfolders(self, folders):
        left, right = folders
        _write(left / "a.png")
        _write(right / "a.png")
        _write(left / "lonely.png")
        (left / "notes.txt").write_text("x")
        (right / "notes.txt").write_text("x")
        _write(left / "sub" / "a.png")
        _write(right / "sub" / "a.png")
        with pytest.warns(UnpairedImageWarning, match=r"1 image in .* without a partner, skipped: .*lonely.png"):
            assert [pair.name for pair in pair_folders(left, right)] == ["a"]

    def test_warns_naming_each_unpaired_image_of_either_folder(self, folders):
        left, right = folders
        for name in ("a.png", "b.png"):
            _write(left / name)
        for name in ("a.png", "c.png"):
            _write(right / name)
        with pytest.warns(UnpairedImageWarning) as caught:
            pairs = pair_folders(left, right)
        assert [pair.name for pair in pairs] == ["a"]
        (warning,) = caught
        assert str(warning.message) == (
            f"pair_folders: 2 images in {left} and {right} without a partner, skipped: "
            f"{left / 'b.png'} (no {right / 'b.png'}), {right / 'c.png'} (no {left / 'c.png'})"
        )

    def test_names_the_first_five_unpaired_images_and_counts_the_rest(self, folders):
        left, right = folders
        _write(left / "a.png")
        _write(right / "a.png")
        for index in range(7):
            _write(left / f"x{index}.png")
        with pytest.warns(UnpairedImageWarning, match=r"7 images .*x4.png \(no .*x4.png\) and 2 more$"):
            pair_folders(left, right)

    def test_accepts_str_paths(self, folders):
        left, right = folders
        _write(left / "a.png")
        _write(right / "a.png")
        (pair,) = pair_folders(str(left), str(right))
        assert pair.left == left / "a.png" and isinstance(pair.left, Path)

    def test_raises_when_no_names_match(self, folders):
        left, right = folders
        _write(left / "a.png")
        _write(right / "b.png")
        with pytest.raises(ValueError, match="pair_folders: no same-named images in .*left and .*right"):
            pair_folders(left, right)

    def test_raises_on_empty_folders(self, folders):
        with pytest.raises(ValueError, match="no same-named images"):
            pair_folders(*folders)

    @pytest.mark.parametrize("spelling", ["same", "dot-dot", "symlink"])
    def test_raises_when_given_the_same_folder_twice(self, folders, spelling):
        left, _ = folders
        _write(left / "a.png")
        other = {
            "same": left,
            "dot-dot": left / ".." / left.name,
            "symlink": left.parent / "link",
        }[spelling]
        if spelling == "symlink":
            other.symlink_to(left, target_is_directory=True)
        with pytest.raises(ValueError, match="left_dir and right_dir are the same folder .*paired with itself"):
            pair_folders(left, other)

    def test_raises_when_two_left_images_share_a_stem(self, folders):
        left, right = folders
        for name in ("a.png", "a.jpg"):
            _write(left / name)
            _write(right / name)
        with pytest.raises(ValueError, match="several images share the name 'a'; their outputs would clash"):
            pair_folders(left, right)

    def test_raises_naming_a_missing_folder_or_a_file(self, folders, tmp_path):
        left, _ = folders
        with pytest.raises(NotADirectoryError, match="pair_folders: right_dir does not exist: .*nope"):
            pair_folders(left, tmp_path / "nope")
        (tmp_path / "file.png").write_bytes(b"")
        with pytest.raises(NotADirectoryError, match="pair_folders: left_dir is not a folder: .*file.png"):
            pair_folders(tmp_path / "file.png", left)


class TestCheckPairs:
    def test_returns_the_pairs_as_a_list(self, tmp_path):
        pairs = (ImagePair("a", tmp_path / "l", tmp_path / "r"),)
        assert check_pairs(pairs, "here") == list(pairs)

    def test_raises_when_empty(self):
        with pytest.raises(ValueError, match="no pairs in here"):
            check_pairs([], "here")

    def test_raises_when_a_pair_is_not_an_image_pair(self, tmp_path):
        with pytest.raises(TypeError, match="here: pairs must be ImagePair objects, got tuple"):
            check_pairs([(tmp_path / "l", tmp_path / "r")], "here")

    def test_raises_on_a_repeated_name(self, tmp_path):
        pair = ImagePair("x", tmp_path / "l", tmp_path / "r")
        with pytest.raises(ValueError, match="share the name 'x'"):
            check_pairs([pair, pair], "here")


class TestFindPairs:
    @pytest.mark.parametrize(
        "left_name, right_name",
        [("desk_left.png", "desk_right.png"), ("desk_L.jpg", "desk_R.jpg"), ("left_desk.png", "right_desk.png")],
    )
    def test_one_folder_of_named_files(self, tmp_path, left_name, right_name):
        _write(tmp_path / left_name, 1)
        _write(tmp_path / right_name, 2)
        _write(tmp_path / "notes.png", 3)  # no partner: not a pair, and named
        with pytest.warns(
            UnpairedImageWarning, match=r"find_pairs: 1 image in .* without a partner, skipped: notes.png$"
        ):
            (pair,) = find_pairs(tmp_path)
        assert pair == ImagePair("desk", tmp_path / left_name, tmp_path / right_name)

    def test_a_middlebury_scene_with_one_view_is_named(self, tmp_path):
        _write(tmp_path / "Motorcycle" / "im0.png")
        _write(tmp_path / "Motorcycle" / "im1.png")
        _write(tmp_path / "Piano" / "im0.png")
        with pytest.warns(UnpairedImageWarning, match=r"skipped: Piano/im0.png \(no im1\)$"):
            assert [pair.name for pair in find_pairs(tmp_path)] == ["Motorcycle"]

    def test_the_oakd_folder_pairs_every_image_without_a_word(self, oakd_dir):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("error", UnpairedImageWarning)
            pairs = find_pairs(oakd_dir)
        assert len(pairs) == 12 and {pair.left.name for pair in pairs} == {
            path.name for path in oakd_dir.glob("*_left.png")
        }

    def test_kitti_image_2_and_image_3(self, tmp_path):
        for view in ("image_2", "image_3"):
            for frame in ("000000_10", "000001_10"):
                _write(tmp_path / view / f"{frame}.png")
        pairs = find_pairs(tmp_path)
        assert [p.name for p in pairs] == ["000000_10", "000001_10"]
        assert pairs[0].right == tmp_path / "image_3" / "000000_10.png"

    def test_middlebury_scene_folders(self, tmp_path):
        for scene in ("Motorcycle-perfect", "Piano-perfect"):
            _write(tmp_path / scene / "im0.png")
            _write(tmp_path / scene / "im1.png")
        (tmp_path / "calib_only").mkdir()
        pairs = find_pairs(tmp_path)
        assert [(p.name, p.left.name, p.right.name) for p in pairs] == [
            ("Motorcycle-perfect", "im0.png", "im1.png"),
            ("Piano-perfect", "im0.png", "im1.png"),
        ]

    def test_no_pairs_and_ambiguous_layouts_are_errors(self, tmp_path):
        _write(tmp_path / "a.png")
        with pytest.raises(ValueError, match="no stereo pairs found.*x_left/x_right"):
            find_pairs(tmp_path)
        _write(tmp_path / "a_left.png")
        _write(tmp_path / "a_right.png")
        _write(tmp_path / "left_b.png")
        _write(tmp_path / "right_b.png")
        with pytest.raises(ValueError, match="several layouts.*--pairs"):
            find_pairs(tmp_path)
        with pytest.raises(NotADirectoryError, match="folder does not exist"):
            find_pairs(tmp_path / "nope")


class TestReadPairList:
    def test_relative_and_absolute_paths_comments_and_clashing_stems(self, tmp_path):
        for name in ("a/x.png", "a/y.png", "b/x.png", "b/y.png"):
            _write(tmp_path / name)
        listing = tmp_path / "pairs.txt"
        listing.write_text(f"# left right\na/x.png a/y.png\n\n{tmp_path / 'b/x.png'} b/y.png\n")
        pairs = read_pair_list(listing)
        assert [p.name for p in pairs] == ["a_x", "b_x"]
        assert pairs[1].left == tmp_path / "b/x.png" and pairs[1].right == tmp_path / "b/y.png"

    def test_bad_lines_name_the_line(self, tmp_path):
        _write(tmp_path / "l.png")
        listing = tmp_path / "pairs.txt"
        listing.write_text("l.png\n")
        with pytest.raises(ValueError, match="pairs.txt:1: expected 'LEFT RIGHT'"):
            read_pair_list(listing)
        listing.write_text("l.png r.png\n")
        with pytest.raises(FileNotFoundError, match="pairs.txt:1: no such image"):
            read_pair_list(listing)
        listing.write_bytes(b"\x8f\xff\x00")
        with pytest.raises(ValueError, match="not a text file"):
            read_pair_list(listing)
        listing.write_text("# nothing\n")
        with pytest.raises(ValueError, match="no pairs"):
            read_pair_list(listing)
