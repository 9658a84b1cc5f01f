"""The photographic look of ``so3pose synth --appearance photo``: lights, shading, camera.

Per image, :func:`draw_photo` draws (from the image's generator):

- a room: the table (z = 0 of the world frame, z up) with a photograph-like texture, a floor
  0.65-0.8 m below it, and a back wall behind the objects with, half the time, a side wall
  (:mod:`so3pose.data.textures`); the clutter objects get random solid textures;
- 2-3 lights (directional or point) of random colour temperature (2700-6500 K) and intensity,
  on the camera's side of the objects, and a tinted ambient term; the main light casts
  shadows, each fill light half the time;
- a material per object (Blinn-Phong specular strength and shininess) and per plane;
- the camera's effects (:class:`CameraEffects`).

:func:`shade` lights a render's :class:`~so3pose.data.render.GBuffer` in linear RGB: ambient +
Lambert + normalised Blinn-Phong per light, with cast shadows (a shadow ray per lit pixel and
light against the objects, by :meth:`Renderer.occluded`, and analytically against the planes),
softened by a small image-space blur. :func:`develop` turns that radiance into the camera's
uint8 RGB. Depth is never touched.

Frames: lights, points and normals in the camera frame (x right, y down, z forward), metres.
Colours: albedos and textures are sRGB in [0, 1]; shading is done in linear RGB.
"""

from dataclasses import dataclass, field

import cv2
import numpy as np

from so3pose.data.render import GroundPlane, Renderer, RenderOutput
from so3pose.data.textures import SolidTexture, plane_texture, solid_texture

__all__ = [
    "CameraEffects",
    "Look",
    "Material",
    "PhotoLight",
    "develop",
    "draw_photo",
    "kelvin_to_rgb",
    "shade",
]

SHADOW_OFFSET = 1e-3
"""Shadow rays start this far (m) off the surface, along the normal, against self-shadowing."""


@dataclass
class PhotoLight:
    """A light of the photo look (camera frame).

    Attributes:
        color: (3,) linear RGB irradiance on a surface facing it (at ``ref_dist`` for a point
            light): colour temperature times intensity.
        direction: (3,) unit vector towards a directional light, or None for a point light.
        position: (3,) point light position, metres, or None.
        ref_dist: point light: the irradiance falls as ``(ref_dist / distance)^2``, m.
        shadows: cast shadow rays for this light.
        softness: Gaussian sigma (px) of the shadow edge blur.
    """

    color: np.ndarray
    direction: np.ndarray | None = None
    position: np.ndarray | None = None
    ref_dist: float = 1.0
    shadows: bool = True
    softness: float = 1.0


@dataclass
class Material:
    """Blinn-Phong specular term ``specular (s + 8) / 8 max(0, n . h)^s``, s = shininess."""

    specular: float = 0.0
    shininess: float = 10.0


@dataclass
class CameraEffects:
    """What the colour camera does to the scene radiance (:func:`develop`), in this order."""

    exposure: float = 1.0
    """Multiplier of the auto exposure (log-average luminance to 0.18)."""
    auto_white_balance: float = 0.0
    """Share (0-1) of the grey-world correction the camera applies to the light's colour."""
    white_balance: np.ndarray = field(default_factory=lambda: np.ones(3))
    """(3,) per-channel gains after it (the camera's white balance error)."""
    vignetting: float = 0.0
    """Brightness falls as ``1 - vignetting r^2``, r = 1 at the image corner."""
    defocus_px: float = 0.0
    """Gaussian blur sigma, pixels (0: none)."""
    motion_px: float = 0.0
    """Length of a linear motion blur, pixels (< 1: none), at angle ``motion_angle`` rad."""
    motion_angle: float = 0.0
    shot_noise: float = 0.0
    """Variance of the photon noise per unit linear signal (full scale 1)."""
    read_noise: float = 0.0
    """Std of the signal-independent noise, linear full scale."""
    gamma: float = 2.2
    """Tone curve ``x^(1/gamma)`` of the camera."""
    contrast: float = 1.0
    """S-curve after it, ``y^c / (y^c + (1 - y)^c)`` (1: none)."""
    saturation: float = 1.0
    """Colour saturation gain after the tone curve."""
    jpeg_quality: int = 0
    """JPEG quality of the stored image (0: plain rounding to uint8)."""
    seed: int = 0
    """Seed of the noise."""


@dataclass
class Look:
    """Everything :func:`shade` and :func:`develop` need beyond the render."""

    lights: list[PhotoLight]
    ambient: np.ndarray
    """(3,) linear RGB ambient irradiance."""
    materials: list[Material]
    """One per instance, in the order of the render's poses."""
    plane_materials: list[Material]
    """One per plane, in the order given to the render."""
    planes: list[GroundPlane] = field(default_factory=list)
    """The planes (they shadow each other, analytically)."""
    textures: dict[int, SolidTexture] = field(default_factory=dict)
    """Instance index -> solid texture replacing the mesh colours (the clutter)."""
    camera: CameraEffects = field(default_factory=CameraEffects)


def kelvin_to_rgb(kelvin: float) -> np.ndarray:
    """(3,) linear RGB of a black body at ``kelvin`` (1000-40000 K), luminance 1.

    Tanner Helland's fit of the sRGB colour of black-body light, decoded to linear RGB.
    """
    t = np.clip(kelvin, 1000.0, 40000.0) / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = (
        99.4708025861 * np.log(t) - 161.1195681661
        if t <= 66
        else 288.1221695283 * (t - 60) ** -0.0755148492
    )
    b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * np.log(t - 10) - 305.0447927307)
    rgb = _to_linear(np.clip([r, g, b], 0, 255) / 255.0)
    return rgb / float(rgb @ [0.2126, 0.7152, 0.0722])


def _norm(x: np.ndarray) -> np.ndarray:
    """Row norms of (M, 3)."""
    return np.sqrt(np.einsum("ij,ij->i", x, x))


_LINEAR = (np.arange(4096, dtype=np.float32) / 4095) ** np.float32(2.2)


def _to_linear(srgb) -> np.ndarray:
    """sRGB-like values in [0, 1] -> linear (power 2.2), float32, by a 4096-entry table."""
    return _LINEAR[(np.clip(np.asarray(srgb, np.float32), 0, 1) * 4095 + 0.5).astype(np.int32)]


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _rz(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def _room(rng, R_cw, t_cw, cam_pos, feet) -> tuple[list[GroundPlane], list[Material]]:
    """Table, floor and walls (world: table z = 0) as camera-frame planes, with materials.

    ``feet``: (centre (2,), radius) of every object's footprint on the table, metres.
    """
    centre = np.mean([c for c, _ in feet], axis=0)
    spread = max(float(np.linalg.norm(c - centre)) + r for c, r in feet)
    planes, mats = [], []

    def add(R_wp, p_w, half, surface, size, tile, mat):
        tex = plane_texture(rng, surface, size)
        R_cp, t_cp = R_cw @ R_wp, R_cw @ p_w + t_cw
        planes.append(GroundPlane(R_cp, t_cp, half, tex, tile, (tile / 2, tile / 2)))
        mats.append(mat)

    half = spread + rng.uniform(0.3, 0.9)
    table_at = np.array([*(centre + rng.uniform(-0.3, 0.3, 2) * (half - spread)), 0.0])
    table_mat = Material(rng.uniform(0.0, 0.3), _log_uniform(rng, 5, 80))
    add(_rz(rng.uniform(0, 2 * np.pi)), table_at, half, "table", 1024, 2 * half, table_mat)
    floor = np.array([*centre, -rng.uniform(0.65, 0.8)])
    matte = Material(rng.uniform(0.0, 0.05), 5.0)
    add(_rz(rng.uniform(0, 2 * np.pi)), floor, 6.0, "floor", 512, rng.uniform(0.8, 2.0), matte)
    back = centre - cam_pos[:2]
    back /= np.linalg.norm(back)
    for k in range(1 + int(rng.random() < 0.5)):
        a = rng.uniform(-0.4, 0.4) + (0.0 if k == 0 else rng.choice([-1, 1]) * np.pi / 2)
        u = _rz(a)[:2, :2] @ back  # from the objects towards the wall
        dist = spread + rng.uniform(0.1, 5.0)  # past 3.5 m from the camera: no depth (far rooms)
        n_w = np.array([-u[0], -u[1], 0.0])  # the wall's normal, facing the objects
        if (cam_pos[:2] - centre) @ u > dist - 0.3:
            continue  # the camera would stand behind (or in) this wall
        x_w = np.array([u[1], -u[0], 0.0])
        R_wp = np.stack([x_w, np.cross(n_w, x_w), n_w], axis=1)
        wall_half = rng.uniform(1.5, 3.0)
        p_w = np.array([*(centre + u * dist), floor[2] + wall_half])
        add(R_wp, p_w, wall_half, "wall", 768, 2 * wall_half, matte)
    return planes, mats


def _lights(rng, R_cw, t_cw, cam_pos, centre) -> tuple[list[PhotoLight], np.ndarray]:
    """2-3 lights from above, on the camera's side of ``centre`` (world), in the camera frame:
    the main one casts shadows, each fill light half the time (and softer ones)."""
    lights = []
    toward_cam = np.arctan2(*(cam_pos[:2] - centre[:2])[::-1])
    for k in range(int(rng.integers(2, 4))):
        el = rng.uniform(np.radians(40 if k == 0 else 15), np.radians(88))
        az = toward_cam + rng.uniform(-np.pi / 2, np.pi / 2)
        dirw = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        power = (1.0 if k == 0 else rng.uniform(0.15, 0.6)) * rng.uniform(0.7, 1.3)
        color = kelvin_to_rgb(rng.uniform(2700, 6500)) * power
        soft = rng.uniform(0.5, 3.0) if k == 0 else rng.uniform(1.5, 5.0)  # fills: larger
        shadows = k == 0 or rng.random() < 0.5
        if rng.random() < 0.35:
            d_cam = R_cw @ dirw
            lights.append(PhotoLight(color, direction=d_cam, shadows=shadows, softness=soft))
        else:
            dist = rng.uniform(1.2, 3.0)
            pos = R_cw @ (centre + dist * dirw) + t_cw
            lights.append(PhotoLight(color, None, pos, dist, shadows, soft))
    ambient = kelvin_to_rgb(rng.uniform(3000, 9000)) * rng.uniform(0.12, 0.4)
    return lights, ambient


def _camera(rng) -> CameraEffects:
    return CameraEffects(
        exposure=_log_uniform(rng, 0.45, 1.3),
        auto_white_balance=float(rng.uniform(0.2, 0.7)),
        white_balance=rng.uniform(0.85, 1.15, 3),
        vignetting=float(rng.uniform(0.0, 0.45)),
        defocus_px=float(rng.uniform(0.0, 1.2)),
        motion_px=float(rng.uniform(1.0, 5.0)) if rng.random() < 0.3 else 0.0,
        motion_angle=float(rng.uniform(0, np.pi)),
        shot_noise=float(rng.uniform(0.0005, 0.004)),
        read_noise=float(rng.uniform(0.002, 0.01)),
        gamma=float(rng.uniform(1.8, 2.4)),
        contrast=float(rng.uniform(1.0, 1.6)),
        saturation=float(rng.uniform(1.0, 1.6)),
        jpeg_quality=int(rng.integers(55, 96)) if rng.random() < 0.5 else 0,
        seed=int(rng.integers(2**31)),
    )


def draw_photo(rng, R_cam_world, t_cam_world, cam_pos, feet, radii, n_gt, height, width, room=True):
    """Draw the photo look of one scene.

    Args:
        rng: the image's generator.
        R_cam_world, t_cam_world: (3, 3), (3,) world -> camera (world: table z = 0, z up).
        cam_pos: (3,) camera centre in the world, m.
        feet: per instance (all poses, ground truth first) ``(centre (2,), radius)`` of its
            footprint on the table, m.
        radii: per instance bounding radius of its mesh, m.
        n_gt: the first ``n_gt`` instances are ground truth (they keep their colours).
        height, width: image size, px.
        room: the table, floor and walls (with depth); False: a photograph-like wall texture
            as the background image only (``--background image``).

    Returns:
        dict with ``plane`` (list of :class:`GroundPlane`), ``background`` (H, W, 3) uint8
        where nothing is hit, and ``look`` (:class:`Look`).
    """
    planes, plane_mats = _room(rng, R_cam_world, t_cam_world, cam_pos, feet) if room else ([], [])
    centre = np.array([*np.mean([c for c, _ in feet], axis=0), 0.0])
    lights, ambient = _lights(rng, R_cam_world, t_cam_world, cam_pos, centre)
    mats = [Material(_log_uniform(rng, 0.02, 0.6), _log_uniform(rng, 5, 200)) for _ in feet]
    textures = {i: solid_texture(rng, radii[i]) for i in range(n_gt, len(feet))}
    if room:  # seen only past the walls' edges: far and dim
        bg = cv2.resize(plane_texture(rng, "wall", 64), (width, height)) // 3
    else:
        bg = cv2.resize(plane_texture(rng, "wall", 256), (width, height))
    look = Look(lights, ambient, mats, plane_mats, planes, textures, _camera(rng))
    return dict(plane=planes, background=bg, look=look)


def _planes_block(o: np.ndarray, d: np.ndarray, far: np.ndarray, planes) -> np.ndarray:
    """(M,) bool: rays (camera frame) that cross one of the square planes before ``far``."""
    blocked = np.zeros(len(o), bool)
    for pl in planes:
        n, tp = pl.R_cam_plane[:, 2], pl.t_cam_plane
        h = o @ n - tp @ n  # signed height of the origins above the plane
        nd = d @ n
        cross = np.nonzero((h * nd < 0) & ~blocked)[0]  # heading towards the plane
        s = -h[cross] / nd[cross]
        q = (o[cross] + s[:, None] * d[cross] - tp) @ pl.R_cam_plane[:, :2]
        blocked[cross] = (s < far[cross]) & (np.abs(q) <= pl.half_size).all(1)
    return blocked


def _soften(vis: np.ndarray, idx: np.ndarray, shape, sigma: float) -> np.ndarray:
    """Blur a per-pixel visibility (values at flat pixels ``idx``) in the image, sigma px."""
    if sigma < 0.3:
        return vis
    img = np.ones(shape[0] * shape[1], np.float32)
    img[idx] = vis
    img = cv2.GaussianBlur(img.reshape(shape), (0, 0), sigma)
    return img.ravel()[idx]


def _block_corners(idx: np.ndarray, depth: np.ndarray, W: int):
    """Per hit pixel, the index (into ``idx``) of its 2x2 block's corner pixel, -1 where that
    corner shows nothing or a surface more than 1 % nearer or farther (silhouettes).

    Args:
        idx: (M,) flat indices of the hit pixels; depth: (H*W,) metres.
    """
    vv, uu = np.divmod(idx, W)
    corner = (vv - vv % 2) * W + (uu - uu % 2)
    pos = np.full(depth.shape, -1, np.int32)
    pos[idx] = np.arange(len(idx), dtype=np.int32)
    src = pos[corner]
    src[np.abs(depth[corner] - depth[idx]) > 0.01 * depth[idx]] = -1
    return src


def shade(out: RenderOutput, K: np.ndarray, renderer: Renderer, poses: list, look: Look):
    """Linear RGB radiance (H, W, 3) float32 of a render made with ``gbuffer=True``.

    Shadow rays are cast at half resolution (from the even pixels, copied to their 2x2 block)
    except at depth discontinuities, where each pixel casts its own (:func:`_block_corners`),
    then blurred by each light's ``softness``.

    Args:
        out: the render; ``out.gbuffer`` must be set.
        K: (3, 3) intrinsics of the render.
        renderer: the renderer that made it (its meshes cast the shadows).
        poses: the render's instances ``(key, R, t)``, camera frame.
        look: lights, materials, textures (:class:`Look`).
    """
    g = out.gbuffer
    if g is None:
        raise ValueError("shade needs a render made with gbuffer=True")
    H, W = out.depth.shape
    depth = out.depth.ravel()
    idx = np.flatnonzero(depth > 0)
    inst = out.inst_mask.ravel()[idx]
    alb = g.albedo.reshape(-1, 3)[idx]
    for i, tex in look.textures.items():
        sel = np.flatnonzero(inst == i)
        if len(sel):
            alb[sel] = tex(g.p_obj.reshape(-1, 3)[idx[sel]])
    rad = np.zeros((H * W, 3), np.float32)
    bg = np.flatnonzero(depth == 0)
    rad[bg] = _to_linear(g.albedo.reshape(-1, 3)[bg]) * np.float32(0.35)  # as seen
    alb = _to_linear(alb)
    vv, uu = np.divmod(idx, W)
    p = (
        np.stack(
            [(uu + 0.5 - K[0, 2]) / K[0, 0], (vv + 0.5 - K[1, 2]) / K[1, 1], np.ones(len(idx))], 1
        ).astype(np.float32)
        * depth[idx, None]
    )
    n = g.normal.reshape(-1, 3)[idx]
    v = -p / _norm(p)[:, None]
    mats = look.materials + look.plane_materials
    mat_id = np.where(inst >= 0, inst, len(look.materials) + g.plane_id.ravel()[idx])
    ks = np.array([m.specular for m in mats], np.float32)[mat_id]
    sh = np.array([m.shininess for m in mats], np.float32)[mat_id]
    acc = alb * np.asarray(look.ambient, np.float32)
    corner = _block_corners(idx, depth, W)
    self_ = np.arange(len(idx), dtype=np.int32)
    for light in look.lights:
        if light.position is None:
            ld = np.broadcast_to(np.asarray(light.direction, np.float32), p.shape)
            dist = np.full(len(p), np.inf, np.float32)
            irr: np.ndarray | np.float32 = np.float32(1.0)
        else:
            lv = np.asarray(light.position, np.float32) - p
            dist = _norm(lv)
            ld = lv / dist[:, None]
            irr = (np.float32(light.ref_dist) / dist) ** 2
        ndl = np.einsum("ij,ij->i", n, ld)
        lit = ndl > 0
        vis = lit.astype(np.float32)
        if light.shadows and lit.any():
            src = np.where((corner >= 0) & lit[corner], corner, self_)  # whose ray to use
            cast = np.flatnonzero(lit & (src == self_))
            o = p[cast] + np.float32(SHADOW_OFFSET) * n[cast]
            blocked = renderer.occluded(o, ld[cast], dist[cast], poses)
            blocked |= _planes_block(o, ld[cast], dist[cast], look.planes)
            vis[cast] = ~blocked
            vis = np.where(lit, vis[src], 0)
            vis = _soften(vis, idx, (H, W), light.softness) * lit
        hv = ld + v
        hv /= _norm(hv)[:, None]
        spec = ks * (sh + 8) / 8 * np.clip(np.einsum("ij,ij->i", n, hv), 0, 1) ** sh
        w = vis * irr
        color = np.asarray(light.color, np.float32)
        acc += (alb * (w * np.clip(ndl, 0, None))[:, None] + (w * spec)[:, None]) * color
    rad[idx] = acc
    return rad.reshape(H, W, 3)


def _motion_kernel(length: float, angle: float) -> np.ndarray:
    size = int(np.ceil(length)) | 1
    k = np.zeros((size, size), np.float32)
    c = size // 2
    d = np.array([np.cos(angle), np.sin(angle)]) * (length - 1) / 2
    cv2.line(k, (round(c - d[0]), round(c - d[1])), (round(c + d[0]), round(c + d[1])), 1.0)
    return k / k.sum()


def develop(radiance: np.ndarray, cam: CameraEffects) -> np.ndarray:
    """(H, W, 3) uint8 RGB the camera stores for a linear radiance image (H, W, 3).

    Auto exposure (log-average luminance to 0.18) times ``exposure``, white balance (part
    grey-world correction, part error),
    vignetting, defocus and motion blur, shot + read noise, tone curve, saturation, then
    rounding or a JPEG round trip.
    """
    H, W = radiance.shape[:2]
    x: np.ndarray = radiance.astype(np.float32)
    lum = x @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    key = float(np.exp(np.log(lum + 1e-4).mean()))
    mean = x.reshape(-1, 3).mean(0) + 1e-6
    awb = (mean.mean() / mean) ** np.float32(cam.auto_white_balance)
    gains = awb * np.asarray(cam.white_balance, np.float32) * np.float32(0.18 / key * cam.exposure)
    x = x * gains.astype(np.float32)
    ry = ((np.arange(H, dtype=np.float32) + 0.5 - H / 2) / (H / 2)) ** 2
    rx = ((np.arange(W, dtype=np.float32) + 0.5 - W / 2) / (W / 2)) ** 2
    r2 = (ry[:, None] * H**2 + rx[None, :] * W**2) / (H**2 + W**2)  # 1 at the corners
    x *= (1 - cam.vignetting * r2)[..., None]
    if cam.defocus_px >= 0.3:
        x = cv2.GaussianBlur(x, (0, 0), cam.defocus_px)
    if cam.motion_px >= 1.0:
        x = cv2.filter2D(x, -1, _motion_kernel(cam.motion_px, cam.motion_angle))
    rng = np.random.default_rng(cam.seed)
    x = np.clip(x, 0, None)
    x += rng.standard_normal(x.shape, dtype=np.float32) * np.sqrt(
        cam.shot_noise * x + cam.read_noise**2
    )
    curve = (np.arange(4096, dtype=np.float64) / 4095) ** (1 / cam.gamma)
    if cam.contrast != 1.0:
        curve = curve**cam.contrast / (curve**cam.contrast + (1 - curve) ** cam.contrast)
    y: np.ndarray = curve.astype(np.float32)[(np.clip(x, 0, 1) * 4095 + 0.5).astype(np.int32)]
    grey = y.mean(axis=2, keepdims=True)
    y = grey + (y - grey) * np.float32(cam.saturation)
    img = (np.clip(y, 0, 1) * 255 + 0.5).astype(np.uint8)
    if cam.jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, cam.jpeg_quality])
        decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else None
        if decoded is not None:
            img = np.ascontiguousarray(decoded[..., ::-1])
    return img
