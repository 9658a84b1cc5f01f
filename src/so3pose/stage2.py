"""Stage 2: an object-centred crop network re-predicts the keypoint votes of stage 1's objects.

The scene network (stage 1) segments the sampled points; its keypoint offsets are equivariant
to turning the whole scene about its centroid, not to one object turning on the table, and in
practice it learns centres and masks but not rotations. Stage 2 cuts each segmented object out
of the full-resolution depth and runs a crop network (:mod:`so3pose.models.crop_nets`) on it,
centred on the mean of its own points: a reference known at test time that moves exactly with
the object, so the exactly equivariant crop network sees every orientation of the object as a
rotation of its input.

Per frame and per class ``c`` that stage 1 predicts (:meth:`CropStage.refine`):

1. **Mask.** Stage 1's centre of the object (the mean-shift mode of its points' centre votes)
   and the object's radius (its farthest keypoint from the centre, times ``radius_margin``) give
   a ball; the valid depth pixels in it take the label of their nearest sampled point in 3D
   (within ``max_link`` m), and those labelled ``c`` are the object's pixels. Pixels of the
   plane the sampling left out (the batch's ``plane_mask``) belong to no object: no sampled
   point stands for them, and the nearest one would be the object's that stands on it.
2. **Crop.** Their points, back-projected at full resolution, centred on their mean; ``n_points``
   of them drawn (distinct, or all repeated when fewer), with depth normals and colours.
3. **Votes.** The crop network's K + 1 offsets per crop point give that point's votes for the
   crop stage's own keypoints (``point - offset``, centre last). The rigid fit of those keypoints
   to a point's votes is that point's pose, which maps stage 1's keypoints to its votes for them
   (the two stages need not share keypoints); each of stage 1's sampled points of class ``c``
   takes the votes of its nearest crop point, written back as offsets (``kp_ofst``,
   ``ctr_ofst``). With ``draws > 1`` steps 2-3 run on that many independent draws of the
   object's pixels (one network pass for all) and each sampled point takes the mean of its
   votes over the draws.

On the CPU the whole stage runs torch on one thread (:func:`so3pose.blas.torch_threads`): its
tensors, a few crops of 128 points, are too small for a second thread to pay for its wake-ups
(the crop network on 5 crops: 13.9 ms on one thread, 16.5 on two; the whole stage 43.9 -> 33.7
ms in ``benchmarks/run.py``'s pair "stage 2: torch on the frame's threads -> one").

Voting, fitting, ICP and the search then run unchanged (:mod:`so3pose.pose`). Objects with fewer
than ``MIN_CROP_POINTS`` pixels keep stage 1's offsets.

A stage-2 file may hold several crop networks (:class:`CropStages`: one for all objects and one
trained for a single hard object, as the paper trains one network per object); each object is
re-predicted by the network trained for the fewest objects that include it.

Frames and units: camera frame, metres; ``x_cam = R x_obj + t``.
"""

import contextlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree

from so3pose.blas import torch_threads
from so3pose.errors import So3poseError
from so3pose.geometry import fit_rigid, normals_at_pixels, project_points
from so3pose.geometry.camera import _backproject  # depth checked once per frame by the caller
from so3pose.pose import DENSE_LABEL_DIST, group_by_class, nearest_labels, vote_centres
from so3pose.voting import DEFAULT_BANDWIDTH

__all__ = [
    "DEFAULT_DRAWS",
    "MIN_CROP_POINTS",
    "RADIUS_MARGIN",
    "MAIN_PART",
    "CropStage",
    "CropStages",
    "load_crop_stage",
    "save_crop_stage",
    "save_stage_part",
    "stage2_file",
]

MIN_CROP_POINTS = 30
"""Fewest object pixels with depth for a crop (fewer: stage 1's offsets are kept)."""
MAX_BALL_PIXELS = 4096
"""Default of :class:`CropStage`'s ``max_pixels``: the demo's objects (0.35-0.8 m, 240x320)
have balls of up to ~25 000 pixels, looked at on every 2nd or 3rd row and column."""
RADIUS_MARGIN = 1.4
"""Default of :class:`CropStage`'s ``radius_margin``. Against 1.6 (the earlier default), with the
shipped demo pair, network alone, mean ADD(-S)-0.1d: demo test split +1.0 to +1.4 points over
three crop seeds, the held-out val split +0.3 to +1.0, an LM-O pair +2.4 (docs/experiments.md):
the smaller ball keeps out more of the neighbours' pixels that stage 1 labels as the object."""
DEFAULT_DRAWS = 1
"""Default of :class:`CropStage`'s ``draws``."""
MAIN_PART = "main"
"""Name of the crop network that ``so3pose train --stage 2`` trains without ``--part``."""
KIND = "so3pose-crop-stage"


def pixel_stride(n_pixels: int, max_pixels: int | None) -> int:
    """The smallest stride ``s >= 1`` with ``n_pixels / s^2 <= max_pixels``: every ``s``-th row
    and column of a box of ``n_pixels`` pixels leaves about ``max_pixels`` or fewer (``None``:
    1, every pixel)."""
    if max_pixels is None or n_pixels <= max_pixels:
        return 1
    return int(np.ceil(np.sqrt(n_pixels / max_pixels)))


class CropStage:
    """A trained crop network and what it needs to cut crops.

    Args:
        net: a crop network, ``net(points (B,N,3) centred, normals, rgb (B,N,3) in [0,1],
            cls (B,)) -> (B, K+1, N, 3)`` offsets (point minus keypoint, centre last); a torch
            module or :class:`so3pose.runtime_onnx.OnnxCropNetwork`.
        obj_ids: BOP object id of each crop class (class index ``i`` is ``obj_ids[i]``).
        keypoints: obj_id -> (K' + 1, 3) the keypoints the network votes for, centre last
            (object frame, metres).
        n_points: points per crop, as in training.
        candidate: the network's name (``so3pose.models.crop_nets.CANDIDATES``).
        radius_margin: factor of the object's radius for the ball of its pixels.
        max_link: a pixel further than this (m) from every sampled point is not labelled.
        max_pixels: pixels of the ball's bounding box looked at per object (every ``s``-th row
            and column, :func:`pixel_stride`; ``None``: all): bounds the cost of step 1 at any
            image resolution; the crop's mean and its ``n_points`` draw come from those pixels.
        seed: seed of the crop draws (predictions are deterministic).
        draws: independent draws of ``n_points`` from each object's pixels, each through the
            network; a sampled point's votes are the mean of its nearest crop point's votes in
            every draw (1: one draw, as in training).
        name: the network's part name in a stage-2 file (:class:`CropStages`).

    Attributes:
        served: the objects it re-predicts (all of ``obj_ids`` unless a :class:`CropStages`
            gives some to a network trained for fewer objects).
    """

    def __init__(
        self,
        net: torch.nn.Module,
        obj_ids: Sequence[int],
        keypoints: Mapping[int, np.ndarray],
        n_points: int,
        candidate: str = "vn",
        radius_margin: float = RADIUS_MARGIN,
        max_link: float = DENSE_LABEL_DIST,
        max_pixels: int | None = MAX_BALL_PIXELS,
        seed: int = 0,
        draws: int = DEFAULT_DRAWS,
        name: str = MAIN_PART,
    ) -> None:
        if int(draws) < 1:
            raise So3poseError(f"stage 2 draws must be a positive integer, got {draws}")
        self.net = net.eval()
        self.obj_ids = [int(o) for o in obj_ids]
        self.keypoints = {int(o): np.asarray(keypoints[o], np.float64) for o in self.obj_ids}
        self.n_points = int(n_points)
        self.candidate = candidate
        self.radius_margin = float(radius_margin)
        self.max_link = float(max_link)
        self.max_pixels = max_pixels
        self.seed = int(seed)
        self.draws = int(draws)
        self.name = str(name)
        self.served = frozenset(self.obj_ids)
        self.n_crops = 0
        """Objects re-predicted from a crop so far."""
        self.n_skipped = 0
        """Objects left with stage 1's votes (fewer than ``MIN_CROP_POINTS`` pixels) so far."""
        self.source: Path | None = None
        """The stage-2 file it was loaded from (:func:`load_crop_stage`), else None."""

    def to(self, device: torch.device) -> "CropStage":
        self.net = self.net.to(device)
        return self

    @property
    def parts(self) -> list["CropStage"]:
        """The crop networks' stages: this one (as :attr:`CropStages.parts`)."""
        return [self]

    def object_pixels(
        self,
        depth: np.ndarray,
        K: np.ndarray,
        points: np.ndarray,
        labels: np.ndarray,
        c: int,
        centre: np.ndarray,
        radius: float,
        tree: cKDTree | None = None,
        max_pixels: int | None = None,
        background: np.ndarray | None = None,
    ) -> np.ndarray:
        """(M,) flat pixel indices of class ``c``'s object (step 1 of the module docstring).

        Args:
            depth: (H, W) metres; K: (3, 3); points: (N, 3) sampled points, camera frame;
            labels: (N,) their classes (0 = background); c: the class; centre: (3,) stage 1's
            centre of the object, camera frame; radius: the ball's radius, metres; tree: a
            ``cKDTree(points)`` to reuse; max_pixels: look at every ``s``-th row and column
            of the ball's bounding box only, with the smallest ``s`` that leaves at most this
            many pixels (``None``: every pixel); background: (H, W) bool pixels that belong to
            no object (the plane the sampling left out), or None.
        """
        H, W = depth.shape
        z = float(centre[2])
        if z <= radius:
            return np.zeros(0, np.int64)
        u, v = project_points(np.asarray(centre, np.float64)[None], K)[0]
        r_px = max(K[0, 0], K[1, 1]) * radius / (z - radius)  # the ball's image, bounded
        u0, u1 = max(int(np.floor(u - r_px)), 0), min(int(np.ceil(u + r_px)) + 1, W)
        v0, v1 = max(int(np.floor(v - r_px)), 0), min(int(np.ceil(v + r_px)) + 1, H)
        if u0 >= u1 or v0 >= v1:
            return np.zeros(0, np.int64)
        s = pixel_stride((v1 - v0) * (u1 - u0), max_pixels)
        box = depth[v0:v1:s, u0:u1:s]
        ok = np.isfinite(box) & (box > 0)
        if background is not None:
            ok &= ~background[v0:v1:s, u0:u1:s]
        vv, uu = np.nonzero(ok)
        pix = ((vv * s + v0) * W + (uu * s + u0)).astype(np.int64)
        if len(pix) == 0:
            return pix
        pts = _backproject(depth, K, pix)
        inside = np.linalg.norm(pts - centre, axis=1) <= radius
        pix, pts = pix[inside], pts[inside]
        if len(pix) == 0:
            return pix
        # the labelling rule of pose.dense_labels, on the ball's pixels only
        return pix[nearest_labels(pts, points, labels, self.max_link, tree) == c]

    def _crop(self, depth, K, rgb, image_scale, pix, rng):
        """Centred crop (n, 3), its pixels (n,), colours (n, 3) in [0, 1], points and centre."""
        from so3pose.data.sampling import choose_indices, scale_pixel_index

        pts = _backproject(depth, K, pix)
        centre = pts.mean(axis=0)
        pick = choose_indices(len(pix), self.n_points, rng)
        sel = pix[pick]
        H, W = depth.shape
        rgb_idx = scale_pixel_index(sel, H, W, image_scale)
        colours = rgb.reshape(3, -1)[:, rgb_idx].T
        return pts[pick] - centre, sel, colours, pts[pick], centre

    @torch.no_grad()
    def refine(
        self,
        batch: Mapping[str, Any],
        outputs: Mapping[str, torch.Tensor],
        cls_to_obj: Mapping[int, int],
        image_scale: float,
        kp_model: Mapping[int, np.ndarray],
    ) -> dict[str, torch.Tensor]:
        """Stage 1's outputs with the offsets of each predicted object's points from its crop.

        Args:
            batch: the Batch dict, with ``depth (B, H, W)`` and ``K_depth (B, 3, 3)``.
            outputs: stage 1's ``seg_logits (B, C+1, N)``, ``kp_ofst (B, K, N, 3)``,
                ``ctr_ofst (B, 1, N, 3)`` (metres).
            cls_to_obj: stage 1's class -> BOP object id.
            image_scale: the factor of the batch's RGB image to the depth image.
            kp_model: stage 1's class -> (K + 1, 3) model keypoints, centre last (object
                frame, metres): the object's radius.

        Returns:
            a copy of ``outputs`` with new ``kp_ofst`` / ``ctr_ofst`` on the points of every
            object that had a crop.
        """
        return _refine(self.parts, batch, outputs, cls_to_obj, image_scale, kp_model)

    def _write_votes(self, crops, depth, K, points, kp_model, kp_ofst, ctr_ofst) -> None:
        """Steps 2-3 for one frame's crops: one network pass, one normals call and one batched
        rigid fit over all of them (every draw of every object); writes the offsets of their
        sampled points in place (``kp_ofst (K, N, 3)``, ``ctr_ofst (1, N, 3)``)."""
        device = _net_device(self.net)
        draws = [d for cr in crops for d in cr[3]]  # object-major: an object's draws are adjacent
        sel = np.concatenate([d[1] for d in draws])
        normals = normals_at_pixels(depth, K, sel).reshape(len(draws), self.n_points, 3)
        q, col = (
            torch.as_tensor(np.stack([d[i] for d in draws]), dtype=torch.float32, device=device)
            for i in (0, 2)
        )  # fmt: skip
        nrm = torch.as_tensor(normals, dtype=torch.float32, device=device)
        cls = torch.tensor([self.obj_ids.index(cr[1]) for cr in crops for _ in cr[3]],
                           device=device)  # fmt: skip
        offsets = self.net(q, nrm, col, cls).double().cpu().numpy()  # (n_draws, K'+1, n, 3)
        p_cam = np.stack([d[3] for d in draws])  # (n_draws, n, 3)
        own_votes = torch.as_tensor(p_cam[:, None] - offsets).transpose(1, 2)  # (., n, K'+1, 3)
        own_kp = torch.as_tensor(np.stack([self.keypoints[cr[1]] for cr in crops
                                           for _ in cr[3]]))[:, None]  # fmt: skip
        R, t = fit_rigid(own_kp, own_votes)  # a pose per crop point: (n_draws, n, 3, 3), (., 3)
        first = 0
        for c, _, idx, obj_draws in crops:
            kp1 = torch.as_tensor(np.asarray(kp_model[c], np.float64))
            new = np.zeros((len(kp1), len(idx), 3))
            for j in range(first, first + len(obj_draws)):
                votes = (torch.einsum("nij,kj->kni", R[j], kp1) + t[j][None]).numpy()  # (K+1, n, 3)
                _, near = cKDTree(p_cam[j]).query(points[idx])
                new += points[idx][None] - votes[:, near]  # (K+1, M, 3) offsets of the samples
            first += len(obj_draws)
            new_t = torch.as_tensor(new / len(obj_draws), dtype=kp_ofst.dtype,
                                    device=kp_ofst.device)  # fmt: skip
            kp_ofst[:, idx] = new_t[:-1]
            ctr_ofst[0, idx] = new_t[-1]


def _on_every_part(name: str) -> property:
    """An integer setting of :class:`CropStages` that is each part's own: read from the first
    part, set on all."""

    def set_all(stages: "CropStages", value: int) -> None:
        for part in stages.parts:
            setattr(part, name, int(value))

    return property(lambda stages: getattr(stages.parts[0], name), set_all)


class CropStages:
    """Several crop networks as one stage 2: each object goes to the network trained for the
    fewest objects that include it (the later one of a tie), the others' refinements in turn.

    Args:
        parts: the networks' :class:`CropStage` (distinct ``name``); their ``served`` sets are
            set here.

    The attributes that :class:`so3pose.Estimator` and the runtimes use (``obj_ids``,
    ``draws``, ``seed``, ``n_crops``, ``n_skipped``, ``source``, ``parts``, :meth:`to`,
    :meth:`refine`) behave as one :class:`CropStage`'s.
    """

    def __init__(self, parts: Sequence[CropStage]) -> None:
        self.parts = list(parts)
        names = [p.name for p in self.parts]
        if not self.parts or len(set(names)) != len(names):
            raise So3poseError(f"stage 2: parts must be given, with distinct names ({names})")
        owner: dict[int, int] = {}
        for i, part in enumerate(self.parts):
            for o in part.obj_ids:
                j = owner.get(o)
                if j is None or len(part.obj_ids) <= len(self.parts[j].obj_ids):
                    owner[o] = i
        for i, part in enumerate(self.parts):
            part.served = frozenset(o for o, j in owner.items() if j == i)
        self.obj_ids = sorted(owner)
        self.source: Path | None = None

    draws = _on_every_part("draws")
    seed = _on_every_part("seed")

    @property
    def n_crops(self) -> int:
        return sum(p.n_crops for p in self.parts)

    @property
    def n_skipped(self) -> int:
        return sum(p.n_skipped for p in self.parts)

    def to(self, device: torch.device) -> "CropStages":
        for part in self.parts:
            part.to(device)
        return self

    @torch.no_grad()
    def refine(
        self,
        batch: Mapping[str, Any],
        outputs: Mapping[str, torch.Tensor],
        cls_to_obj: Mapping[int, int],
        image_scale: float,
        kp_model: Mapping[int, np.ndarray],
    ) -> dict[str, torch.Tensor]:
        """:meth:`CropStage.refine` of every part, each on the objects it serves (the frame's
        depth, sampled points and stage 1's centres prepared once for all)."""
        return _refine(self.parts, batch, outputs, cls_to_obj, image_scale, kp_model)


def _refine(
    parts: Sequence[CropStage],
    batch: Mapping[str, Any],
    outputs: Mapping[str, torch.Tensor],
    cls_to_obj: Mapping[int, int],
    image_scale: float,
    kp_model: Mapping[int, np.ndarray],
) -> dict[str, torch.Tensor]:
    """:meth:`CropStage.refine` for the parts of a stage: per frame, the inputs and stage 1's
    centres once, then each part's crops of the objects it serves (its own draws, from its own
    seed, in class order), one network pass per part."""
    if "depth" not in batch or "K_depth" not in batch:
        raise So3poseError("stage 2 needs the depth image in the batch (with_depth=True)")
    out = dict(outputs)
    kp_ofst, ctr_ofst = outputs["kp_ofst"].clone(), outputs["ctr_ofst"].clone()
    labels_all = outputs["seg_logits"].argmax(1).cpu().numpy()
    # few crops of 128 points: a second torch thread costs more in wake-ups than it saves
    on_cpu = all(_net_device(part.net).type == "cpu" for part in parts)
    with torch_threads(1) if on_cpu else contextlib.nullcontext():
        for b in range(labels_all.shape[0]):
            points = batch["points"][b].cpu().numpy().astype(np.float64)
            labels = labels_all[b]
            present = [int(c) for c in np.unique(labels) if c != 0]
            served = [[c for c in present if cls_to_obj.get(c) in part.served] for part in parts]
            classes = sorted(set().union(*served))
            if not classes:
                continue
            centres = dict(zip(classes, _stage1_centres(points, ctr_ofst[b], labels, classes),
                               strict=True))  # fmt: skip
            depth = batch["depth"][b].cpu().numpy().astype(np.float64)
            K = batch["K_depth"][b].cpu().numpy().astype(np.float64)
            rgb = batch["rgb"][b].cpu().numpy()
            plane = batch["plane_mask"][b].cpu().numpy() if "plane_mask" in batch else None
            tree = cKDTree(points)
            for part, part_classes in zip(parts, served, strict=True):
                rng = np.random.default_rng(part.seed)
                crops = []  # (class, object, sampled point indices, crop draws)
                for c in part_classes:
                    kp = np.asarray(kp_model[c], np.float64)
                    radius = part.radius_margin * float(np.linalg.norm(kp - kp[-1], axis=1).max())
                    pix = part.object_pixels(depth, K, points, labels, c, centres[c], radius, tree,
                                             part.max_pixels, plane)  # fmt: skip
                    if len(pix) < MIN_CROP_POINTS:
                        part.n_skipped += 1
                        continue
                    part.n_crops += 1
                    crops.append((c, cls_to_obj[c], np.flatnonzero(labels == c),
                                  [part._crop(depth, K, rgb, image_scale, pix, rng)
                                   for _ in range(part.draws)]))  # fmt: skip
                if crops:
                    part._write_votes(crops, depth, K, points, kp_model, kp_ofst[b], ctr_ofst[b])
    out["kp_ofst"], out["ctr_ofst"] = kp_ofst, ctr_ofst
    return out


def _stage1_centres(
    points: np.ndarray, ctr_ofst: torch.Tensor, labels: np.ndarray, classes: list[int]
) -> np.ndarray:
    """(C, 3) stage 1's centre of each of ``classes``: step 1 of :mod:`so3pose.pose` (the
    mean-shift mode of the class's centre votes, all classes in one call), in float64.

    Args:
        points: (N, 3) sampled points; ctr_ofst: (1, N, 3) their centre offsets (metres);
        labels: (N,) their classes; classes: classes with at least one point.
    """
    groups = group_by_class(torch.as_tensor(labels), classes, 1)
    centres = vote_centres(torch.as_tensor(points), ctr_ofst.cpu().double(), groups,
                           DEFAULT_BANDWIDTH, tol=1e-5, n_seeds=32, inlier_radius=None)  # fmt: skip
    return centres.mode.numpy()


def _net_device(net: Any) -> torch.device:
    """The device of a network's weights (the CPU for one without: an ONNX Runtime network)."""
    params = net.parameters() if isinstance(net, torch.nn.Module) else iter(())
    first = next(params, None)
    return first.device if first is not None else torch.device("cpu")


def stage2_file(run: str | Path, checkpoint: Path) -> Path | None:
    """The crop stage that goes with a stage-1 checkpoint, or None.

    ``<run>/stage2.pt`` for a run folder; ``<name>.stage2.pt`` beside a checkpoint file
    ``<name>.pt`` (the shipped ``demo_small.pt`` has ``demo_small.stage2.pt``).
    """
    run = Path(run)
    candidates = [run / "stage2.pt"] if run.is_dir() else []
    candidates.append(checkpoint.with_name(checkpoint.stem + ".stage2.pt"))
    return next((c for c in candidates if c.is_file()), None)


def _part_doc(stage: CropStage) -> dict[str, Any]:
    return {
        "name": stage.name,
        "candidate": stage.candidate,
        "net": stage.net.state_dict(),
        "obj_ids": stage.obj_ids,
        "keypoints": {str(o): torch.as_tensor(k) for o, k in stage.keypoints.items()},
        "n_points": stage.n_points,
        "n_classes": int(getattr(stage.net, "n_classes", len(stage.obj_ids))),
        "n_out": int(getattr(stage.net, "n_out", 0)),
    }


def save_crop_stage(path: str | Path, stage: "CropStage | CropStages") -> None:
    """Write a stage-2 file, its crop network(s) in ``parts`` (atomically; loads with
    ``weights_only=True``)."""
    import os

    path = Path(path)
    doc = {"kind": KIND, "parts": [_part_doc(p) for p in stage.parts]}
    tmp = path.with_name(path.name + ".tmp")
    torch.save(doc, tmp)
    os.replace(tmp, path)


def save_stage_part(path: str | Path, stage: CropStage) -> None:
    """Write ``stage`` into the stage-2 file ``path`` as its part ``stage.name``, keeping the
    file's other parts (in place of a part of the same name; a new name is appended)."""
    path = Path(path)
    parts = list(_read_parts(path)) if path.exists() else []
    names = [p.name for p in parts]
    if stage.name in names:
        parts[names.index(stage.name)] = stage
    else:
        parts.append(stage)
    save_crop_stage(path, CropStages(parts))


def _read_parts(path: Path) -> list[CropStage]:
    from so3pose.models.crop_nets import make_crop_net

    if not path.is_file():
        raise So3poseError(f"stage 2 checkpoint not found: {path}")
    try:
        doc = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is one error
        raise So3poseError(f"{path}: not a readable checkpoint ({type(e).__name__})") from None
    if not isinstance(doc, dict) or doc.get("kind") != KIND:
        raise So3poseError(f"{path}: not a so3pose stage 2 (crop network) checkpoint")
    docs = doc["parts"] if "parts" in doc else [doc]  # one flat network: files before parts
    parts = []
    for d in docs:
        net = make_crop_net(d["candidate"], int(d["n_classes"]), int(d["n_out"]))
        try:
            net.load_state_dict(d["net"])
        except RuntimeError as e:
            raise So3poseError(f"{path}: weights do not fit the {d['candidate']} network") from e
        keypoints = {int(o): k.double().numpy() for o, k in d["keypoints"].items()}
        name = d.get("name", MAIN_PART)
        parts.append(CropStage(net, d["obj_ids"], keypoints, int(d["n_points"]),
                               candidate=d["candidate"], name=name))  # fmt: skip
    return parts


def load_crop_stage(
    path: str | Path, obj_ids: Sequence[int] | None = None
) -> "CropStage | CropStages":
    """Load a stage-2 file: a :class:`CropStage`, or :class:`CropStages` when it holds several
    networks; with ``obj_ids`` (stage 1's), check that it knows those objects.

    Raises:
        So3poseError: missing or foreign file, or a stage for other objects.
    """
    path = Path(path)
    parts = _read_parts(path)
    stage: CropStage | CropStages = parts[0] if len(parts) == 1 else CropStages(parts)
    if obj_ids is not None and not set(int(o) for o in obj_ids) <= set(stage.obj_ids):
        missing = sorted(set(int(o) for o in obj_ids) - set(stage.obj_ids))
        raise So3poseError(f"{path}: stage 2 was trained for objects {stage.obj_ids}, "
                           f"not for {missing}")  # fmt: skip
    stage.source = path
    return stage
