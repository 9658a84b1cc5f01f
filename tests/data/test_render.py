"""Ray-casting renderer: analytic depth, pixel convention, compositing, visib_fract, surfaces."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from so3pose.data import bop
from so3pose.data.objects import demo_objects
from so3pose.data.render import GroundPlane, Renderer
from so3pose.data.synth import scaled_K
from so3pose.errors import So3poseError
from so3pose.geometry import backproject_depth, random_rotmat

H, W = 120, 160
K = scaled_K(H, W)


def _rays(K):
    vv, uu = np.mgrid[0:H, 0:W]
    return np.stack(
        [(uu + 0.5 - K[0, 2]) / K[0, 0], (vv + 0.5 - K[1, 2]) / K[1, 1], np.ones((H, W))], -1
    )


def _rot(axis, angle):
    return trimesh.transformations.rotation_matrix(angle, axis)[:3, :3]


def test_plane_quad_analytic_depth():
    quad = trimesh.Trimesh(
        [[-0.2, -0.2, 0], [0.2, -0.2, 0], [0.2, 0.2, 0], [-0.2, 0.2, 0]],
        [[0, 1, 2], [0, 2, 3]],
        process=False,
    )
    R = _rot([1, 0.3, 0], 0.6)
    t = np.array([0.01, -0.02, 0.8])
    out = Renderer({1: quad}, H, W).render(K, [(1, R, t)])
    d = _rays(K)
    n = R[:, 2]
    z_ref = (n @ t) / (d @ n)
    q = (z_ref[..., None] * d - t) @ R  # hit in the quad frame
    inside = (np.abs(q[..., 0]) < 0.2) & (np.abs(q[..., 1]) < 0.2)
    hit = out.depth > 0
    assert hit.sum() > 1000
    assert np.abs(out.depth[hit] - z_ref[hit]).max() < 1e-6
    margin = np.minimum(0.2 - np.abs(q[..., 0]), 0.2 - np.abs(q[..., 1]))
    disagree = hit != inside
    assert np.all(np.abs(margin[disagree]) < 1e-5)  # only on the quad's border


def _ray_box(d, R, t, half):
    """Slab-method ray/box intersection in the box frame (float64): entry z or inf."""
    o = -R.T @ t
    dd = d.reshape(-1, 3) @ R
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - o) / dd, (half - o) / dd
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf).reshape(d.shape[:2])


@pytest.mark.parametrize("angle", [0.0, 0.7])
def test_box_analytic_depth(angle):
    half = np.array([0.05, 0.04, 0.03])
    box = trimesh.creation.box(2 * half)
    R = _rot([0.2, 1, 0.4], angle)
    t = np.array([-0.02, 0.01, 0.6])
    out = Renderer({3: box}, H, W).render(K, [(3, R, t)])
    z_ref = _ray_box(_rays(K), R, t, half)
    both = (out.depth > 0) & np.isfinite(z_ref)
    assert both.sum() > 0.95 * (out.depth > 0).sum() > 300
    assert np.abs(out.depth[both] - z_ref[both]).max() < 1e-6
    if angle == 0.0:
        assert np.allclose(out.depth[out.depth > 0], t[2] - half[2], atol=1e-7, rtol=0)


def test_sphere_within_tessellation_error():
    r = 0.05
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=r)
    # radial tessellation error: the face planes come closest to the centre at r - err
    err = r - np.abs(np.einsum("ij,ij->i", sphere.face_normals, sphere.triangles[:, 0])).min()
    assert err < 1e-4  # stated: about 0.05 mm for subdivision 4 at r = 5 cm
    c = np.array([0.01, 0.0, 0.5])
    out = Renderer({1: sphere}, H, W).render(K, [(1, np.eye(3), c)])
    pts, _ = backproject_depth(out.depth, K)
    dist = np.linalg.norm(pts - c, axis=1)
    assert len(pts) > 400
    assert dist.max() <= r + 1e-6 and dist.min() >= r - err - 1e-6
    # analytic sphere depth (nearest root of |s d - c| = r) agrees within err / cos(incidence)
    d = _rays(K)
    b = d @ c
    dd = (d * d).sum(-1)
    disc = b**2 - dd * (c @ c - r**2)
    z_ref = np.where(disc > 0, (b - np.sqrt(np.clip(disc, 0, None))) / dd, np.inf)
    inner = (disc > 0.2 * disc.max()) & (out.depth > 0)  # away from the silhouette
    assert inner.sum() > 200
    assert np.abs(out.depth[inner] - z_ref[inner]).max() < 10 * err


def test_convention_pixel_centres():
    # fronto-parallel quad covering image x in [10.2, 20.7], y in [5.6, 9.4] at z = 1
    z = 1.0
    x0, x1 = (10.2 - K[0, 2]) / K[0, 0] * z, (20.7 - K[0, 2]) / K[0, 0] * z
    y0, y1 = (5.6 - K[1, 2]) / K[1, 1] * z, (9.4 - K[1, 2]) / K[1, 1] * z
    quad = trimesh.Trimesh(
        [[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], [[0, 1, 2], [0, 2, 3]], process=False
    )
    out = Renderer({1: quad}, H, W).render(K, [(1, np.eye(3), np.array([0, 0, z]))])
    vs, us = np.nonzero(out.depth > 0)
    assert (us.min(), us.max(), vs.min(), vs.max()) == (10, 20, 6, 8)
    assert out.bbox_obj[0] == (10, 6, 10, 2)


def _poses(rng, keys, z=0.6):
    return [
        (k, random_rotmat(rng=rng), np.array([*rng.uniform(-0.06, 0.06, 2), z + 0.1 * j]))
        for j, k in enumerate(keys)
    ]


def test_composite_equals_combined_scene(rng):
    meshes = demo_objects()
    poses = _poses(rng, [1, 4, 5])
    out = Renderer(meshes, H, W).render(K, poses)
    parts = []
    for k, R, t in poses:
        m = meshes[k].copy()
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        parts.append(m.apply_transform(T))
    combined = trimesh.util.concatenate(parts)
    ref = Renderer({0: combined}, H, W).render(K, [(0, np.eye(3), np.zeros(3))])
    assert np.array_equal(out.depth > 0, ref.depth > 0)
    assert np.abs(out.depth - ref.depth).max() < 1e-6
    for i in range(3):  # instance id of the first hit, from face ranges of the combined mesh
        assert out.visib_masks[i].sum() > 0
    assert np.array_equal(out.inst_mask >= 0, out.depth > 0)
    assert out.rgb.dtype == np.uint8 and out.rgb[out.depth > 0].max() > 0


def test_visib_fract_unoccluded_then_covered():
    meshes = {
        1: trimesh.creation.box((0.08, 0.08, 0.08)),
        2: trimesh.creation.box((0.1, 0.1, 0.01)),
    }
    r = Renderer(meshes, H, W)
    target = (1, np.eye(3), np.array([0.0, 0.0, 0.7]))
    alone = r.render(K, [target])
    assert alone.px_count_all[0] == alone.visib_masks[0].sum() > 0
    assert np.array_equal(alone.full_masks[0], alone.visib_masks[0])
    fracs = []
    for x in (0.3, 0.06, 0.04, 0.0):  # occluder slides over the box at 0.5 m
        out = r.render(K, [target, (2, np.eye(3), np.array([x, 0.0, 0.5]))])
        assert np.array_equal(out.full_masks[0], alone.full_masks[0])
        fracs.append(out.visib_masks[0].sum() / out.px_count_all[0])
    assert fracs[0] == 1.0 and fracs[0] > fracs[1] > fracs[2] > fracs[3] == 0.0


def test_truncated_object_counts_pixels_outside_image():
    box = trimesh.creation.box((0.08, 0.08, 0.08))
    pose = (1, _rot([1, 1, 0], 0.5), np.array([(W - K[0, 2]) / K[0, 0] * 0.7, 0.02, 0.7]))
    cut = Renderer({1: box}, H, W).render(K, [pose])
    # reference: the same pose on a canvas three times the image, as BOP's calc_gt_info
    K3 = K.copy()
    K3[0, 2] += W
    K3[1, 2] += H
    big = Renderer({1: box}, 3 * H, 3 * W).render(K3, [pose])
    assert cut.px_count_all[0] == big.visib_masks[0].sum()
    assert np.array_equal(cut.full_masks[0], big.full_masks[0][H : 2 * H, W : 2 * W])
    x, y, w, h = big.bbox_obj[0]
    assert cut.bbox_obj[0] == (x - W, y - H, w, h) and x - W + w >= W
    assert 0.3 < cut.visib_masks[0].sum() / cut.px_count_all[0] < 0.7


def test_ground_plane_depth_and_hiding():
    R_cp = np.diag([1.0, -1.0, -1.0])  # plane normal towards the camera
    plane = GroundPlane(R_cp, np.array([0.0, 0.0, 0.9]), 2.0, np.full((4, 4, 3), 200, np.uint8))
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    r = Renderer({1: box}, H, W)
    out = r.render(K, [(1, np.eye(3), np.array([0.0, 0.0, 0.9]))], plane=plane)  # half under
    assert np.allclose(out.depth[out.inst_mask == -1], 0.9, atol=1e-6)
    assert np.allclose(out.depth[out.inst_mask == 0], 0.85, atol=1e-6)
    assert out.visib_masks[0].sum() == out.px_count_all[0]  # its front face is above the plane
    back = r.render(K, [(1, np.eye(3), np.array([0.0, 0.0, 1.0]))], plane=plane)
    assert back.visib_masks[0].sum() == 0 and back.px_count_all[0] > 0


def _surface_distance(mesh: trimesh.Trimesh, pts: np.ndarray, k: int = 16) -> np.ndarray:
    """Exact point-to-surface distance: k faces near each point, then all faces where needed."""

    def dist_to(tri_idx, p):
        cp = trimesh.triangles.closest_point(mesh.triangles[tri_idx], p)
        return np.linalg.norm(cp - p, axis=1)

    _, idx = cKDTree(mesh.triangles_center).query(pts, k=min(k, len(mesh.faces)))
    d = dist_to(idx.ravel(), np.repeat(pts, idx.shape[1], axis=0)).reshape(idx.shape).min(1)
    all_faces = np.arange(len(mesh.faces))
    for j in np.nonzero(d > 1e-6)[0]:  # the k-face bound may be loose on long thin faces
        d[j] = dist_to(all_faces, np.repeat(pts[j : j + 1], len(all_faces), axis=0)).min()
    return d


def _check_backprojection(meshes, rng, keys):
    grid = [(x, y) for y in (-0.09, 0.09) for x in (-0.17, 0.0, 0.17)]
    poses = [(k, random_rotmat(rng=rng), np.array([*grid[j], 0.65])) for j, k in enumerate(keys)]
    out = Renderer(meshes, H, W).render(K, poses)
    pts, pix = backproject_depth(out.depth, K)
    flat = out.inst_mask.ravel()[pix]
    for i, (key, R, t) in enumerate(poses):
        sel = flat == i
        assert sel.sum() > 50
        p_obj = (pts[sel] - t) @ R  # R^T (p - t)
        dist = _surface_distance(meshes[key], p_obj)
        assert dist.mean() <= 1e-3 and dist.max() < 1e-4, (key, dist.mean(), dist.max())


def test_backprojected_depth_lies_on_demo_meshes(rng):
    _check_backprojection(demo_objects(), rng, [1, 2, 3, 4, 5, 6])


def test_backprojected_depth_lies_on_lmo_meshes(shared_data, rng):
    models = shared_data / "lmo_models" / "models"
    if not models.is_dir():
        pytest.skip("lmo models absent")
    meshes = {}
    for i in (1, 5, 10):
        m = bop.load_model(models, i)
        meshes[i] = trimesh.Trimesh(m.vertices, m.faces, process=False)
    _check_backprojection(meshes, rng, [1, 5, 10])


def test_errors():
    with pytest.raises(So3poseError):
        Renderer({}, 0, 10)
    r = Renderer({1: trimesh.creation.box()}, H, W)
    with pytest.raises(So3poseError, match="object id 7"):
        r.render(K, [(7, np.eye(3), np.ones(3))])
    with pytest.raises(So3poseError, match="background"):
        r.render(K, [], background=np.zeros((2, 2, 3), np.uint8))


def test_hit_distance_and_shadow_rays_against_a_box():
    half = np.array([0.05, 0.04, 0.03])
    box = trimesh.creation.box(2 * half)
    R = _rot([0, 0, 1], 0.3)
    pose = (1, R, np.array([0.1, -0.05, 0.7]))
    r = Renderer({1: box}, H, W)
    rng = np.random.default_rng(0)
    o = rng.uniform(-0.3, 0.3, (400, 3)) + [0, 0, 0.2]
    d = pose[2] + rng.uniform(-0.08, 0.08, (400, 3)) - o  # towards points near the box
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ref = _ray_box_rays(o, d, R, pose[2], half)
    got = r.hit_distance(o, d, [pose])
    assert np.isfinite(ref).sum() > 100 and np.array_equal(np.isfinite(got), np.isfinite(ref))
    assert np.allclose(got[np.isfinite(ref)], ref[np.isfinite(ref)], atol=1e-6)
    cut = np.where(np.isfinite(ref), ref, 1.0) * rng.uniform(0.5, 1.5, len(o))
    assert np.array_equal(r.occluded(o, d, cut, [pose]), np.isfinite(ref) & (ref < cut))


def _ray_box_rays(o, d, R, t, half):
    """Slab-method entry distance of rays (M, 3) into a posed box, inf when missed."""
    oo, dd = (o - t) @ R, d @ R
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - oo) / dd, (half - oo) / dd
    tmin, tmax = np.nanmax(np.minimum(t1, t2), 1), np.nanmin(np.maximum(t1, t2), 1)
    return np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)
