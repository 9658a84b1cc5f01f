"""Procedural demo objects: the embedded default models of so3pose.

Six coloured objects of 7-16 cm, built from trimesh primitives and simple hand-made solids
(extruded polygons, solids of revolution, a swept tube), in metres, each in an object frame
centred on its axis-aligned bounding-box centre (as BOP models are):

====  ==========  ===========================================  ==============================
id    name        shape                                        symmetry
====  ==========  ===========================================  ==============================
1     bottle      solid of revolution (body, shoulder, neck)   continuous about z
2     step_block  extruded inverted-T profile                  discrete: 180 deg about z
3     l_block     extruded L profile with unequal legs         none
4     mug         hollow cup of revolution + handle tube       none
5     duck        ellipsoid body, head sphere, beak            none
6     mallet      cylinder handle + off-centre box head        none
====  ==========  ===========================================  ==============================

The bottle, the blocks and the mallet parts are watertight solids; the mug and the duck are
unions of watertight parts (overlapping, not merged: trimesh booleans need an extra backend).
"""

import os
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull
from scipy.spatial.distance import pdist

DEMO_NAMES = {1: "bottle", 2: "step_block", 3: "l_block", 4: "mug", 5: "duck", 6: "mallet"}


def _coloured(mesh: trimesh.Trimesh, rgb) -> trimesh.Trimesh:
    colors = np.tile(np.array([*rgb, 255], dtype=np.uint8), (len(mesh.vertices), 1))
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=colors)
    return mesh


def _ear_clip(poly: np.ndarray) -> np.ndarray:
    """Triangulate a simple counter-clockwise polygon (P, 2) by ear clipping -> (P-2, 3)."""
    idx = list(range(len(poly)))
    tris: list[tuple[int, int, int]] = []

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    while len(idx) > 3:
        for k in range(len(idx)):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            a, b, c = poly[i0], poly[i1], poly[i2]
            if cross(a, b, c) <= 1e-12:
                continue  # reflex or degenerate corner
            others = [poly[j] for j in idx if j not in (i0, i1, i2)]
            if any(
                cross(a, b, p) >= 0 and cross(b, c, p) >= 0 and cross(c, a, p) >= 0 for p in others
            ):
                continue
            tris.append((int(i0), int(i1), int(i2)))
            idx.pop(k)
            break
        else:
            raise ValueError("polygon is not simple or not counter-clockwise")
    tris.append((idx[0], idx[1], idx[2]))
    return np.array(tris, dtype=np.int64)


def extrude_polygon(poly: np.ndarray, height: float) -> trimesh.Trimesh:
    """Watertight prism of a simple CCW polygon (P, 2) in xy, extruded over z in [0, height]."""
    poly = np.asarray(poly, dtype=np.float64)
    n = len(poly)
    bottom = np.column_stack([poly, np.zeros(n)])
    top = np.column_stack([poly, np.full(n, height)])
    cap = _ear_clip(poly)
    faces = [cap[:, ::-1], cap + n]  # bottom faces down, top faces up
    i = np.arange(n)
    j = (i + 1) % n
    faces.append(np.column_stack([i, j, j + n]))
    faces.append(np.column_stack([i, j + n, i + n]))
    return trimesh.Trimesh(np.vstack([bottom, top]), np.vstack(faces), process=True)


def _arc_tube(center, radius, tube_radius, theta0, theta1, n_arc=24, n_ring=12) -> trimesh.Trimesh:
    """Closed tube swept along an arc in the xz plane: x = cx + r cos(th), z = cz + r sin(th)."""
    th = np.linspace(theta0, theta1, n_arc)
    ph = np.linspace(0, 2 * np.pi, n_ring, endpoint=False)
    c = np.stack([np.cos(th), np.zeros_like(th), np.sin(th)], 1)  # radial direction
    y = np.array([0.0, 1.0, 0.0])
    ring = c[:, None, :] * np.cos(ph)[None, :, None] + y * np.sin(ph)[None, :, None]
    verts = np.asarray(center) + radius * c[:, None, :] + tube_radius * ring
    verts = verts.reshape(-1, 3)
    faces = []
    for a in range(n_arc - 1):
        for b in range(n_ring):
            p, q = a * n_ring + b, a * n_ring + (b + 1) % n_ring
            faces += [(p, q + n_ring, q), (p, p + n_ring, q + n_ring)]
    ends = [len(verts), len(verts) + 1]
    verts = np.vstack([verts, np.asarray(center) + radius * c[[0, -1]]])
    for b in range(n_ring):
        faces.append((ends[0], b, (b + 1) % n_ring))
        last = (n_arc - 1) * n_ring
        faces.append((ends[1], last + (b + 1) % n_ring, last + b))
    mesh = trimesh.Trimesh(verts, np.array(faces), process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _bottle() -> trimesh.Trimesh:
    profile = [
        (0, 0),
        (0.034, 0),
        (0.036, 0.004),
        (0.036, 0.03),
        (0.036, 0.031),
        (0.036, 0.07),
        (0.036, 0.071),
        (0.036, 0.085),
        (0.016, 0.11),
        (0.014, 0.128),
        (0.016, 0.132),
        (0.016, 0.14),
        (0, 0.14),
    ]
    mesh = trimesh.creation.revolve(np.array(profile, dtype=np.float64), sections=48)
    z = mesh.vertices[:, 2]
    band = ((z > 0.0305) & (z < 0.0705))[:, None]  # white label on a red bottle
    colors = np.where(band, [240, 240, 230, 255], [210, 30, 30, 255]).astype(np.uint8)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=colors)
    return mesh


def _step_block() -> trimesh.Trimesh:
    # inverted T in the xz plane (x, z), extruded along y
    profile = np.array(
        [
            (-0.06, 0),
            (0.06, 0),
            (0.06, 0.03),
            (0.025, 0.03),
            (0.025, 0.07),
            (-0.025, 0.07),
            (-0.025, 0.03),
            (-0.06, 0.03),
        ]
    )
    mesh = extrude_polygon(profile, 0.07)  # profile (x, z) in xy, extrusion along z
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    return _coloured(mesh, (40, 170, 60))


def _l_block() -> trimesh.Trimesh:
    profile = np.array([(0, 0), (0.14, 0), (0.14, 0.04), (0.045, 0.04), (0.045, 0.10), (0, 0.10)])
    mesh = extrude_polygon(profile, 0.03)
    colors = np.where(mesh.vertices[:, 0:1] > 0.044, [40, 80, 220, 255], [230, 230, 240, 255])
    colors = np.where(mesh.vertices[:, 1:2] > 0.04, [40, 80, 220, 255], colors)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=colors.astype(np.uint8))
    return mesh


def _mug() -> trimesh.Trimesh:
    profile = [(0, 0), (0.04, 0), (0.04, 0.09), (0.035, 0.09), (0.035, 0.008), (0, 0.008)]
    cup = _coloured(trimesh.creation.revolve(np.array(profile, float), sections=48), (150, 40, 170))
    handle = _arc_tube((0.04, 0.0, 0.045), 0.025, 0.006, -np.radians(97), np.radians(97))
    return _concat([cup, _coloured(handle, (250, 200, 60))])


def _duck() -> trimesh.Trimesh:
    body = trimesh.creation.icosphere(3, 1.0)
    body.apply_scale([0.06, 0.04, 0.035])
    head = trimesh.creation.icosphere(3, 0.025)
    head.apply_translation([0.045, 0.0, 0.04])
    beak = trimesh.creation.icosphere(2, 1.0)
    beak.apply_scale([0.018, 0.01, 0.006])
    beak.apply_translation([0.073, 0.0, 0.036])
    parts = [
        _coloured(body, (245, 215, 40)),
        _coloured(head, (245, 215, 40)),
        _coloured(beak, (240, 110, 20)),
    ]
    return _concat(parts)


def _mallet() -> trimesh.Trimesh:
    handle = trimesh.creation.cylinder(radius=0.009, height=0.13, sections=24)
    head = trimesh.creation.box((0.075, 0.035, 0.035))
    head.apply_translation([0.02, 0.0, 0.065 + 0.0175])
    return _concat([_coloured(handle, (140, 90, 50)), _coloured(head, (90, 90, 95))])


def _concat(parts) -> trimesh.Trimesh:
    mesh = trimesh.util.concatenate(parts)
    assert isinstance(mesh, trimesh.Trimesh)
    return mesh


def center_on_bbox(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Translate a mesh in place so that its axis-aligned bounding-box centre is the origin."""
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    return mesh


def demo_objects() -> dict[int, trimesh.Trimesh]:
    """The procedural demo objects, metres, bbox-centred object frames, RGBA vertex colours.

    Returns:
        ``{obj_id: mesh}`` for obj_id 1..6 (names in ``DEMO_NAMES``); new meshes on every call.
    """
    builders = {1: _bottle, 2: _step_block, 3: _l_block, 4: _mug, 5: _duck, 6: _mallet}
    return {i: center_on_bbox(b()) for i, b in builders.items()}


def demo_symmetries(obj_id: int) -> tuple[list[np.ndarray], list[dict]]:
    """BOP-style symmetries of a demo object: (discrete (4,4) transforms, t in m; continuous)."""
    if obj_id == 1:
        return [], [{"axis": np.array([0.0, 0.0, 1.0]), "offset": np.zeros(3)}]
    if obj_id == 2:
        return [np.diag([-1.0, -1.0, 1.0, 1.0])], []
    return [], []


def mesh_diameter(vertices: np.ndarray) -> float:
    """Largest distance between two vertices (m), exact: the pair lies on the convex hull."""
    v = np.asarray(vertices, dtype=np.float64)
    try:
        v = v[ConvexHull(v).vertices]
    except Exception:  # degenerate (flat) vertex sets: brute force on all vertices
        pass
    return float(pdist(v).max())


def model_info_from_mesh(obj_id: int, mesh: trimesh.Trimesh, sym_disc=(), sym_cont=()):
    """A ``bop.ModelInfo`` (metres) of a mesh: diameter, bbox minimum and size, symmetries."""
    from so3pose.data.bop import ModelInfo

    lo, hi = mesh.bounds
    return ModelInfo(
        obj_id=obj_id,
        diameter=mesh_diameter(mesh.vertices),
        min_xyz=np.asarray(lo, dtype=np.float64),
        size=np.asarray(hi - lo, dtype=np.float64),
        symmetries_discrete=[np.asarray(s, dtype=np.float64) for s in sym_disc],
        symmetries_continuous=[dict(s) for s in sym_cont],
    )


def write_ply_mm(path: str | Path, mesh: trimesh.Trimesh) -> None:
    """Write a metre mesh as a binary PLY in millimetres (with vertex colours), atomically."""
    mm = mesh.copy()
    mm.apply_scale(1000.0)
    data = mm.export(file_type="ply", encoding="binary")
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data if isinstance(data, bytes) else str(data).encode())
    os.replace(tmp, path)


SCORING_MAX_EDGE = 0.006
"""Longest edge (m) of the demo meshes written to ``models/`` (:func:`dense_vertices_mesh`)."""


def dense_vertices_mesh(
    mesh: trimesh.Trimesh, max_edge: float = SCORING_MAX_EDGE
) -> trimesh.Trimesh:
    """The same surface and colours, subdivided until no edge is longer than ``max_edge`` (m).

    BOP scoring (ADD, ADD-S, MSSD, MSPD) averages or maximises over the *vertices* of the model,
    which stands for the surface only when the vertices cover it evenly, as in scanned models.
    The low-poly demo solids (the L-block has 12 vertices) would be scored on their corners
    alone, where any rotation error is largest. Vertex colours are interpolated
    barycentrically within the original faces, so renders of the result look the same.
    """
    v, f, parent = trimesh.remesh.subdivide_to_size(
        mesh.vertices, mesh.faces, max_edge, max_iter=30, return_index=True
    )
    out = trimesh.Trimesh(v, f, process=False)
    colors = getattr(mesh.visual, "vertex_colors", None)
    if colors is not None and len(colors) == len(mesh.vertices):
        # Each new vertex lies in the original face of any new face that uses it.
        owner = np.empty(len(v), dtype=np.int64)
        owner[f.reshape(-1)] = np.repeat(parent, 3)
        tri = mesh.vertices[mesh.faces[owner]]
        bary = trimesh.triangles.points_to_barycentric(tri, v)
        bary = np.clip(bary, 0.0, 1.0)
        bary /= bary.sum(1, keepdims=True)
        c = np.einsum("nk,nkc->nc", bary, colors[mesh.faces[owner]].astype(np.float64))
        rgba = np.clip(np.round(c), 0, 255).astype(np.uint8)
        out.visual = trimesh.visual.ColorVisuals(out, vertex_colors=rgba)
    return out


def write_demo_models(models_dir: str | Path) -> dict[int, trimesh.Trimesh]:
    """Write the demo objects as BOP ``models/``: ``obj_00000X.ply`` (mm) + models_info.json.

    The PLY files hold :func:`dense_vertices_mesh` of each object (same surface, vertices at
    most ``SCORING_MAX_EDGE`` apart), so that the BOP metrics see the whole surface.

    Returns:
        The meshes as built (metres, before subdivision), ``{obj_id: mesh}``.
    """
    from so3pose.data import bop

    models_dir = Path(models_dir)
    models_dir.mkdir(parents=True, exist_ok=True)
    meshes = demo_objects()
    infos = {}
    for obj_id, mesh in meshes.items():
        write_ply_mm(bop.model_path(models_dir, obj_id), dense_vertices_mesh(mesh))
        infos[obj_id] = model_info_from_mesh(obj_id, mesh, *demo_symmetries(obj_id))
    bop.write_models_info(models_dir / "models_info.json", infos)
    return meshes
