"""Photograph-like procedural textures for ``so3pose synth --appearance photo``.

Plane textures are (S, S, 3) uint8 sRGB images laid once over a table, a wall or a floor
(:class:`so3pose.data.render.GroundPlane`): wood grain, fabric or carpet (noise at several
scales with flecks), painted walls and plain laminate, with printed-paper-like sheets, posters
and a marker-board-like rectangle on top. No regular patterns: every scale is random noise.
:class:`SolidTexture` colours a mesh without texture coordinates from its object-frame points.

Every function takes an explicit ``np.random.Generator`` (deterministic given its seed).
"""

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

__all__ = ["SolidTexture", "plane_texture", "random_color", "solid_texture"]

_WOODS = np.array([[196, 150, 100], [120, 78, 48], [160, 92, 58], [150, 138, 120], [90, 60, 40]])


def random_color(rng: np.random.Generator, sat: tuple = (0.1, 0.8), val: tuple = (0.2, 0.95)):
    """(3,) float RGB in [0, 255] of a uniform hue and the given saturation and value ranges."""
    hsv = np.array([[[rng.uniform(0, 180), rng.uniform(*sat) * 255, rng.uniform(*val) * 255]]])
    return cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32)


def _noise(rng: np.random.Generator, shape: tuple[int, int], cells: tuple[int, int]):
    """(H, W) float32 smooth noise in about [-1, 1]: a random grid of ``cells`` upsampled."""
    grid = rng.uniform(-1, 1, (max(cells[0], 2), max(cells[1], 2))).astype(np.float32)
    return cv2.resize(grid, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)


def _fbm(rng: np.random.Generator, size: int, cells: int, octaves: int = 4) -> np.ndarray:
    """(size, size) float32 noise at ``octaves`` scales from ``cells`` per side, halving weights."""
    out = np.zeros((size, size), np.float32)
    for k in range(octaves):
        c = min(cells * 2**k, size // 2)
        out += 0.5**k * _noise(rng, (size, size), (c, c))
    return out / 1.9


def _wood(rng: np.random.Generator, size: int) -> np.ndarray:
    """Wood grain: faint warped growth rings along x, fine streaks, a random wood colour."""
    base = _WOODS[rng.integers(len(_WOODS))] * rng.uniform(0.8, 1.15, 3)
    y = np.linspace(0, 1, size, dtype=np.float32)[:, None]
    warp = _fbm(rng, size, 2, 3) * rng.uniform(0.5, 1.5)
    rings = np.sin(2 * np.pi * (rng.uniform(2, 8) * y + warp)) * 0.5 + 0.5
    grain = sum(
        0.5**k * _noise(rng, (size, size), (size // 2**k, int(rng.integers(2, 6))))
        for k in range(1, 4)
    )
    light = 1 - rng.uniform(0.05, 0.2) * rings ** rng.uniform(1, 3)
    light += rng.uniform(0.06, 0.15) * grain + 0.05 * _fbm(rng, size, 3)
    return base * light[..., None]


def _fabric(rng: np.random.Generator, size: int) -> np.ndarray:
    """Fabric or carpet: noise at four scales, fine grain and flecks of a second colour."""
    base = random_color(rng, (0.05, 0.6), (0.15, 0.8))
    light = 1 + rng.uniform(0.05, 0.2) * _fbm(rng, size, int(rng.integers(2, 6)))
    grain = rng.normal(0, rng.uniform(0.04, 0.15), (size, size)).astype(np.float32)
    light += cv2.GaussianBlur(grain, (0, 0), rng.uniform(0.5, 1.2))
    img = base * light[..., None]
    flecks = rng.random((size, size)) < rng.uniform(0.0, 0.08)
    img[flecks] = img[flecks] * 0.4 + 0.6 * random_color(rng)
    return img


def _plain(rng: np.random.Generator, size: int) -> np.ndarray:
    """Paint or laminate: one colour with faint large-scale shading and fine noise."""
    base = random_color(rng, (0.0, 0.45), (0.35, 0.95))
    light = 1 + rng.uniform(0.02, 0.08) * _fbm(rng, size, 2, 3)
    light += rng.normal(0, 0.015, (size, size)).astype(np.float32)
    return base * light[..., None]


def _quad(rng: np.random.Generator, size: int, lo: float, hi: float):
    """(4, 2) int32 corners of a rotated rectangle of sides in [lo, hi] x size, inside."""
    w, h = rng.uniform(lo, hi, 2) * size
    c = rng.uniform(0.15, 0.85, 2) * size
    a = rng.uniform(-0.5, 0.5)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    corners = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2 @ rot.T + c
    return corners.astype(np.int32), rot, c, (w, h)


def _paper(rng: np.random.Generator, img: np.ndarray, poster: bool = False) -> None:
    """A printed sheet (text-like lines of dashes, a picture block) or a poster, in place."""
    size = img.shape[0]
    q, rot, c, (w, h) = _quad(rng, size, *((0.15, 0.35) if poster else (0.08, 0.22)))
    paper = random_color(rng, (0.0, 0.15), (0.8, 1.0))
    cv2.fillConvexPoly(img, q, paper.tolist(), cv2.LINE_AA)
    if poster:  # a blurry photograph-like picture over most of the sheet
        pic = np.stack([_fbm(rng, 64, 2, 3) for _ in range(3)], -1) * 90 + random_color(rng)
        m = np.zeros(img.shape[:2], np.uint8)
        cv2.fillConvexPoly(m, ((q - c) * 0.85 + c).astype(np.int32), 1)
        ys, xs = np.nonzero(m)
        uv = ((np.stack([xs, ys], 1) - c) @ rot / [w, h] + 0.5) * 63
        img[ys, xs] = pic[
            np.clip(uv[:, 1], 0, 63).astype(int), np.clip(uv[:, 0], 0, 63).astype(int)
        ]
        return
    ink = random_color(rng, (0.0, 0.6), (0.0, 0.4)).tolist()
    step = max(h / rng.uniform(10, 30), 2.0)
    for y in np.arange(-h / 2 + step, h / 2 - step, step):
        x = -w / 2 + 0.1 * w
        while x < 0.4 * w:
            length = rng.uniform(0.02, 0.15) * w
            p0, p1 = rot @ [x, y] + c, rot @ [min(x + length, 0.4 * w), y] + c
            cv2.line(img, tuple(p0.astype(int)), tuple(p1.astype(int)), ink, 1, cv2.LINE_AA)
            x += length + rng.uniform(0.01, 0.04) * w


def _marker_board(rng: np.random.Generator, img: np.ndarray) -> None:
    """A whiteboard: light rectangle, metal frame, a few marker scribbles (random walks)."""
    size = img.shape[0]
    q, rot, c, (w, h) = _quad(rng, size, 0.3, 0.6)
    cv2.fillConvexPoly(img, q, (random_color(rng, (0, 0.05), (0.85, 1.0))).tolist(), cv2.LINE_AA)
    cv2.polylines(img, [q], True, [170, 172, 175], max(size // 200, 2), cv2.LINE_AA)
    for _ in range(int(rng.integers(0, 6))):
        pts = np.cumsum(rng.normal(0, 0.03, (int(rng.integers(5, 30)), 2)), 0)
        pts = (np.clip(pts + rng.uniform(-0.3, 0.3, 2), -0.45, 0.45) * [w, h]) @ rot.T + c
        colour = random_color(rng, (0.6, 1.0), (0.2, 0.7)).tolist()
        cv2.polylines(img, [pts.astype(np.int32)], False, colour, 2, cv2.LINE_AA)


def _furniture(rng: np.random.Generator, img: np.ndarray) -> None:
    """A dark shape standing on the floor (shelf, cabinet, chair): a shaded block at row 0,
    which a wall's frame puts at the floor (its plane y axis points up)."""
    size = img.shape[0]
    w, h = rng.uniform(0.1, 0.4) * size, rng.uniform(0.15, 0.45) * size
    x0 = rng.uniform(0, size - w)
    block = img[: int(h), int(x0) : int(x0 + w)]
    fade = rng.uniform(0.5, 1.0)
    shade = np.linspace(fade, 1.0, block.shape[0], dtype=np.float32)[:, None, None]
    colour = random_color(rng, (0.0, 0.5), (0.05, 0.35))
    block[:] = colour * shade * (1 + 0.1 * _noise(rng, block.shape[:2], (4, 4)))[..., None]


def plane_texture(rng: np.random.Generator, surface: str, size: int = 512) -> np.ndarray:
    """(size, size, 3) uint8 sRGB texture of a ``table``, ``wall`` or ``floor``."""
    makers = {
        "table": ((_wood, _fabric, _plain), (0.65, 0.15, 0.2)),
        "wall": ((_plain, _fabric, _wood), (0.7, 0.2, 0.1)),
        "floor": ((_fabric, _wood, _plain), (0.6, 0.3, 0.1)),
    }[surface]
    img = makers[0][rng.choice(3, p=makers[1])](rng, size).astype(np.float32)
    if surface == "table":
        for _ in range(int(rng.integers(0, 4))):
            _paper(rng, img)
    elif surface == "wall":
        for _ in range(int(rng.integers(0, 4))):
            _furniture(rng, img)
        if rng.random() < 0.4:
            _marker_board(rng, img)
        for _ in range(int(rng.integers(0, 4))):
            _paper(rng, img, poster=bool(rng.random() < 0.5))
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


@dataclass
class SolidTexture:
    """A colour field over object-frame space (m): ``colour(p)`` for meshes without UVs.

    Two random colours mixed by trilinear noise of cell ``cell`` m, and optionally a label band
    of a third colour between two heights along a random axis.
    """

    lattice: np.ndarray
    """(G, G, G) float32 mixing weights in [0, 1], wrapped."""
    colors: np.ndarray
    """(3, 3) float32 sRGB colours in [0, 1]: the two mixed, the band's."""
    cell: float
    band_axis: np.ndarray
    """(3,) unit axis of the band (object frame)."""
    band: tuple[float, float]
    """Band limits along the axis, m; empty (lo > hi) for none."""

    def __call__(self, p_obj: np.ndarray) -> np.ndarray:
        """(M, 3) float32 sRGB colours in [0, 1] at object-frame points (M, 3), metres."""
        coords = (np.asarray(p_obj, np.float64) / self.cell).T
        w = ndimage.map_coordinates(self.lattice, coords, order=1, mode="grid-wrap")
        out = self.colors[0] + (self.colors[1] - self.colors[0]) * w[:, None]
        h = np.asarray(p_obj) @ self.band_axis
        inside = (h > self.band[0]) & (h < self.band[1])
        out[inside] = self.colors[2]
        return out.astype(np.float32)


def solid_texture(rng: np.random.Generator, radius: float) -> SolidTexture:
    """A random :class:`SolidTexture` for an object of bounding radius ``radius`` (m)."""
    lattice = (rng.random((8, 8, 8)) - 0.5) * rng.uniform(1.0, 4.0) + 0.5
    lattice = np.clip(lattice, 0, 1).astype(np.float32)
    colors = np.stack([random_color(rng) for _ in range(3)]) / 255.0
    axis = rng.normal(size=3)
    lo = rng.uniform(-radius, radius)
    band = (lo, lo + rng.uniform(0.1, 0.8) * radius) if rng.random() < 0.5 else (1.0, -1.0)
    cell = radius * rng.uniform(0.1, 0.6)
    return SolidTexture(lattice, colors.astype(np.float32), cell, axis / np.linalg.norm(axis), band)
