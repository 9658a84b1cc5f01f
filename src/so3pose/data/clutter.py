"""Desk-like placement of many objects on a table: touching one another, some stacked.

World frame: the table is the plane z = 0, z up, metres. An object is moved along a straight
line (sideways towards an object already placed, or straight down onto the pile) until it
touches something. The contact is found with the renderer's ray caster: rays from points on
the moving mesh's convex hull (vertices, and along edges and faces at most 1 cm apart) along
the motion against the placed meshes, and from the placed meshes' hull points backwards
against the moving one; the shortest hit is the distance to contact. Contacts between those
points and faces are exact; one between two edges can overlap by a fraction of a millimetre
(the points are 1 cm apart). No physics: a stacked object rests where it first touches
(sometimes on an edge of the object below).
"""

from collections.abc import Callable

import numpy as np

from so3pose.data.render import Renderer

__all__ = ["CLEARANCE", "place_desk", "resting_rotation", "sweep_distance"]

CLEARANCE = 5e-4
"""Gap left at each contact (and above the table), metres, so that surfaces do not coincide."""
STACK_PROB = 0.25
"""Share of the objects (after the first) dropped onto the pile rather than slid against it."""
FREE_PROB = 0.35
"""Share set down on their own beside the pile (touching nothing)."""


def resting_rotation(rng: np.random.Generator, hull: np.ndarray) -> np.ndarray:
    """(3, 3) object-to-world rotation lying on one of its six axis-aligned sides, random yaw.

    The side is drawn with probability proportional to its bounding-box footprint (the large
    sides are the stable ones): a box lies flat more often than on its end.
    """
    ext = hull.max(0) - hull.min(0)
    areas = np.array([ext[1] * ext[2], ext[0] * ext[2], ext[0] * ext[1]]).repeat(2)
    k = int(rng.choice(6, p=areas / areas.sum()))
    axis, sign = k // 2, 1.0 if k % 2 == 0 else -1.0
    up = np.zeros(3)
    up[axis] = sign  # this object axis points up: rotate it onto world z
    a = np.cross(up, [0.0, 0.0, 1.0])
    if np.linalg.norm(a) < 1e-9:
        R0 = np.eye(3) if sign > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        a /= np.linalg.norm(a)
        A = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        R0 = np.eye(3) + A + A @ A  # 90 deg about a: sin = 1, 1 - cos = 1
    yaw = rng.uniform(0, 2 * np.pi)
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1.0]])
    return Rz @ R0


def sweep_distance(renderer: Renderer, moving: tuple, placed: list, d: np.ndarray) -> float:
    """Distance (m) the posed mesh ``moving`` can travel along unit ``d`` before touching one
    of ``placed`` (inf if it never does); poses ``(key, R, t)`` in one frame."""
    if not placed:
        return float("inf")
    d = np.asarray(d, np.float64)
    key, R, t = moving
    hull = renderer.hull_points(key) @ R.T + t
    forward = renderer.hit_distance(hull, np.broadcast_to(d, hull.shape), placed)
    others = np.concatenate([renderer.hull_points(k) @ Ro.T + to for k, Ro, to in placed])
    backward = renderer.hit_distance(others, np.broadcast_to(-d, others.shape), [moving])
    return float(min(forward.min(), backward.min()))


def _footprint(hull: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (2,) and radius (m) of a posed hull's footprint on the table (x, y)."""
    p = (hull @ R.T + t)[:, :2]
    centre = (p.max(0) + p.min(0)) / 2
    return centre, float(np.linalg.norm(p - centre, axis=1).max())


def _free_spot(rng, feet: list[tuple[np.ndarray, float]], r: float) -> np.ndarray | None:
    """A footprint centre near the placed ones whose circle of radius ``r`` overlaps none
    (gaps of 0-5 cm), or None after 30 tries."""
    centre = np.mean([c for c, _ in feet], axis=0)
    spread = max(float(np.linalg.norm(c - centre)) + rk for c, rk in feet) + r + 0.05
    for _ in range(30):
        xy = centre + rng.uniform(-spread, spread, 2)
        if all(np.linalg.norm(xy - c) >= rk + r + 0.005 for c, rk in feet):
            return xy
    return None


def place_desk(
    rng: np.random.Generator,
    renderer: Renderer,
    keys: list[int],
    rotate: Callable[[np.random.Generator], np.ndarray],
    n_gt: int,
    stack_gt: bool = False,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """World poses ``(R, t)`` of ``keys`` resting on the table, touching, some stacked.

    The objects are set down in a random order. The first sits at the origin; each next one
    is, at random, dropped from above onto a placed object (``STACK_PROB``), set down near the
    others touching none (``FREE_PROB``), or else slid sideways towards a placed object until
    it touches the pile.

    Args:
        rng: random generator.
        renderer: holds the meshes of ``keys`` (its ray caster finds the contacts).
        keys: mesh keys; the first ``n_gt`` are ground-truth objects, the rest clutter.
        rotate: rotation law of the ground-truth objects (``rng -> (3, 3)``); clutter lies on
            one of its sides (:func:`resting_rotation`).
        n_gt: number of ground-truth objects at the start of ``keys``.
        stack_gt: whether ground-truth objects may be stacked (sensible for upright ones).

    Returns:
        one ``(R (3, 3), t (3,))`` per key, in the order of ``keys``, ``x_world = R x_obj + t``.
    """
    poses: list = [None] * len(keys)
    placed: list[tuple[int, np.ndarray, np.ndarray]] = []
    feet: list[tuple[np.ndarray, float]] = []  # footprints of the placed objects
    down = np.array([0.0, 0.0, -1.0])
    for i in rng.permutation(len(keys)):
        key = keys[i]
        hull = renderer.hull(key)
        R = rotate(rng) if i < n_gt else resting_rotation(rng, hull)
        c, r = _footprint(hull, R, np.zeros(3))
        rest = -(hull @ R.T)[:, 2].min() + CLEARANCE  # t_z resting on the table
        u = rng.random()
        if not placed:
            t = np.array([*(-c), rest])
        else:
            j = int(rng.integers(len(placed)))
            c_j, r_j = feet[j]
            reach = max(float(np.linalg.norm(ck - c_j)) + rk for ck, rk in feet)
            if u < STACK_PROB and (stack_gt or i >= n_gt):
                top = max(float((renderer.hull(k) @ Rk.T + tk)[:, 2].max()) for k, Rk, tk in placed)
                t = np.array([*(c_j + rng.normal(0, 0.25 * r_j, 2) - c), rest + top + 0.02])
                drop = sweep_distance(renderer, (key, R, t), placed, down)
                t[2] = max(t[2] - drop + CLEARANCE, rest) if np.isfinite(drop) else rest
            elif u > 1 - FREE_PROB and (xy := _free_spot(rng, feet, r)) is not None:
                t = np.array([*(xy - c), rest])
            else:  # from beyond every placed footprint towards c_j, until it touches
                d = rng.normal(size=2)
                d /= np.linalg.norm(d)
                t = np.array([*(c_j + d * (reach + r + 0.02) - c), rest])
                move = np.array([-d[0], -d[1], 0.0])
                dist = sweep_distance(renderer, (key, R, t), placed, move)
                if np.isfinite(dist):
                    t = t + move * (dist - CLEARANCE)
                else:  # slid past everything (through a handle, say): footprints touch
                    t = np.array([*(c_j + d * (r_j + r) - c), rest])
        placed.append((key, R, t))
        feet.append(_footprint(hull, R, t))
        poses[i] = (R, t)
    return poses
