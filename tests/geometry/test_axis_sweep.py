"""The near-symmetry axis of a model and the sweep of a pose about it (the demo mug)."""

import numpy as np
import pytest

from so3pose.data.objects import demo_objects
from so3pose.geometry import rotvec_to_rotmat
from so3pose.geometry.axis_sweep import near_symmetry_axis, sweep_about_axis
from so3pose.geometry.camera import backproject_depth
from so3pose.geometry.icp import icp
from so3pose.geometry.rotations import geodesic_angle

K = np.array([[500.0, 0.0, 80.0], [0.0, 500.0, 60.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def meshes():
    return demo_objects()


def _surface(mesh, n=4000):
    return np.asarray(mesh.sample(n, seed=0))


def test_the_mugs_axis_is_its_cups_and_the_asymmetric_objects_have_none(meshes):
    mug = meshes[4]
    axis = near_symmetry_axis(_surface(mug))
    assert axis is not None
    # The cup is revolved about z; bbox-centring moved its axis to x = -(handle reach) / 2.
    # The cup (radius 4 cm) is revolved about z; bbox-centring moved that axis to -x by half
    # of what the handle adds to the width.
    width = mug.bounds[1, 0] - mug.bounds[0, 0]
    true_point = np.array([-(width - 0.08) / 2, 0.0, 0.0])
    assert np.degrees(np.arccos(abs(axis.direction[2]))) < 3.0
    off = (axis.point - true_point)[:2]
    assert np.linalg.norm(off) < 0.004
    assert near_symmetry_axis(_surface(meshes[1])) is not None  # the bottle: exact
    for obj_id in (3, 5, 6):  # L-block, duck, mallet
        assert near_symmetry_axis(_surface(meshes[obj_id])) is None


def _view(mesh, R, t, H=120, W=160):
    """Depth (H, W), metres, and its back-projected points of ``mesh`` at pose ``R, t``."""
    posed = mesh.copy()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    posed.apply_transform(T)
    v, u = np.mgrid[0:H, 0:W]
    dirs = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1],
                     np.ones_like(u, dtype=float)], -1).reshape(-1, 3)  # fmt: skip
    loc, ray, _ = posed.ray.intersects_location(np.zeros_like(dirs), dirs, multiple_hits=False)
    depth = np.zeros(H * W)
    depth[ray] = loc[:, 2]
    depth = depth.reshape(H, W)
    return depth, backproject_depth(depth, K)[0]


def test_the_sweep_turns_a_mug_back_that_icp_leaves_turned(meshes):
    mug = meshes[4]
    model = _surface(mug)
    axis = near_symmetry_axis(model)
    # Seen from the side and a little above, the handle to the right.
    R = rotvec_to_rotmat(np.array([-np.radians(110), 0.0, 0.0])) @ rotvec_to_rotmat(
        np.array([0.0, 0.0, np.radians(-30)])
    )
    t = np.array([0.0, 0.0, 0.55])
    depth, observed = _view(mug, R, t)
    turn = rotvec_to_rotmat(axis.direction * np.radians(70))
    R0 = R @ turn
    t0 = t + R @ (axis.point - turn @ axis.point)
    R_icp, _, _ = icp(model, observed, R0, t0, max_iters=30, max_corr_dist=0.02)
    R_sw, _, _ = sweep_about_axis(model, observed, R0, t0, axis, depth, K)
    icp_err = np.degrees(geodesic_angle(R_icp, R))
    sweep_err = np.degrees(geodesic_angle(R_sw, R))
    assert icp_err > 30.0  # plain ICP keeps the handle where it was
    assert sweep_err < 5.0
