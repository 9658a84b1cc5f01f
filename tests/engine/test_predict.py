"""``so3pose predict`` end to end: a rendered frame, and the 5 real YCB-Video frames."""

import json

import numpy as np

from so3pose.cli import main
from so3pose.data import bop
from so3pose.geometry import is_rotation_matrix


def _check_poses_json(path, obj_ids):
    doc = json.loads(path.read_text())
    assert doc["units"] == "m"
    for p in doc["poses"]:
        assert p["obj_id"] in obj_ids
        assert is_rotation_matrix(np.array(p["R"]), atol=1e-6)
        assert len(p["t"]) == 3 and np.all(np.isfinite(p["t"]))
        assert 0.0 <= p["score"] <= 1.0
    return doc


def _rendered_frame_argv(run, dataset) -> tuple[list[str], np.ndarray]:
    """``so3pose predict`` arguments (no ``--out``) of the first test frame, and its K."""
    scene = dataset / "test" / "000000"
    cam = bop.load_scene_camera(scene / "scene_camera.json")[0]
    K = cam.K
    argv = ["predict", "--run", str(run), "--rgb", str(scene / "rgb" / "000000.png"),
            "--depth", str(scene / "depth" / "000000.png"),
            "--K", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}",
            "--depth-scale", str(cam.depth_scale), "--device", "cpu"]  # fmt: skip
    return argv, K


def test_predict_rendered_frame(trained_run, tiny_dataset, tmp_path):
    argv, K = _rendered_frame_argv(trained_run, tiny_dataset)
    argv += ["--out", str(tmp_path / "p.json"), "--overlay", str(tmp_path / "o.png")]
    assert main(argv) == 0
    doc = _check_poses_json(tmp_path / "p.json", set(range(1, 7)))
    assert np.allclose(doc["K"], K, rtol=1e-6)
    assert (tmp_path / "o.png").stat().st_size > 0
    # the checkpoint file alone is enough too; with ICP refinement
    argv[argv.index("--run") + 1] = str(trained_run / "checkpoints" / "last.pt")
    assert main([*argv, "--icp"]) == 0
    assert json.loads((tmp_path / "p.json").read_text())["icp"] is True
    assert main([*argv, "--search"]) == 0  # model-based pose search after the network
    doc = _check_poses_json(tmp_path / "p.json", set(range(1, 7)))
    assert doc["search"] is True and doc["icp"] is False


def test_predict_real_ycb_frames(trained_run, shared_data, tmp_path):
    frames = shared_data / "ycbv_real_rgbd_nogt"
    cam = json.loads((shared_data / "ycbv_posecnn_points" / "camera.json").read_text())
    fx, fy, cx, cy = cam["rig"]["camera"][0]["camera_model"]["params"][:4]  # camera 1
    for i in range(1, 6):
        out = tmp_path / f"{i}.json"
        argv = ["predict", "--run", str(trained_run),
                "--rgb", str(frames / f"{i:06d}-color.png"),
                "--depth", str(frames / f"{i:06d}-depth.png"), "--K", f"{fx},{fy},{cx},{cy}",
                "--depth-scale", "0.1",  # YCB-Video depth factor 10000: raw * 0.1 mm
                "--out", str(out), "--overlay", str(tmp_path / f"{i}.png"),
                "--device", "cpu"]  # fmt: skip
        assert main(argv) == 0
        _check_poses_json(out, set(range(1, 7)))
        assert (tmp_path / f"{i}.png").stat().st_size > 0


def test_predict_max_depth(trained_run, tiny_dataset, tmp_path, capsys):
    """``--max-depth``: a limit beyond the scene poses as without one; 0 is a one-line error."""
    argv, _ = _rendered_frame_argv(trained_run, tiny_dataset)
    assert main([*argv, "--out", str(tmp_path / "a.json")]) == 0
    assert main([*argv, "--out", str(tmp_path / "b.json"), "--max-depth", "50"]) == 0
    a, b = (json.loads((tmp_path / f).read_text())["poses"] for f in ("a.json", "b.json"))
    assert a == b
    capsys.readouterr()
    assert main([*argv, "--out", str(tmp_path / "c.json"), "--max-depth", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--max-depth 0.0: must be a positive" in err
    assert not (tmp_path / "c.json").exists()
