"""Foreign surface patches on training crops: points the crop network must not vote from.

A crop at test time may hold points that look like nothing in training: surfaces of the object
that no training view showed (its underside, when it was rendered upright only; see
``benchmarks/experiments/unseen_surfaces.py``) and points of a neighbour that stage 1 labelled as
the object. :func:`attach_foreign_patches` gives training crops such points: a contiguous patch
of another crop's surface, turned at random and set against the crop's rim, in place of a share
of the crop's own points. The patch is outside the true mask (``fg`` 0), so the loss, taken on
the true mask only, asks the crop's own points to keep voting right beside it. The crop is then
centred again on the mean of all its points, as stage 2 centres a crop at test time.

Tensors are a batch of crops in their centred frames (metres): ``points``, ``normals``, ``rgb``
``(B, N, 3)``, ``fg`` ``(B, N)``, keypoints ``kp`` ``(B, K + 1, 3)``.
"""

import torch
from torch import Tensor

__all__ = ["PATCH_SHARE", "attach_foreign_patches", "random_rotations"]

PATCH_SHARE = (0.1, 0.4)
"""Range of the share of a crop's points that a patch replaces (drawn uniformly per crop)."""


def random_rotations(n: int, g: torch.Generator, dtype: torch.dtype = torch.float32) -> Tensor:
    """``(n, 3, 3)`` Haar-uniform rotations (normalised Gaussian quaternions) drawn from ``g``."""
    q = torch.randn(n, 4, generator=g, dtype=torch.float64)
    w, x, y, z = (q / q.norm(dim=1, keepdim=True)).unbind(1)
    R = torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], 1).reshape(n, 3, 3)  # fmt: skip
    return R.to(dtype)


def attach_foreign_patches(
    points: Tensor,
    normals: Tensor,
    rgb: Tensor,
    fg: Tensor,
    kp: Tensor,
    p: float,
    g: torch.Generator,
    share: tuple[float, float] = PATCH_SHARE,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Each crop, with probability ``p``, gets a foreign patch in place of some of its points.

    For a chosen crop ``b``: ``k = round(s N)`` points with ``s`` uniform in ``share``; the patch
    is the ``k`` points of another crop of the batch (as given) nearest to one of its points
    (with their normals and colours), turned by a uniform random rotation about its mean and
    moved so that its mean lies at ``rim + r u``: ``u`` a uniform random direction, ``rim`` the
    crop's point furthest along ``u``, ``r`` the patch's mean distance from its mean. ``k`` of
    the crop's own points, at random, give up their places (``fg`` 0 there). Every changed crop
    is centred again on its mean, points and keypoints shifted alike, so that the own points'
    offsets to the keypoints are unchanged. A batch of one crop is returned as it is.

    Returns:
        New ``points, normals, rgb, fg, kp`` (the inputs are not modified).
    """
    B, N, _ = points.shape
    if p <= 0 or B < 2:
        return points, normals, rgb, fg, kp
    src_points, src_normals, src_rgb = points, normals, rgb  # patches come from these
    points, normals, rgb, fg, kp = (x.clone() for x in (points, normals, rgb, fg, kp))
    chosen = torch.nonzero(torch.rand(B, generator=g) < p).flatten().tolist()
    if not chosen:
        return points, normals, rgb, fg, kp
    Q = random_rotations(len(chosen), g, points.dtype)
    u = torch.randn(len(chosen), 3, generator=g, dtype=points.dtype)
    u = u / u.norm(dim=1, keepdim=True)
    for c, b in enumerate(chosen):
        s = share[0] + (share[1] - share[0]) * float(torch.rand(1, generator=g))
        k = max(1, min(N - 1, round(s * N)))
        donor = (b + 1 + int(torch.randint(B - 1, (1,), generator=g))) % B
        seed = int(torch.randint(N, (1,), generator=g))
        near = torch.topk(
            (src_points[donor] - src_points[donor, seed]).norm(dim=1), k, largest=False
        ).indices
        patch = src_points[donor, near]
        mid = patch.mean(0)
        turned = (patch - mid) @ Q[c].T
        radius = turned.norm(dim=1).mean()
        rim = points[b, torch.argmax(points[b] @ u[c])]
        slots = torch.randperm(N, generator=g)[:k]
        points[b, slots] = turned + rim + radius * u[c]
        normals[b, slots] = src_normals[donor, near] @ Q[c].T
        rgb[b, slots] = src_rgb[donor, near]
        fg[b, slots] = 0
        shift = points[b].mean(0)
        points[b] -= shift
        kp[b] -= shift
    return points, normals, rgb, fg, kp
