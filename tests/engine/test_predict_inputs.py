"""``so3pose predict`` input checks: one-line errors before any model is loaded."""

import cv2
import numpy as np
import pytest

from so3pose.cli import main
from so3pose.engine.predict import parse_K, read_depth, read_rgb
from so3pose.errors import So3poseError
from so3pose.estimator import check_frame


def test_parse_K():
    K = parse_K("500, 510.5,320,240")
    assert np.array_equal(K, [[500, 0, 320], [0, 510.5, 240], [0, 0, 1]])
    for bad in ["500,510,320", "a,b,c,d", "500,510,320,240,1", "0,510,320,240", "nan,1,2,3", ""]:
        with pytest.raises(So3poseError, match="--K"):
            parse_K(bad)


def test_read_depth_scale_conventions(tmp_path):
    raw = np.array([[0, 1000], [9640, 65535]], dtype=np.uint16)
    cv2.imwrite(str(tmp_path / "d.png"), raw)
    # BOP depth_scale semantics: metres = raw * S / 1000
    assert np.allclose(read_depth(tmp_path / "d.png", 1.0), raw / 1000.0)
    assert np.allclose(read_depth(tmp_path / "d.png", 0.1), raw / 10000.0)  # YCB-V factor 10000
    np.save(tmp_path / "d.npy", np.array([[0.5, np.nan], [-1.0, 2.0]], dtype=np.float32))
    d = read_depth(tmp_path / "d.npy", 1000.0)
    assert d.dtype == np.float32 and np.allclose(d, [[0.5, 0.0], [0.0, 2.0]])
    with pytest.raises(So3poseError, match="--depth-scale"):
        read_depth(tmp_path / "d.png", 0.0)


def test_read_rgb_bgr_to_rgb(tmp_path):
    img = np.zeros((4, 5, 3), np.uint8)
    img[..., 0] = 200  # red in RGB
    cv2.imwrite(str(tmp_path / "c.png"), img[..., ::-1])
    assert np.array_equal(read_rgb(tmp_path / "c.png"), img)
    (tmp_path / "bad.png").write_bytes(b"not an image")
    with pytest.raises(So3poseError, match="cannot read"):
        read_rgb(tmp_path / "bad.png")


def test_check_frame():
    K = parse_K("50,50,20,16")
    rgb = np.zeros((32, 40, 3), np.uint8)
    check_frame(rgb, np.ones((32, 40), np.float32), K)
    with pytest.raises(So3poseError, match="sizes must match"):
        check_frame(rgb, np.ones((32, 41), np.float32), K)
    with pytest.raises(So3poseError, match="all zero"):
        check_frame(rgb, np.zeros((32, 40), np.float32), K)
    sparse = np.zeros((32, 40), np.float32)
    sparse[0, :10] = 1.0
    with pytest.raises(So3poseError, match="valid depth pixels"):
        check_frame(rgb, sparse, K)


@pytest.fixture
def frame(tmp_path):
    rgb = np.full((48, 64, 3), 128, np.uint8)
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb)
    cv2.imwrite(str(tmp_path / "depth.png"), np.full((48, 64), 800, np.uint16))
    cv2.imwrite(str(tmp_path / "depth_small.png"), np.full((40, 64), 800, np.uint16))
    cv2.imwrite(str(tmp_path / "zero.png"), np.zeros((48, 64), np.uint16))
    return tmp_path


@pytest.mark.parametrize(
    "rgb,depth,K,pattern",
    [
        ("rgb.png", "depth_small.png", "60,60,32,24", "sizes must match"),
        ("rgb.png", "zero.png", "60,60,32,24", "all zero"),
        ("rgb.png", "depth.png", "60,60,32", "--K"),
        ("rgb.png", "depth.png", "60;60;32;24", "--K"),
        ("missing.png", "depth.png", "60,60,32,24", "--rgb: file not found"),
        ("rgb.png", "missing.png", "60,60,32,24", "--depth: file not found"),
    ],
)
def test_cli_bad_input_is_one_line(frame, capsys, rgb, depth, K, pattern):
    argv = [
        "predict",
        "--run",
        str(frame / "norun"),
        "--rgb",
        str(frame / rgb),
        "--depth",
        str(frame / depth),
        f"--K={K}",
        "--out",
        str(frame / "p.json"),
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and pattern in err
    assert not (frame / "p.json").exists()


def test_cli_missing_run_is_one_line(frame, capsys):
    argv = [
        "predict",
        "--run",
        str(frame / "norun"),
        "--rgb",
        str(frame / "rgb.png"),
        "--depth",
        str(frame / "depth.png"),
        "--K",
        "60,60,32,24",
        "--out",
        str(frame / "p.json"),
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "norun" in err
