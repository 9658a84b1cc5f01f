"""CPU RGB-D renderer by ray casting (trimesh + Embree), no OpenGL.

Each object is ray-cast alone, in its own frame, against an Embree BVH built once per mesh,
over the pixels of its projected bounding box only; the instances are then composited by
z-buffer (the nearest hit wins), which is exactly the first hit of the combined scene and gives,
at the same cost, the unoccluded ("full") silhouette of every instance that BOP's visib_fract
needs. Optional textured planes (a ground plane; a table, floor and walls) are intersected
analytically at every pixel. With ``gbuffer=True`` the render also returns each pixel's surface
attributes (:class:`GBuffer`) for another shading model (``so3pose.data.appearance``), and
:meth:`Renderer.occluded` casts shadow rays against the posed instances.

Convention: pixel (u, v) covers [u, u+1) x [v, v+1); its ray leaves the camera centre through
the image point (u + 0.5, v + 0.5), direction ``((u+0.5-cx)/fx, (v+0.5-cy)/fy, 1)`` (camera
frame, z forward). Depth is the z coordinate of the hit (metres), not the ray length; it is
computed in float64 from the plane of the hit triangle (Embree, float32, only chooses the
triangle), so planar surfaces render to the analytic depth to ~1e-12 m.
"""

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import trimesh
from trimesh.ray.ray_pyembree import RayMeshIntersector

from so3pose.errors import So3poseError


@dataclass
class Light:
    """Directional light: ``colour * (ambient + diffuse * max(0, n . direction))``.

    Attributes:
        direction: (3,) unit vector in the camera frame, from the surface towards the light.
        ambient, diffuse: weights of the ambient and Lambertian terms.
        color: (3,) RGB gain of the light.
    """

    direction: np.ndarray = field(default_factory=lambda: np.array([0.0, -0.5, -1.0]) / 1.25**0.5)
    ambient: float = 0.35
    diffuse: float = 0.7
    color: np.ndarray = field(default_factory=lambda: np.ones(3))


@dataclass
class GroundPlane:
    """A textured square plane: the plane frame's z axis is the normal, the plane is z = 0.

    Attributes:
        R_cam_plane, t_cam_plane: (3,3), (3,) pose of the plane frame in the camera frame, m.
        half_size: half side of the square, m; outside it the background shows.
        texture: (T, T, 3) uint8 image tiled over the plane, one tile per ``tile_size`` metres.
        texture_offset: (2,) plane-frame point (m) where a tile's corner lies; (0, 0): at the
            plane centre.
    """

    R_cam_plane: np.ndarray
    t_cam_plane: np.ndarray
    half_size: float = 1.0
    texture: np.ndarray = field(default_factory=lambda: np.full((2, 2, 3), 128, np.uint8))
    tile_size: float = 0.5
    texture_offset: tuple[float, float] = (0.0, 0.0)


@dataclass
class GBuffer:
    """Surface attributes per pixel of a render, for shading it afterwards.

    Attributes:
        normal: (H, W, 3) float32 unit normal in the camera frame, turned to face the camera
            (smooth across mesh edges below 35 deg, see :meth:`_MeshData.normals_at`); 0 where
            nothing is hit.
        albedo: (H, W, 3) float32 surface colour in [0, 1] (sRGB values: vertex/face colours,
            plane textures); the background image where nothing is hit.
        p_obj: (H, W, 3) float32 hit point in the object frame of the visible instance
            (``inst_mask``), metres; NaN elsewhere.
        plane_id: (H, W) int32 index of the visible plane, -1 elsewhere.
    """

    normal: np.ndarray
    albedo: np.ndarray
    p_obj: np.ndarray
    plane_id: np.ndarray


@dataclass
class RenderOutput:
    """Result of :meth:`Renderer.render`; instance ``i`` is ``poses[i]``.

    Attributes:
        rgb: (H, W, 3) uint8. depth: (H, W) float32 z-depth in metres, 0 where nothing is hit.
        inst_mask: (H, W) int32, index of the visible instance, -1 for plane/background.
        visib_masks: per instance (H, W) bool, visible pixels (``inst_mask == i``).
        full_masks: per instance (H, W) bool, silhouette of the instance rendered alone.
        px_count_all: per instance, pixels of the full silhouette including the part outside
            the image (rendered on a canvas 3x the image, as BOP's calc_gt_info).
        bbox_obj: per instance BOP box (x, y, w, h) of that whole silhouette, may leave the
            image; (-1, -1, -1, -1) if empty. w = x_max - x_min as in bop_toolkit.
    """

    rgb: np.ndarray
    depth: np.ndarray
    inst_mask: np.ndarray
    visib_masks: list[np.ndarray]
    full_masks: list[np.ndarray]
    px_count_all: list[int]
    bbox_obj: list[tuple[int, int, int, int]]
    gbuffer: GBuffer | None = None
    """With ``render(..., gbuffer=True)``: the surface attributes of every pixel (``rgb`` then
    holds the unlit colours, ``gbuffer.albedo``, to be shaded by the caller)."""


class _MeshData:
    """Per-mesh precomputation in the object frame (float64), built once."""

    def __init__(self, mesh: trimesh.Trimesh, default_color=(170, 170, 170)):
        self.mesh = mesh
        self.intersector = RayMeshIntersector(mesh)
        tri = np.asarray(mesh.triangles, dtype=np.float64)
        self.a = tri[:, 0]
        self.e0 = tri[:, 1] - tri[:, 0]
        self.e1 = tri[:, 2] - tri[:, 0]
        self.normals = np.asarray(mesh.face_normals, dtype=np.float64)
        self.plane_d = np.einsum("ij,ij->i", self.normals, self.a)
        d00 = np.einsum("ij,ij->i", self.e0, self.e0)
        d01 = np.einsum("ij,ij->i", self.e0, self.e1)
        d11 = np.einsum("ij,ij->i", self.e1, self.e1)
        denom = d00 * d11 - d01**2
        self.bary = np.stack([d00, d01, d11, np.where(denom == 0, 1.0, denom)], 1)
        self.corner_colors = self._corner_colors(mesh, default_color)
        try:
            self.hull = np.asarray(mesh.convex_hull.vertices, dtype=np.float64)
        except Exception:
            self.hull = np.asarray(mesh.vertices, dtype=np.float64)
        lo, hi = self.hull.min(0), self.hull.max(0)
        self.centre = (lo + hi) / 2
        self.radius = float(np.linalg.norm(self.hull - self.centre, axis=1).max())
        self._corner_normals: np.ndarray | None = None
        self._hull_points: np.ndarray | None = None

    def hull_points(self, spacing: float = 0.01) -> np.ndarray:
        """(P, 3) points on the convex hull's surface, object frame: its vertices and points
        along its edges and faces (triangles subdivided to edges <= ``spacing`` m; cached)."""
        if self._hull_points is None:
            try:
                hull = self.mesh.convex_hull
                v, _ = trimesh.remesh.subdivide_to_size(hull.vertices, hull.faces, spacing)
                self._hull_points = np.asarray(v, dtype=np.float64)
            except Exception:
                self._hull_points = self.hull
        return self._hull_points

    @staticmethod
    def _corner_colors(mesh, default_color) -> np.ndarray:
        """(F, 3, 3) float32 RGB in [0, 1] at the three corners of each face."""
        kind = getattr(mesh.visual, "kind", None)
        if kind == "vertex":
            vc = np.asarray(mesh.visual.vertex_colors)[:, :3].astype(np.float32) / 255.0
            return vc[mesh.faces]
        if kind == "face":
            fc = np.asarray(mesh.visual.face_colors)[:, :3].astype(np.float32) / 255.0
            return np.repeat(fc[:, None, :], 3, axis=1)
        c = np.asarray(default_color, dtype=np.float32) / 255.0
        return np.broadcast_to(c, (len(mesh.faces), 3, 3)).copy()

    def _weights(self, tri: np.ndarray, p_obj: np.ndarray) -> np.ndarray:
        """(M, 3) float32 barycentric weights of hit points (M, 3) in their faces ``tri``."""
        v2 = p_obj - self.a[tri]
        d20 = np.einsum("ij,ij->i", v2, self.e0[tri])
        d21 = np.einsum("ij,ij->i", v2, self.e1[tri])
        d00, d01, d11, den = self.bary[tri].T
        b = np.clip((d11 * d20 - d01 * d21) / den, 0, 1)
        g = np.clip((d00 * d21 - d01 * d20) / den, 0, 1)
        return np.stack([1 - b - g, b, g], 1).astype(np.float32)

    def colors_at(self, tri: np.ndarray, p_obj: np.ndarray, w=None) -> np.ndarray:
        """Barycentric interpolation of the corner colours at hit points (M, 3) -> (M, 3);
        ``w``: their weights (:meth:`_weights`) when already known."""
        w = self._weights(tri, p_obj) if w is None else w
        return np.einsum("ij,ijk->ik", w, self.corner_colors[tri])

    def normals_at(self, tri: np.ndarray, p_obj: np.ndarray, w=None) -> np.ndarray:
        """(M, 3) unit shading normals at hit points, object frame: corner normals interpolated.

        A corner takes the vertex normal (area-weighted mean of its faces' normals) where that
        is within 35 deg of the face normal, else the face normal, so that curved surfaces
        shade smoothly and box edges stay sharp.
        """
        if self._corner_normals is None:
            vn = np.asarray(self.mesh.vertex_normals, dtype=np.float64)[self.mesh.faces]
            fn = self.normals[:, None, :]
            smooth = np.einsum("fck,fk->fc", vn, self.normals) > np.cos(np.radians(35.0))
            self._corner_normals = np.where(smooth[..., None], vn, fn).astype(np.float32)
        w = self._weights(tri, p_obj) if w is None else w
        n = np.einsum("ij,ijk->ik", w, self._corner_normals[tri])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return np.where(norm > 1e-6, n / np.maximum(norm, 1e-6), self.normals[tri])


def _pixel_dirs(us: np.ndarray, vs: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame ray directions with z = 1 through pixel centres (u+0.5, v+0.5)."""
    x = (us + 0.5 - K[0, 2]) / K[0, 0]
    y = (vs + 0.5 - K[1, 2]) / K[1, 1]
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def _shade(base: np.ndarray, n_cam: np.ndarray, dirs: np.ndarray, light: Light) -> np.ndarray:
    """Lambert + ambient; normals are flipped to face the camera. Returns (M, 3) in [0, 1]."""
    flip = np.einsum("ij,ij->i", n_cam, dirs) > 0
    n_cam = np.where(flip[:, None], -n_cam, n_cam)
    lam = np.clip(n_cam @ np.asarray(light.direction, dtype=np.float64), 0, None)
    k = light.ambient + light.diffuse * lam
    return base * (k[:, None] * np.asarray(light.color))


def _to_uint8(rgb: np.ndarray) -> np.ndarray:
    """Colours in [0, 1] (float) -> uint8, rounded."""
    return (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


class Renderer:
    """Ray-casting RGB-D renderer of posed meshes.

    Args:
        meshes: ``{key: mesh}`` in metres (object frame); colours from vertex or face colours
            (mid grey otherwise). Keys are usually obj_ids (distractors may use other keys).
        height, width: image size in pixels.
    """

    def __init__(self, meshes: dict[int, trimesh.Trimesh], height: int, width: int):
        if height <= 0 or width <= 0:
            raise So3poseError(f"image size must be positive, got {height}x{width}")
        self.meshes = meshes
        self.height, self.width = int(height), int(width)
        self._data: dict[int, _MeshData] = {}

    def _mesh_data(self, key: int) -> _MeshData:
        if key not in self._data:
            if key not in self.meshes:
                raise So3poseError(f"object id {key} is not among the renderer's meshes")
            self._data[key] = _MeshData(self.meshes[key])
        return self._data[key]

    def hull(self, key: int) -> np.ndarray:
        """(M, 3) convex-hull vertices of mesh ``key`` in its object frame, m."""
        return self._mesh_data(key).hull

    def hull_points(self, key: int) -> np.ndarray:
        """(P, 3) points on the convex hull surface of mesh ``key``, object frame, m (vertices,
        and points along edges and faces at most 1 cm apart)."""
        return self._mesh_data(key).hull_points()

    def _region(self, md: _MeshData, K, R, t) -> tuple[int, int, int, int]:
        """Pixel box [u0, u1) x [v0, v1) that can see the object, on the 3x canvas."""
        H, W = self.height, self.width
        pts = md.hull @ R.T + t
        if pts[:, 2].min() <= 1e-6:  # object reaches behind the camera: cast everywhere
            return -W, 2 * W, -H, 2 * H
        x = K[0, 0] * pts[:, 0] / pts[:, 2] + K[0, 2]
        y = K[1, 1] * pts[:, 1] / pts[:, 2] + K[1, 2]
        u0, u1 = int(np.floor(x.min() - 0.5)), int(np.ceil(x.max() - 0.5)) + 1
        v0, v1 = int(np.floor(y.min() - 0.5)), int(np.ceil(y.max() - 0.5)) + 1
        return max(u0, -W), min(u1, 2 * W), max(v0, -H), min(v1, 2 * H)

    def cast_object(self, key: int, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> dict:
        """Ray-cast one object alone over its projected box (on the 3x canvas).

        Returns:
            dict with ``u, v`` (M,) int64 pixel coords of hits (may lie outside the image),
            ``z`` (M,) float64 depth m, ``tri`` (M,) int64 face ids, ``p_obj`` (M, 3) hits
            in the object frame.
        """
        md = self._mesh_data(key)
        R = np.asarray(R, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64).reshape(3)
        u0, u1, v0, v1 = self._region(md, K, R, t)
        empty = dict(
            u=np.zeros(0, np.int64),
            v=np.zeros(0, np.int64),
            z=np.zeros(0),
            tri=np.zeros(0, np.int64),
            p_obj=np.zeros((0, 3)),
        )
        if u1 <= u0 or v1 <= v0:
            return empty
        vv, uu = np.mgrid[v0:v1, u0:u1]
        uu, vv = uu.ravel(), vv.ravel()
        d_obj = _pixel_dirs(uu, vv, K) @ R  # R^T d, row-wise
        o_obj = -R.T @ t
        origins = np.broadcast_to(o_obj, d_obj.shape)
        tri = md.intersector.intersects_first(origins, d_obj)
        hit = tri >= 0
        tri, d_obj, uu, vv = tri[hit], d_obj[hit], uu[hit], vv[hit]
        n = md.normals[tri]
        nd = np.einsum("ij,ij->i", n, d_obj)
        ok = np.abs(nd) > 1e-12
        tri, d_obj, uu, vv, n, nd = tri[ok], d_obj[ok], uu[ok], vv[ok], n[ok], nd[ok]
        z = (md.plane_d[tri] - n @ o_obj) / nd  # ray parameter = camera z since d_z = 1
        keep = z > 0
        tri, d_obj, uu, vv, z = tri[keep], d_obj[keep], uu[keep], vv[keep], z[keep]
        return dict(
            u=uu.astype(np.int64),
            v=vv.astype(np.int64),
            z=z,
            tri=tri.astype(np.int64),
            p_obj=o_obj + z[:, None] * d_obj,
        )

    def _plane(self, plane: GroundPlane, K, light: Light):
        """Analytic plane hit at every pixel: depth (H*W,) with inf where missed, texture
        (H*W, 3) uint8, shade gain (3,) and the plane normal (3,) facing the camera.

        Every per-pixel quantity is affine in the pixel ray (x_u, y_v, 1), so it is built from
        a row and a column vector by broadcasting; a flat plane under a directional light has
        one shade.
        """
        H, W = self.height, self.width
        xu = (np.arange(W) + 0.5 - K[0, 2]) / K[0, 0]
        yv = (np.arange(H) + 0.5 - K[1, 2]) / K[1, 1]
        Rp = np.asarray(plane.R_cam_plane, np.float64)
        tp = np.asarray(plane.t_cam_plane, np.float64)

        def dot(e):  # (H, W) of d(u, v) . e
            return yv[:, None] * e[1] + (xu * e[0] + e[2])[None, :]

        n = Rp[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (n @ tp) / dot(n)
        z = np.where(np.isfinite(z) & (z > 0), z, np.inf)
        zf = np.where(np.isfinite(z), z, 0.0)
        qx = zf * dot(Rp[:, 0]) - tp @ Rp[:, 0]
        qy = zf * dot(Rp[:, 1]) - tp @ Rp[:, 1]
        z[(np.abs(qx) > plane.half_size) | (np.abs(qy) > plane.half_size)] = np.inf
        if any(plane.texture_offset):
            qx, qy = qx - plane.texture_offset[0], qy - plane.texture_offset[1]
        T = plane.texture.shape[0]
        mx = (qx * (T / plane.tile_size)).astype(np.float32)
        my = (qy * (T / plane.tile_size)).astype(np.float32)
        tex = cv2.remap(plane.texture, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        facing = -n if n @ tp > 0 else n  # the side of the plane the camera sees
        lam = max(0.0, float(facing @ np.asarray(light.direction, np.float64)))
        gain = (light.ambient + light.diffuse * lam) * np.asarray(light.color, np.float32)
        return z.ravel(), tex.reshape(-1, 3), gain.astype(np.float32), facing

    def render(
        self,
        K: np.ndarray,
        poses: list,
        background: np.ndarray | None = None,
        plane: GroundPlane | Sequence[GroundPlane] | None = None,
        light: Light | None = None,
        gbuffer: bool = False,
    ) -> RenderOutput:
        """Render posed instances (and optional planes) into one RGB-D frame.

        Args:
            K: (3, 3) intrinsics for this image size.
            poses: list of ``(key, R (3,3), t (3,) m)``, ``x_cam = R @ x_obj + t``.
            background: (H, W, 3) uint8 shown where nothing is hit (black if None); depth 0 there.
            plane: optional textured plane, or several (a table, floor, walls), with depth; the
                nearest surface wins at each pixel.
            light: lighting of ``rgb``; default :class:`Light`.
            gbuffer: also return the per-pixel surface attributes (:class:`GBuffer`).

        Returns:
            :class:`RenderOutput`.
        """
        H, W = self.height, self.width
        K = np.asarray(K, dtype=np.float64)
        light = light or Light()
        planes = [] if plane is None else [plane] if isinstance(plane, GroundPlane) else plane
        zbuf = np.full(H * W, np.inf)
        ibuf = np.full(H * W, -1, np.int32)
        full_masks, px_all, bboxes, hits = [], [], [], []
        for i, (key, R, t) in enumerate(poses):
            h = self.cast_object(key, K, R, t)
            px_all.append(int(len(h["u"])))
            if len(h["u"]):
                bboxes.append(
                    (
                        int(h["u"].min()),
                        int(h["v"].min()),
                        int(h["u"].max() - h["u"].min()),
                        int(h["v"].max() - h["v"].min()),
                    )
                )
            else:
                bboxes.append((-1, -1, -1, -1))
            inside = (h["u"] >= 0) & (h["u"] < W) & (h["v"] >= 0) & (h["v"] < H)
            pix = h["v"][inside] * W + h["u"][inside]
            full = np.zeros(H * W, bool)
            full[pix] = True
            full_masks.append(full.reshape(H, W))
            z = h["z"][inside]
            nearer = z < zbuf[pix]
            zbuf[pix[nearer]] = z[nearer]
            ibuf[pix[nearer]] = i
            hits.append((pix, z, h["tri"][inside], h["p_obj"][inside]))
        rgb = np.zeros((H * W, 3), np.uint8)
        if background is not None:
            bg = np.asarray(background)
            if bg.shape != (H, W, 3):
                raise So3poseError(f"background must be {H}x{W}x3, got {bg.shape}")
            rgb[:] = bg.reshape(-1, 3)
        g = None
        if gbuffer:
            nan = np.float32(np.nan)
            g = GBuffer(
                np.zeros((H * W, 3), np.float32),
                rgb.astype(np.float32) / 255.0,
                np.full((H * W, 3), nan, np.float32),
                np.full(H * W, -1, np.int32),
            )
        for k, pl in enumerate(planes):
            pz, ptex, gain, facing = self._plane(pl, K, light)
            front = np.nonzero(pz < zbuf)[0]
            zbuf[front] = pz[front]
            ibuf[front] = -1
            if g is None:
                rgb[front] = _to_uint8(ptex[front] * (gain / 255.0))
            else:
                g.normal[front] = facing
                g.albedo[front] = ptex[front] / np.float32(255.0)
                g.plane_id[front] = k
        if g is not None:
            g.plane_id[ibuf >= 0] = -1
        for i, (pix, _z, tri, p_obj) in enumerate(hits):
            win = ibuf[pix] == i
            pix, tri, p_obj = pix[win], tri[win], p_obj[win]
            if not len(pix):
                continue
            md = self._mesh_data(poses[i][0])
            R = np.asarray(poses[i][1], dtype=np.float64)
            vv, uu = np.divmod(pix, W)
            dirs = _pixel_dirs(uu, vv, K)
            if g is None:
                base = md.colors_at(tri, p_obj)
                rgb[pix] = _to_uint8(_shade(base, md.normals[tri] @ R.T, dirs, light))
                continue
            w = md._weights(tri, p_obj)
            g.albedo[pix] = md.colors_at(tri, p_obj, w)
            away = np.einsum("ij,ij->i", md.normals[tri] @ R.T, dirs) > 0
            n = md.normals_at(tri, p_obj, w) @ R.T.astype(np.float32)
            g.normal[pix] = np.where(away[:, None], -n, n)
            g.p_obj[pix] = p_obj
        depth = np.where(np.isfinite(zbuf), zbuf, 0.0).astype(np.float32).reshape(H, W)
        inst = ibuf.reshape(H, W)
        visib = [inst == i for i in range(len(poses))]
        if g is not None:
            rgb = _to_uint8(g.albedo)
            g = GBuffer(
                g.normal.reshape(H, W, 3),
                g.albedo.reshape(H, W, 3),
                g.p_obj.reshape(H, W, 3),
                g.plane_id.reshape(H, W),
            )
        return RenderOutput(
            rgb.reshape(H, W, 3), depth, inst, visib, full_masks, px_all, bboxes, gbuffer=g
        )

    def hit_distance(
        self,
        origins: np.ndarray,
        dirs: np.ndarray,
        poses: list,
        max_dist: np.ndarray | float = np.inf,
        any_hit: bool = False,
    ) -> np.ndarray:
        """Distance along each ray to the nearest posed instance it hits, inf if none.

        Each instance is tested only on the rays that pass through its bounding sphere, then
        ray-cast in its own frame (Embree); the distance comes from the hit triangle's plane.

        Args:
            origins: (M, 3) ray origins, metres, in the frame of ``poses`` (camera frame for
                :meth:`render`'s poses).
            dirs: (M, 3) unit directions, same frame.
            poses: the instances, ``(key, R (3,3), t (3,) m)`` as in :meth:`render`.
            max_dist: (M,) or scalar; hits beyond it are ignored, m.
            any_hit: stop testing a ray at its first hit below ``max_dist`` (shadow rays); the
                distance returned is then that of some hit, not necessarily the nearest.

        Returns:
            (M,) float64 distances, m (inf: no hit within ``max_dist``).
        """
        o = np.asarray(origins, np.float64)
        d = np.asarray(dirs, np.float64)
        far = np.broadcast_to(np.asarray(max_dist, np.float64), (len(o),))
        best = np.full(len(o), np.inf)
        oo, od = np.einsum("ij,ij->i", o, o), np.einsum("ij,ij->i", o, d)
        for key, R, t in poses:
            md = self._mesh_data(key)
            R = np.asarray(R, np.float64)
            c = R @ md.centre + np.asarray(t, np.float64).reshape(3)
            oc = o @ c
            s = d @ c - od  # (c - o) . d: where the ray comes closest to the centre
            near = (c @ c - 2 * oc + oo) - s**2 < md.radius**2  # |c - o|^2 - s^2
            near &= (s > -md.radius) & (s - md.radius < np.minimum(far, best))
            if any_hit:
                near &= ~np.isfinite(best)
            cand = np.nonzero(near)[0]
            if not len(cand):
                continue
            o_obj = (o[cand] - c) @ R + md.centre  # R^T (o - t)
            d_obj = d[cand] @ R
            tri = md.intersector.intersects_first(o_obj, d_obj)
            hit = tri >= 0
            cand, tri, o_obj, d_obj = cand[hit], tri[hit], o_obj[hit], d_obj[hit]
            n = md.normals[tri]
            nd = np.einsum("ij,ij->i", n, d_obj)
            dist = (md.plane_d[tri] - np.einsum("ij,ij->i", n, o_obj)) / np.where(nd == 0, 1, nd)
            dist = np.where(nd == 0, 0.0, np.maximum(dist, 0.0))  # grazing: a hit at the origin
            dist[dist > far[cand]] = np.inf
            best[cand] = np.minimum(best[cand], dist)
        return best

    def occluded(self, origins: np.ndarray, dirs: np.ndarray, max_dist, poses: list) -> np.ndarray:
        """(M,) bool: shadow rays (as :meth:`hit_distance`) blocked by an instance before
        ``max_dist`` (m; inf for a directional light)."""
        return np.isfinite(self.hit_distance(origins, dirs, poses, max_dist, any_hit=True))
