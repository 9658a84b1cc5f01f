"""Procedural demo objects: sizes, colours, frames, symmetries, BOP models folder round trip."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist

from so3pose.data import bop
from so3pose.data.objects import (
    SCORING_MAX_EDGE,
    _ear_clip,
    demo_objects,
    demo_symmetries,
    dense_vertices_mesh,
    extrude_polygon,
    mesh_diameter,
    write_demo_models,
)


@pytest.fixture(scope="module")
def objects():
    return demo_objects()


def _rot(axis, angle):
    return trimesh.transformations.rotation_matrix(angle, axis)[:3, :3]


def _surface_gap(mesh, pts):
    """Max distance (m) from points to a dense surface sample of the mesh (about 1 mm spacing)."""
    samples, _ = trimesh.sample.sample_surface_even(mesh, 20000, seed=0)
    return cKDTree(np.vstack([samples, mesh.vertices])).query(pts)[0]


def test_demo_objects_sizes_colours_frames(objects):
    assert len(objects) >= 5
    colours = []
    for obj_id, m in objects.items():
        d = mesh_diameter(m.vertices)
        assert 0.05 <= d <= 0.20, (obj_id, d)
        assert np.allclose(m.bounds.mean(axis=0), 0, atol=1e-12)  # bbox-centred frame
        assert m.visual.kind == "vertex" and len(m.visual.vertex_colors) == len(m.vertices)
        assert m.is_watertight and m.volume > 0, obj_id  # solids or unions of closed solids
        colours.append(np.asarray(m.visual.vertex_colors)[:, :3].mean(0))
    c = np.array(colours)
    assert pdist(c).min() > 20  # distinct mean colours


def test_symmetries_hold_and_asymmetric_objects_have_none(objects):
    n_cont = n_disc = 0
    for obj_id, m in objects.items():
        disc, cont = demo_symmetries(obj_id)
        n_cont += len(cont)
        n_disc += len(disc)
        for T in disc:
            moved = m.vertices @ T[:3, :3].T + T[:3, 3]
            assert cKDTree(m.vertices).query(moved)[0].max() < 1e-9
        for s in cont:
            for a in (0.4, 1.3, 2.9):
                moved = m.vertices @ _rot(s["axis"], a).T
                assert _surface_gap(m, moved).max() < 2e-3  # tessellation of the revolution
        if not disc and not cont:  # no 180-degree symmetry about any axis of the frame
            for axis in np.eye(3):
                moved = m.vertices @ _rot(axis, np.pi).T
                assert _surface_gap(m, moved).max() > 5e-3, (obj_id, axis)
    assert n_cont >= 1 and n_disc >= 1


def test_extrude_polygon_is_closed_prism():
    poly = np.array([(0, 0), (3, 0), (3, 1), (1, 1), (1, 2), (0, 2)], float)  # L, area 4
    assert len(_ear_clip(poly)) == 4
    m = extrude_polygon(poly, 0.5)
    assert m.is_watertight and np.isclose(m.volume, 2.0)
    with pytest.raises(ValueError):
        _ear_clip(poly[::-1])  # clockwise


def test_mesh_diameter_matches_brute_force(objects):
    for m in objects.values():
        assert np.isclose(mesh_diameter(m.vertices), pdist(m.vertices).max(), rtol=0, atol=1e-12)


def test_write_demo_models_round_trip(tmp_path, objects):
    write_demo_models(tmp_path / "models")
    infos = bop.load_models_info(tmp_path / "models" / "models_info.json")
    assert sorted(infos) == sorted(objects)
    for obj_id, m in objects.items():
        info = infos[obj_id]
        model = bop.load_model(tmp_path / "models", obj_id)
        dense = dense_vertices_mesh(m)
        assert np.abs(model.vertices - dense.vertices).max() < 1e-6  # float32 PLY in mm
        assert np.array_equal(model.faces, dense.faces)
        assert np.array_equal(model.vertex_colors, np.asarray(dense.visual.vertex_colors)[:, :3])
        assert np.isclose(info.diameter, pdist(m.vertices).max(), atol=1e-6)
        assert np.allclose(info.min_xyz, m.bounds[0], atol=1e-9)
        assert np.allclose(info.size, m.extents, atol=1e-9)
        disc, cont = demo_symmetries(obj_id)
        assert len(info.symmetries_discrete) == len(disc)
        assert len(info.symmetries_continuous) == len(cont)
        assert info.is_symmetric == bool(disc or cont)


def test_dense_vertices_mesh_keeps_surface_and_colours(objects):
    for m in objects.values():
        d = dense_vertices_mesh(m)
        assert d.edges_unique_length.max() <= SCORING_MAX_EDGE + 1e-12
        assert np.isclose(d.area, m.area, rtol=1e-9)
        assert np.allclose(d.bounds, m.bounds)
        # every original vertex is kept with its colour
        dist, j = cKDTree(d.vertices).query(m.vertices)
        assert dist.max() < 1e-12
        assert np.array_equal(d.visual.vertex_colors[j], m.visual.vertex_colors)
        # new vertices lie on the surface
        probe = d.vertices[:: max(1, len(d.vertices) // 20)]
        tri = np.repeat(m.triangles[None], len(probe), 0).reshape(-1, 3, 3)
        near = trimesh.triangles.closest_point(tri, np.repeat(probe, len(m.faces), 0))
        gap = np.linalg.norm(near - np.repeat(probe, len(m.faces), 0), axis=1)
        assert gap.reshape(len(probe), -1).min(1).max() < 1e-9
    # colours are interpolated within the original faces: an edge midpoint gets the mean
    tri = trimesh.Trimesh([[0, 0, 0], [0.02, 0, 0], [0, 0.001, 0]], [[0, 1, 2]], process=False)
    tri.visual.vertex_colors = [[0, 0, 0, 255], [200, 100, 50, 255], [0, 0, 0, 255]]
    d = dense_vertices_mesh(tri, max_edge=0.011)
    mid = np.flatnonzero(np.all(np.isclose(d.vertices, [0.01, 0, 0]), axis=1))
    assert len(mid) == 1
    assert np.array_equal(d.visual.vertex_colors[mid[0]], [100, 50, 25, 255])
