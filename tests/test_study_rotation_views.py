"""The controlled rotation study's pieces (``benchmarks/study_rotation_views.py``): its training
views lie in the elevation band it claims, and its ``E+F`` point path is exactly equivariant
(the colours are invariant inputs) while ``baseline+F`` is not."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "study_rotation_views.py"


@pytest.fixture(scope="module")
def study():
    if not SCRIPT.exists():
        pytest.skip("benchmarks/ not in this checkout")
    spec = importlib.util.spec_from_file_location("study_rotation_views", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("band", [(0.0, 90.0), (20.0, 80.0)])
def test_upper_views_lie_in_the_elevation_band(study, band):
    rng = np.random.default_rng(0)
    rots = np.stack([study.upper_rotation(rng, 180.0, band) for _ in range(2000)])
    np.testing.assert_allclose(
        np.einsum("nij,nkj->nik", rots, rots), np.tile(np.eye(3), (2000, 1, 1)), atol=1e-9
    )
    # the camera (origin) seen from the object, for t along the optical axis: -R^T e_z
    to_cam = -rots[:, 2, :]
    elev = np.degrees(np.arcsin(np.clip(to_cam[:, 2], -1, 1)))
    assert elev.min() >= band[0] - 1e-6 and elev.max() <= band[1] + 1e-6
    # directions uniform on the band: sin(elevation) uniform, so its mean is the band's middle
    lo, hi = np.sin(np.radians(band))
    assert abs(np.sin(np.radians(elev)).mean() - (lo + hi) / 2) < 0.02


def test_level_camera_keeps_image_up_near_world_up(study):
    rng = np.random.default_rng(1)
    for _ in range(200):
        R = study.upper_rotation(rng, 15.0, (0.0, 90.0))
        # the object's z axis in the camera frame, projected on the image plane: within 15 deg
        # of image-up (-y) whenever the camera is not looking straight down
        z_cam = R[:, 2]
        if np.hypot(z_cam[0], z_cam[1]) > 0.3:
            angle = np.degrees(np.arctan2(z_cam[0], -z_cam[1]))
            assert abs(angle) <= 15.0 + 1e-6


@pytest.mark.parametrize(
    ("variant", "equivariant"), [("E+F", True), ("E", True), ("baseline+F", False)]
)
def test_point_paths_equivariance(study, variant, equivariant):
    torch.manual_seed(0)
    model, forward = study.make_model(variant)
    rng = np.random.default_rng(2)
    cloud = rng.normal(0.0, 0.04, (128, 3))
    cloud -= cloud.mean(0)
    rgb = rng.uniform(0.0, 1.0, (128, 3))
    err = study.equivariance_error(forward, model, cloud, rgb)
    if equivariant:
        assert err < 1e-5
    else:
        assert err > 1e-3
    if variant.endswith("+F"):  # the colours reach the output
        x = torch.tensor(cloud[None], dtype=torch.float32)
        with torch.no_grad():
            a = forward(x, torch.tensor(rgb[None], dtype=torch.float32))
            b = forward(x, torch.tensor(rgb[None] * 0.5, dtype=torch.float32))
        assert (a - b).abs().max() > 1e-6
