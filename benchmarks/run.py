"""The so3pose benchmark: per-frame latency by stage, training throughput, memory, other ratios.

One command (``python benchmarks/run.py`` or ``so3pose bench``) prints, on the CPU with
``torch.set_num_threads(2)`` (``--threads``):

1. **Per-frame latency** of ``small`` and ``paper`` on one rendered 640x480 frame with 5 demo
   objects (``so3pose.data.synth`` scene, ``so3pose.data.render``), broken down into
   point sampling + normals (``Estimator.frame_batch``), 2D encoder (+ pixel gather), VN encoder
   (kNN + VN stages + E2I), heads, voting, fitting and ICP, and end to end (frame -> poses). The
   network is untrained (random weights: its speed does not depend on the weights), so the
   voting, fitting and ICP stages get the outputs a trained network would give: the frame's
   ground-truth labels and offsets with 5 mm Gaussian noise and 20 % of the points voting
   uniformly at random within 0.3 m. Backends: ``torch`` (eager, under ``inference_mode``) and
   ``onnx`` (ONNX Runtime, ``so3pose.runtime_onnx``; the kNN graph is computed outside the
   graph by cKDTree in both; left out with a one-line note when onnx / onnxruntime are not
   installed). The ``small`` model sees the RGB image at its configured size
   (240x320, ``image_scale`` 0.5) and samples 1024 points; ``paper`` 480x640 and 12800 points:
   the counts ``so3pose train`` uses by default and the shipped checkpoint runs at.
2. **Training throughput** (samples/s) of a full step (forward, losses incl. the SO3 loss,
   backward, Adam) on batches of real samples of rendered frames (batch 4 for ``small``,
   2 for ``paper``), the data preparation per sample (``make_sample`` with targets), and the
   **peak resident memory** of the training process (fresh subprocess, ``ru_maxrss``).
3. **glibc's malloc, defaults against freed memory kept** (``so3pose.malloc``, which the
   so3pose CLI and every other child here apply): ``Estimator.predict`` of the shipped demo pair
   on the frame above, and a ``small`` training step, in fresh processes of each kind in turn.
4. **Ratios of the other issues**, measured here with the functions of the other benchmarks:
   ADD-S by KD-tree vs brute force (``bench_metrics``), ``so3pose`` mean shift vs scikit-learn
   on 2000 votes (``bench_voting``), and kNN / VN-encoder peak memory at 3200, 6400 and 12800
   points (``bench_knn``, one subprocess per size).

Every figure is the median of ``--repeats`` runs, with the run-to-run spread as
``[min-max]``. Timings on a shared machine are noisy: compare figures of one run only.

Usage::

    python benchmarks/run.py                   # full table (~15-30 min on 2 loaded cores)
    python benchmarks/run.py --quick           # CI-size run (small sizes, ~2 min)
    python benchmarks/run.py --models small --skip train ratios
    so3pose bench --quick
"""

import argparse
import contextlib
import copy
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

BENCH_DIR = Path(__file__).resolve().parent
if str(BENCH_DIR) not in sys.path:
    sys.path.insert(0, str(BENCH_DIR))

SECTIONS = ("latency", "train", "malloc", "ratios")
BACKENDS = ("torch", "onnx")
ONNX_PACKAGES = ("onnx", "onnxruntime")
ONNX_INSTALL = 'pip install -e ".[export]"'

STAGES = (
    ("sampling", "point sampling + normals"),
    ("rgb", "2D encoder (at the sampled pixels)"),
    ("vn", "VN encoder (kNN + stages + E2I)"),
    ("heads", "heads (seg + offsets)"),
    ("voting", "voting (mean shift, 5 objects)"),
    ("fitting", "fitting (keypoints, SVD)"),
    ("icp", "ICP (5 objects)"),
)


REFERENCE_POINTS = 2048
"""Points of the VN-encoder reference row: the count the latency tables used before 6d1efaa."""
MUG = 4
"""The demo's mug (obj_id): its own crop network in the shipped stage 2."""
REFERENCE_CHUNK = 512
"""Eval-mode point chunk of the VN edge convolutions before ``POINT_CHUNK`` (the reference row
runs at it, comparable with the earlier runs)."""


# -- timing helpers ------------------------------------------------------------------------------
DEVICE = torch.device("cpu")
"""Where the measured network runs (``--device``); set by the child processes."""


def sync() -> None:
    """Wait for the queued CUDA work (kernels run asynchronously), so the clock sees it."""
    if DEVICE.type == "cuda":
        torch.cuda.synchronize(DEVICE)


def timed(fn: Callable[[], object], repeats: int, warmup: int = 1) -> dict[str, list[float]]:
    """Wall-clock and process CPU seconds (all threads) of ``repeats`` calls after ``warmup``
    (CUDA synchronised before each clock reading)."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        sync()
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        sync()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {"wall": wall, "cpu": cpu}


def compare(
    before: Callable[[], object], after: Callable[[], object], repeats: int
) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """:func:`timed` of two variants, calls interleaved (both see the same machine load)."""
    b: dict[str, list[float]] = {"wall": [], "cpu": []}
    a: dict[str, list[float]] = {"wall": [], "cpu": []}
    before()
    after()
    for _ in range(repeats):
        for fn, out in ((before, b), (after, a)):
            t = timed(fn, 1, warmup=0)
            out["wall"] += t["wall"]
            out["cpu"] += t["cpu"]
    return b, a


def med(t: dict[str, list[float]] | None, kind: str = "wall") -> float:
    """Median of a :func:`timed` result, seconds (NaN when absent)."""
    return statistics.median(t[kind]) if t and t.get(kind) else float("nan")


def fmt_ms(t: dict[str, list[float]] | None) -> str:
    """``wall median [min-max] | cpu median`` in milliseconds."""
    if not t or not t.get("wall"):
        return "-"
    w = t["wall"]
    return f"{med(t) * 1e3:.1f} [{min(w) * 1e3:.0f}-{max(w) * 1e3:.0f}] | {med(t, 'cpu') * 1e3:.0f}"


def rss_mb() -> float:
    """Peak resident memory of this process so far, MB (Linux ``ru_maxrss`` is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def child(args: list[str], timeout: float | None = None) -> dict:
    """Run this script with ``--child ...`` in a fresh process; its last stdout line is JSON."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", *args]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


# -- the scene -----------------------------------------------------------------------------------
def make_scene(seed: int = 0, height: int = 480, width: int = 640, n_objects: int = 5):
    """A rendered frame with ``n_objects`` demo objects (all visible), their keypoints and points.

    Returns:
        frame (``bop_images.Frame`` with visible masks), obj_ids, keypoints
        ``{obj_id: dict(kp, ctr)}``, model points ``{obj_id: (P, 3)}`` (metres, object frame).
    """
    from so3pose.data.bop_images import Frame, Instance
    from so3pose.data.objects import demo_objects
    from so3pose.data.render import Renderer
    from so3pose.data.synth import SynthConfig, render_image, sample_scene, scaled_K
    from so3pose.keypoints import object_keypoints

    meshes = demo_objects()
    obj_ids = sorted(meshes)[:n_objects]
    renderer = Renderer({i: meshes[i] for i in obj_ids}, height, width)
    K = scaled_K(height, width)
    cfg = SynthConfig(height=height, width=width, objects_per_image=(n_objects, n_objects))
    for s in range(seed, seed + 50):  # the first scene where every object is visible
        rng = np.random.default_rng(s)
        scene = sample_scene(rng, renderer, obj_ids, [], cfg, K)
        img = render_image(renderer, scene, K, noise=False, rng=rng)
        if all(int(m.sum()) >= 200 for m in img["visib"]):
            break
    instances = [
        Instance(obj_id=int(o), R=np.asarray(R), t=np.asarray(t), visib_fract=1.0, mask_visib=m)
        for (o, R, t), m in zip(scene["gt"], img["visib"], strict=True)
    ]
    frame = Frame(0, 0, img["rgb"], img["depth"].astype(np.float32), K, instances)
    keypoints = {i: object_keypoints(meshes[i], 8) for i in obj_ids}
    model_points = {i: np.asarray(meshes[i].sample(1000, seed=0), np.float64) for i in obj_ids}
    return frame, obj_ids, keypoints, model_points


def noisy_outputs(sample: dict, rng: np.random.Generator, noise=0.005, bad=0.2) -> dict:
    """Outputs of a 'trained' network for voting: GT labels/offsets + noise + bad voters
    (on :data:`DEVICE`, where the network's outputs would be)."""
    kp = sample["kp_ofst"].double().numpy()
    ctr = sample["ctr_ofst"].double().numpy()
    ofst = np.concatenate([kp, ctr])
    ofst = ofst + noise * rng.standard_normal(ofst.shape)
    n = ofst.shape[1]
    is_bad = rng.random(n) < bad
    ofst[:, is_bad] += rng.uniform(-0.3, 0.3, (ofst.shape[0], int(is_bad.sum()), 3))
    ofst_t = torch.from_numpy(ofst.astype(np.float32))
    out = {
        "points": sample["points"],
        "labels": sample["labels"],
        "kp_ofst": ofst_t[:-1],
        "ctr_ofst": ofst_t[-1:],
    }
    return {k: v.to(DEVICE) for k, v in out.items()}


# -- 1. per-frame latency ------------------------------------------------------------------------
def _sampling_before(depth, K, n_points, rng, image_scale):
    """Reference of the optimisation: sampling with full-image back-projection and normals."""
    from so3pose.data.sampling import choose_indices, scale_pixel_index
    from so3pose.geometry import backproject_depth, normals_from_depth

    pts, pix = backproject_depth(depth, K)
    sel = choose_indices(len(pts), n_points, rng)
    normals = normals_from_depth(depth, K).reshape(-1, 3)
    H, W = depth.shape
    return pts[sel], normals[pix[sel]], scale_pixel_index(pix[sel], H, W, image_scale)


def _edge_conv_every_edge(conv, f, idx, g=None):
    """Reference of the optimisation: EdgeConv with BN and LeakyReLU on every edge, then the max
    over the neighbours (the layer as written; ``EdgeConv.forward`` in eval mode pools first)."""
    from so3pose.nn.knn import gather_neighbors

    c = conv.c_in
    w_nbr, w_ctr, centre = conv.weight[:, :c], conv.weight[:, c : 2 * c] - conv.weight[:, :c], f
    if conv.c_center:
        centre, w_ctr = torch.cat([f, g], 1), torch.cat([w_ctr, conv.weight[:, 2 * c :]], 1)
    edge = gather_neighbors(w_nbr @ f, idx) + (w_ctr @ centre).unsqueeze(-1)
    return torch.nn.functional.leaky_relu(conv.bn(edge), conv.negative_slope).amax(dim=-1)


def _with_point_chunk(edge_convs, chunk, fn):
    """``fn`` run with the eval-mode point chunk of every VN edge convolution set to ``chunk``."""

    def run():
        kept = [m.point_chunk for m in edge_convs]
        for m in edge_convs:
            m.point_chunk = chunk
        try:
            return fn()
        finally:
            for m, c in zip(edge_convs, kept, strict=True):
                m.point_chunk = c

    return run


def _e2i_einsum(f: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    return torch.einsum("bcdn,bjdn->bcjn", f, t)  # a batch of N tiny matmuls


def _e2i_elementwise(f: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    return (f.unsqueeze(2) * t.unsqueeze(1)).sum(3)  # the same products, one broadcast


def latency_child(name: str, repeats: int, quick: bool, backends: list[str]) -> dict:
    """Stage times of one model on the benchmark frame and before/after pairs (fresh process).

    The network, its inputs and the voting run on :data:`DEVICE`; point sampling, the kNN
    reference pairs and ICP on the CPU (as in ``Estimator``); ONNX Runtime on the CPU only.
    """
    from so3pose.config import TrainConfig, default_n_points
    from so3pose.data.dataset import make_sample
    from so3pose.estimator import Estimator
    from so3pose.geometry import fit_rigid
    from so3pose.geometry import icp as icp_refine
    from so3pose.models import build_model
    from so3pose.nn.cnn import gather_pixels
    from so3pose.nn.knn import knn_indices
    from so3pose.nn.vn_encoder import POINT_CHUNK, VNEdgeConv
    from so3pose.pose import keypoint_models, poses_from_outputs

    frame, obj_ids, keypoints, model_points = make_scene()
    torch.manual_seed(0)
    model = build_model(name, n_objects=len(obj_ids)).eval().to(DEVICE)
    cfg = model.cfg
    n_points = 1024 if quick else default_n_points(name)
    H, W = frame.depth.shape
    image_scale = cfg.image_size[1] / W
    if quick:
        image_scale = min(image_scale, 0.25)
    kp_model, cls_to_obj = keypoint_models(keypoints, obj_ids)
    drop_plane = TrainConfig.drop_plane  # the sampling of runs trained at the defaults
    est = Estimator(
        model,
        obj_ids,
        {o: kp_model[c] for c, o in cls_to_obj.items()},
        model_points,
        n_points=n_points,
        image_scale=image_scale,
        drop_plane=drop_plane,
        device=DEVICE,
    )
    rgb, depth, K = frame.rgb, frame.depth, frame.K
    # Outputs of a trained network (see the module docstring), for voting / fitting / ICP.
    rng = np.random.default_rng(0)
    sample = make_sample(frame, obj_ids, keypoints, n_points, rng, image_scale,
                         drop_plane=drop_plane)  # fmt: skip
    outs = noisy_outputs(sample, rng)
    times: dict[str, dict[str, list[float]]] = {}
    pairs: list[tuple[str, dict, dict]] = []  # (optimisation, before, after), same run
    times["sampling"] = timed(lambda: est.frame_batch(rgb, depth, K), repeats)
    from so3pose.data.sampling import sample_points

    pairs.append(
        (
            "sample_points: full-image normals -> normals at the sampled pixels",
            *compare(
                lambda: _sampling_before(depth, K, n_points, rng, image_scale),
                lambda: sample_points(depth, K, n_points, rng, image_scale=image_scale),
                repeats,
            ),
        )
    )
    pairs.append(
        (
            "point sampling: uniform over the frame -> off the table, evenly (drop_plane)",
            *compare(
                lambda: sample_points(depth, K, n_points, rng, image_scale=image_scale),
                lambda: sample_points(
                    depth, K, n_points, rng, image_scale=image_scale, drop_plane=True
                ),  # fmt: skip
                repeats,
            ),
        )
    )
    batch = est.frame_batch(rgb, depth, K)
    rgb_t, pts, nrm, pix = batch["rgb"], batch["points"], batch["normals"], batch["pix_idx"]
    with torch.inference_mode():
        f_rgb = gather_pixels(model.rgb_encoder(rgb_t), pix)
        centred = pts - pts.mean(dim=1, keepdim=True)
        gk = min(cfg.graph_k, centred.shape[1])
        knn = knn_indices(centred, gk)
        f_equi, f_inv = model.encode_points(centred, nrm, knn)

        def stage_vn():
            c = pts - pts.mean(dim=1, keepdim=True)
            model.encode_points(c, nrm, knn_indices(c, min(cfg.graph_k, c.shape[1])))

        def stage_heads():
            seg = model.segment(f_rgb, f_equi, f_inv)
            model.offsets(f_rgb, f_equi, f_inv, centred, seg)

        times["rgb"] = timed(lambda: model.rgb_encoder.features_at(rgb_t, pix), repeats)
        pairs.append(
            (
                "2D encoder: full-resolution map + gather -> last layers at the points only",
                *compare(
                    lambda: gather_pixels(model.rgb_encoder(rgb_t), pix),
                    lambda: model.rgb_encoder.features_at(rgb_t, pix),
                    repeats,
                ),
            )
        )
        times["vn"] = timed(stage_vn, repeats)
        edge_convs = [m for m in model.modules() if isinstance(m, VNEdgeConv)]
        if edge_convs:
            pairs.append(
                (
                    f"VN encoder: eval edge chunks of {REFERENCE_CHUNK} points -> {POINT_CHUNK}",
                    *compare(
                        _with_point_chunk(edge_convs, REFERENCE_CHUNK, stage_vn), stage_vn, repeats
                    ),
                )
            )
        if not quick and n_points != REFERENCE_POINTS:
            # the VN encoder at the point count of the earlier tables: how fast this machine
            # runs today, for comparing figures across runs (rows compare only within a run)
            ref = Estimator(
                model,
                obj_ids,
                est.keypoints,
                model_points,
                n_points=REFERENCE_POINTS,
                image_scale=image_scale,
                drop_plane=drop_plane,
                device=DEVICE,
            )
            ref_batch = ref.frame_batch(rgb, depth, K)
            ref_pts = ref_batch["points"] - ref_batch["points"].mean(dim=1, keepdim=True)
            ref_nrm = ref_batch["normals"]

            def stage_vn_reference():
                model.encode_points(ref_pts, ref_nrm, knn_indices(ref_pts, gk))

            # at the chunk of the earlier runs, so that the row stays comparable across them
            times["vn reference"] = timed(
                _with_point_chunk(edge_convs, REFERENCE_CHUNK, stage_vn_reference), repeats
            )
        times["knn"] = timed(lambda: knn_indices(centred, gk), repeats)
        n_stages = len(cfg.vn_channels)
        pairs.append(
            (
                f"kNN graph: once per encoder stage ({n_stages}x) -> once per frame, reused",
                *compare(
                    lambda: [knn_indices(centred, gk) for _ in range(n_stages)],  # fmt: skip
                    lambda: knn_indices(centred, gk),
                    repeats,
                ),
            )
        )
        times["heads"] = timed(stage_heads, repeats)
        if cfg.strict_kp_head:
            w_head = torch.randn(1, cfg.n_keypoints, f_equi.shape[1], f_equi.shape[-1])
            w_head = w_head.to(DEVICE)
            pairs.append(
                (
                    "strict offset head sum_c w v: einsum -> broadcast product + sum",
                    *compare(
                        lambda: torch.einsum("bkcn,bcdn->bknd", w_head, f_equi),
                        lambda: model.kp_head.combine(w_head, f_equi),
                        repeats,
                    ),
                )
            )
        times["network (torch)"] = timed(lambda: model(batch), repeats)
        if DEVICE.type == "cuda":  # what training's autocast does, for comparison
            amp = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16

            def net_amp():
                with torch.autocast("cuda", dtype=amp):
                    model(batch)

            times["network (torch, AMP)"] = timed(net_amp, repeats)
        # E2I invariant coordinates on the real F_equi and frame T of this frame
        if model.e2i is not None:
            t_frame = model.e2i.frame(f_equi)
            assert torch.allclose(
                _e2i_einsum(f_equi, t_frame), _e2i_elementwise(f_equi, t_frame), atol=1e-5
            )
            pairs.append(
                (
                    "E2I <V_c, T_j>: einsum (batched tiny matmuls) -> broadcast product + sum",
                    *compare(
                        lambda: _e2i_einsum(f_equi, t_frame),
                        lambda: _e2i_elementwise(f_equi, t_frame),
                        repeats,
                    ),
                )
            )
        enc = model.rgb_encoder
        enc_cl = copy.deepcopy(enc).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        rgb_cl = rgb_t.contiguous(memory_format=torch.channels_last)
        pairs.append(
            (
                "2D encoder: NCHW -> channels-last",
                *compare(lambda: enc(rgb_t), lambda: enc_cl(rgb_cl), repeats),
            )
        )

    def net_no_grad():
        with torch.no_grad():
            model(batch)

    def net_inference():
        with torch.inference_mode():
            model(batch)

    pairs.append(
        ("network: no_grad -> inference_mode", *compare(net_no_grad, net_inference, repeats))
    )

    def vote_fit():
        return poses_from_outputs(kp_model=kp_model, cls_to_obj=cls_to_obj, **outs)

    def vote_fit_per_class():
        out = []
        for c in sorted(kp_model):
            one = dict(outs)
            one["labels"] = torch.where(outs["labels"] == c, outs["labels"], 0)
            out += poses_from_outputs(kp_model=kp_model, cls_to_obj=cls_to_obj, **one)
        return out

    hyps = vote_fit()
    times["voting+fitting"] = timed(vote_fit, repeats * 3)
    pairs.append(
        (
            "voting + fitting: one call per class -> all classes batched",
            *compare(vote_fit_per_class, vote_fit, repeats * 3),
        )
    )
    model_kp = torch.from_numpy(np.stack([kp_model[c] for c in sorted(kp_model)])).to(DEVICE)
    voted = model_kp.clone() + 0.001
    times["fitting"] = timed(lambda: fit_rigid(model_kp, voted), repeats * 3)
    f_med = {k: med(times["fitting"], k) for k in ("wall", "cpu")}
    times["voting"] = {k: [t - f_med[k] for t in times["voting+fitting"][k]] for k in f_med}
    labels = outs["labels"].cpu().numpy()
    points_np = outs["points"].cpu().numpy()
    obs = {
        h.obj_id: points_np[labels == obj_ids.index(h.obj_id) + 1].astype(np.float64) for h in hyps
    }

    def run_icp():
        for h in hyps:
            icp_refine(model_points[h.obj_id], obs[h.obj_id], h.R, h.t,
                       direction="observed_to_model")  # fmt: skip

    times["icp"] = timed(run_icp, repeats)

    def end_to_end(network):
        b = est.frame_batch(rgb, depth, K)
        with torch.inference_mode():
            network(b)
        return poses_from_outputs(kp_model=kp_model, cls_to_obj=cls_to_obj, **outs)

    times["end to end (torch)"] = timed(lambda: end_to_end(model), repeats)

    from threadpoolctl import ThreadpoolController

    blas = ThreadpoolController()  # looked up once (~2 ms), outside the timed calls

    def end_to_end_blas_every_core():
        with blas.limit(limits=os.cpu_count(), user_api="blas"):  # the libraries' default
            end_to_end(model)

    pairs.append(
        (
            "end to end: numpy's BLAS threads on every core -> one (so3pose.blas)",
            *compare(end_to_end_blas_every_core, lambda: end_to_end(model), repeats),
        )
    )
    # Stage 2 (so3pose.stage2) in the shipped layout: a canon crop network for all objects and
    # the mug's own (part 'mug'); untrained weights (the time does not depend on them), the noisy
    # outputs' labels as stage 1's. The pairs below use one network for all objects.
    from so3pose.models.crop_nets import make_crop_net
    from so3pose.stage2 import MAX_BALL_PIXELS, RADIUS_MARGIN, CropStage, CropStages

    n_out = next(iter(kp_model.values())).shape[0]
    crop_net = make_crop_net("canon", len(obj_ids), n_out).to(DEVICE)
    mug_net = make_crop_net("canon", 1, n_out).to(DEVICE)
    kp_obj = {o: kp_model[c] for c, o in cls_to_obj.items()}
    mug = MUG if MUG in obj_ids else obj_ids[-1]
    mug_part = CropStage(mug_net, [mug], {mug: kp_obj[mug]}, 128, name="mug")
    stage2 = CropStages([CropStage(crop_net, obj_ids, kp_obj, 128), mug_part])
    one_net = CropStage(crop_net, obj_ids, kp_obj, 128)
    s2_batch = est.frame_batch(rgb, depth, K, with_depth=True)
    n_cls = len(obj_ids) + 1
    s2_out = {
        "seg_logits": torch.nn.functional.one_hot(outs["labels"], n_cls).T[None].float(),
        "kp_ofst": outs["kp_ofst"][None],
        "ctr_ofst": outs["ctr_ofst"][None],
    }

    def run_stage2():
        return stage2.refine(s2_batch, s2_out, cls_to_obj, image_scale, kp_model)

    def run_stage2_one():
        return one_net.refine(s2_batch, s2_out, cls_to_obj, image_scale, kp_model)

    times["stage 2"] = timed(run_stage2, repeats)
    import so3pose.stage2 as stage2_module

    def run_stage2_every_thread():
        kept = stage2_module.torch_threads
        stage2_module.torch_threads = lambda n: contextlib.nullcontext()  # the frame's threads
        try:
            return run_stage2()
        finally:
            stage2_module.torch_threads = kept

    pairs.append(
        (
            "stage 2: torch on the frame's threads -> one (blas.torch_threads)",
            *compare(run_stage2_every_thread, run_stage2, repeats),
        )
    )
    pairs.append(
        (
            "stage 2: one crop network for all objects -> + the mug's own (shipped layout)",
            *compare(run_stage2_one, run_stage2, repeats),
        )
    )

    every_pixel = CropStage(crop_net, obj_ids, kp_obj, 128, max_pixels=None)

    def run_stage2_every_pixel():
        return every_pixel.refine(s2_batch, s2_out, cls_to_obj, image_scale, kp_model)

    pairs.append(
        (
            f"stage 2: every pixel of each object's ball -> at most {MAX_BALL_PIXELS} looked at",
            *compare(run_stage2_every_pixel, run_stage2_one, repeats),
        )
    )

    from so3pose.nn.baseline import EdgeConv

    def run_stage2_every_edge():
        fast = EdgeConv.forward
        EdgeConv.forward = _edge_conv_every_edge  # type: ignore[method-assign]
        try:
            return run_stage2_one()
        finally:
            EdgeConv.forward = fast  # type: ignore[method-assign]

    pairs.append(
        (
            "stage 2: crop network's EdgeConv, BN + LeakyReLU on every edge -> pooled first",
            *compare(run_stage2_every_edge, run_stage2_one, repeats),
        )
    )

    wide_ball = CropStage(crop_net, obj_ids, kp_obj, 128, radius_margin=1.6)

    def run_stage2_wide_ball():
        return wide_ball.refine(s2_batch, s2_out, cls_to_obj, image_scale, kp_model)

    pairs.append(
        (
            f"stage 2: each object's ball 1.6 -> {RADIUS_MARGIN} x its radius (RADIUS_MARGIN)",
            *compare(run_stage2_wide_ball, run_stage2_one, repeats),
        )
    )

    four_draws = CropStage(crop_net, obj_ids, kp_obj, 128, draws=4)

    def run_stage2_four_draws():
        return four_draws.refine(s2_batch, s2_out, cls_to_obj, image_scale, kp_model)

    pairs.append(
        (
            "stage 2: one crop draw per object -> four (--stage2-draws 4)",
            *compare(run_stage2_one, run_stage2_four_draws, repeats),
        )
    )

    def end_to_end_stage2(network):
        b = est.frame_batch(rgb, depth, K, with_depth=True)
        with torch.inference_mode():
            network(b)
        stage2.refine(b, s2_out, cls_to_obj, image_scale, kp_model)
        return poses_from_outputs(kp_model=kp_model, cls_to_obj=cls_to_obj, **outs)

    times["end to end + stage 2"] = timed(lambda: end_to_end_stage2(model), repeats)
    # --compile (so3pose.nn.compiled): the VN edge convolutions of both stages as fused kernels
    vn_layers = [m for n in (model, crop_net, mug_net) for m in n.modules()
                 if isinstance(m, VNEdgeConv)]  # fmt: skip

    def with_kernels(flag: bool):
        def run():
            for layer in vn_layers:
                layer.compiled_edges = flag
            return end_to_end_stage2(model)

        return run

    t0 = time.perf_counter()
    if not quick:
        with_kernels(True)()  # compiles (untimed; Inductor's disk cache makes later runs quicker)
        compile_s = time.perf_counter() - t0
        times["end to end + stage 2, compiled"] = timed(with_kernels(True), repeats)
        pairs.append(
            (
                f"end to end + stage 2: eager -> --compile (first call {compile_s:.0f} s)",
                *compare(with_kernels(False), with_kernels(True), repeats),
            )
        )
    for layer in vn_layers:
        layer.compiled_edges = False  # the ONNX export below traces the eager layers
    if "onnx" in backends and DEVICE.type == "cpu":
        from so3pose.runtime_onnx import OnnxNetwork

        net = OnnxNetwork(model=model, threads=torch.get_num_threads())
        with torch.no_grad():
            ref = model(batch)
        got = net(batch)
        onnx_diff = max(float((got[k] - ref[k]).abs().max()) for k in got)
        times["network (onnx)"] = timed(lambda: net(batch), repeats)
        times["end to end (onnx)"] = timed(lambda: end_to_end(net), repeats)
        from so3pose.runtime_onnx import OnnxCropNetwork

        # the same stage 2 with its crop networks in ONNX Runtime (exported once, untimed)
        for part in stage2.parts:
            part.net = OnnxCropNetwork(net=part.net, threads=torch.get_num_threads())
        run_stage2()
        times["stage 2 (onnx)"] = timed(run_stage2, repeats)
        times["end to end + stage 2 (onnx)"] = timed(lambda: end_to_end_stage2(net), repeats)

        def net_torch():
            with torch.inference_mode():
                model(batch)

        pairs.append(
            (
                "network: torch eager -> ONNX Runtime",
                *compare(net_torch, lambda: net(batch), repeats),
            )
        )
    else:
        onnx_diff = float("nan")
    from torch.utils.flop_counter import FlopCounterMode

    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model(batch)
    rot, trans = _pose_errors(hyps, frame)
    return {
        "gflops": counter.get_total_flops() / 1e9,
        "name": name,
        "n_points": n_points,
        "rgb_size": list(batch["rgb"].shape[-2:]),
        "n_poses": len(hyps),
        "max_rot_deg": rot,
        "max_trans_mm": trans,
        "onnx_max_abs_diff": onnx_diff,
        "times": times,
        "pairs": pairs,
        "peak_mb": rss_mb(),
        "device": str(DEVICE),
        "peak_gpu_mb": peak_gpu_mb(),
    }


def peak_gpu_mb() -> float:
    """Peak CUDA memory allocated by this process, MB (NaN on the CPU)."""
    if DEVICE.type != "cuda":
        return float("nan")
    return torch.cuda.max_memory_allocated(DEVICE) / 2**20


def _pose_errors(hyps, frame) -> tuple[float, float]:
    from so3pose.geometry import geodesic_angle

    gt = {inst.obj_id: inst for inst in frame.instances}
    rot = [float(np.degrees(geodesic_angle(h.R, gt[h.obj_id].R))) for h in hyps]
    trans = [float(np.linalg.norm(h.t - gt[h.obj_id].t)) * 1e3 for h in hyps]
    return max(rot, default=float("nan")), max(trans, default=float("nan"))


# -- 2. training ---------------------------------------------------------------------------------
def train_child(name: str, batch_size: int, repeats: int, quick: bool) -> dict:
    """Median time of a training step and the peak RSS of this process (run fresh)."""
    from so3pose.config import default_n_points
    from so3pose.data.dataset import collate, make_sample
    from so3pose.models import build_model

    frame, obj_ids, keypoints, _ = make_scene()
    torch.manual_seed(0)
    model = build_model(name, n_objects=len(obj_ids)).train().to(DEVICE)
    cfg = model.cfg
    n_points = 1024 if quick else default_n_points(name)
    image_scale = cfg.image_size[1] / frame.depth.shape[1]
    if quick:
        image_scale = min(image_scale, 0.25)
    rng = np.random.default_rng(0)

    def prepare():
        return make_sample(frame, obj_ids, keypoints, n_points, rng, image_scale)

    t_prep = timed(prepare, repeats, warmup=0)
    batch = collate([prepare() for _ in range(batch_size)])
    batch = {k: v.to(DEVICE) if torch.is_tensor(v) else v for k, v in batch.items()}
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    base = rss_mb()

    def step():
        opt.zero_grad(set_to_none=True)
        losses = model.compute_losses(batch, model(batch))
        losses["total"].backward()
        opt.step()

    t_step = timed(step, repeats)
    return {
        "name": name,
        "batch_size": batch_size,
        "n_points": n_points,
        "rgb_size": list(batch["rgb"].shape[-2:]),
        "prep": t_prep,
        "step": t_step,
        "peak_mb": rss_mb(),
        "base_mb": base,
        "device": str(DEVICE),
        "peak_gpu_mb": peak_gpu_mb(),
    }


def malloc_child(repeats: int, quick: bool) -> dict:
    """``Estimator.predict`` of the shipped demo pair on the benchmark frame and a ``small``
    training step (:func:`train_child`), timed in this process (whose malloc the caller set)."""
    from so3pose.engine.demo import shipped_checkpoint
    from so3pose.errors import So3poseError
    from so3pose.runtime_onnx import load_estimator

    path = shipped_checkpoint()
    if path is None:
        raise So3poseError("the shipped demo checkpoint is not in this installation")
    est = load_estimator(path, device="cpu")
    frame = make_scene()[0]

    def predict():
        return est.predict(frame.rgb, frame.depth, frame.K)

    faults0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    res: dict[str, object] = {"predict": timed(predict, repeats * 2)}
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults0
    res["predict_faults"] = faults / (repeats * 2 + 1)
    res["train"] = train_child("small", 4, repeats, quick)
    return res


def malloc_pairs(common: list[str]) -> list[tuple]:
    """The section's pairs: two fresh processes of each setting, in turn."""
    runs: dict[str, list[dict]] = {"default": [], "keep": []}
    for _ in range(2):
        for mode in runs:
            runs[mode].append(child(["malloc", "-", *common, "--malloc", mode]))

    def pooled(key, sub=None):
        def take(r):
            return r[key] if sub is None else r[key][sub]

        return [{k: sum((take(r)[k] for r in runs[m]), []) for k in ("wall", "cpu")}
                for m in ("default", "keep")]  # fmt: skip

    faults = [statistics.median(r["predict_faults"] for r in runs[m]) for m in runs]
    return [
        (f"predict, shipped pair: glibc malloc defaults -> freed memory kept "
         f"({faults[0]:.0f} -> {faults[1]:.0f} page faults)", *pooled("predict")),
        ("training step, small, batch 4: glibc malloc defaults -> freed memory kept",
         *pooled("train", "step")),
    ]  # fmt: skip


# -- 4. ratios of the other issues ---------------------------------------------------------------
def ratios(quick: bool, repeats: int) -> list[tuple[str, str]]:
    """ADD-S KD-tree vs brute force, mean shift vs sklearn, kNN memory by size."""
    rows: list[tuple[str, str]] = []
    import bench_metrics
    import bench_voting
    from scipy.spatial.transform import Rotation

    from so3pose import metrics
    from so3pose.voting import mean_shift

    pts, _src = bench_metrics.load_points()
    n_pairs = 10 if quick else 50
    Rs = Rotation.random(2 * n_pairs, random_state=1).as_matrix()
    ts = np.random.default_rng(0).normal(scale=0.02, size=(2 * n_pairs, 3)) + [0.0, 0.0, 0.8]
    kd, brute, blas = [], [], []
    for i in range(n_pairs):  # interleaved: the three methods see the same machine load
        p = (Rs[2 * i], ts[2 * i], Rs[2 * i + 1], ts[2 * i + 1], pts)
        kd += timed(lambda p=p: metrics.adds(*p), 1, warmup=0)["wall"]
        brute += timed(lambda p=p: metrics.adds_naive(*p), 1, warmup=0)["wall"]
        blas += timed(lambda p=p: bench_metrics.adds_brute_blas(*p), 1, warmup=0)["wall"]
    k = statistics.median(kd)
    rows.append(
        (
            f"ADD-S KD-tree vs brute force ({len(pts)} pts, {n_pairs} pairs)",
            f"{statistics.median(brute) / k:.1f}x vs broadcasting, "
            f"{statistics.median(blas) / k:.1f}x vs BLAS form (KD-tree {k * 1e3:.2f} ms/pair)",
        )
    )

    votes = bench_voting.votes_2000(np.random.default_rng(0))
    v32 = torch.tensor(votes, dtype=torch.float32)
    t_ms = timed(lambda: mean_shift(v32), repeats * 3)
    label = "mean shift vs sklearn MeanShift (2000 votes)"
    try:
        from sklearn.cluster import MeanShift
    except ImportError:  # a test dependency, not one of the package's
        rows.append(
            (label, f"not run (scikit-learn not installed; so3pose {med(t_ms) * 1e3:.1f} ms)")
        )
    else:
        t_sk = timed(lambda: MeanShift(bandwidth=0.04).fit(votes), 1 if quick else 3, warmup=0)
        rows.append(
            (
                label,
                f"{med(t_sk) / med(t_ms):.0f}x wall, "
                f"{med(t_sk, 'cpu') / med(t_ms, 'cpu'):.0f}x CPU "
                f"(so3pose {med(t_ms) * 1e3:.1f} ms, sklearn {med(t_sk) * 1e3:.0f} ms)",
            )
        )

    sizes = (1600, 3200) if quick else (3200, 6400, 12800)
    for task in ("kdtree", "forward"):
        mems = []
        for n in sizes:
            cmd = [sys.executable, str(BENCH_DIR / "bench_knn.py"), "--child", task, str(n)]
            cmd += ["--threads", str(torch.get_num_threads()), "--repeats", "1"]
            out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
            mems.append(json.loads(out.strip().splitlines()[-1])["peak_mb"])
        label = "kNN (cKDTree)" if task == "kdtree" else "kNN + VN encoder forward"
        rows.append(
            (
                f"{label} peak MB at {'/'.join(map(str, sizes))} points",
                " / ".join(f"{m:.0f}" for m in mems)
                + "  (ratios "
                + " : ".join(f"{m / max(mems[0], 1e-9):.2f}" for m in mems)
                + ")",
            )
        )
    return rows


# -- report --------------------------------------------------------------------------------------
LATENCY_ROWS = (
    *STAGES,
    ("knn", "  of which kNN (cKDTree, once)"),
    ("vn reference", f"VN encoder, {REFERENCE_POINTS} pts (machine ref.)"),
    ("network (torch)", "network, torch eager (forward)"),
    ("network (torch, AMP)", "network, torch eager + autocast"),
    ("network (onnx)", "network, ONNX Runtime"),
    ("end to end (torch)", "end to end, torch (no ICP)"),
    ("stage 2", "stage 2 (5 objects; shipped layout, + the mug's net)"),
    ("end to end + stage 2", "end to end + stage 2, torch"),
    ("end to end + stage 2, compiled", "end to end + stage 2, --compile"),
    ("end to end (onnx)", "end to end, ONNX Runtime (no ICP)"),
    ("stage 2 (onnx)", "stage 2, crop network in ONNX Runtime"),
    ("end to end + stage 2 (onnx)", "end to end + stage 2, ONNX Runtime"),
)


def print_latency(results: list[dict]) -> None:
    w = 34
    device = results[0].get("device", "cpu") if results else "cpu"
    print(f"\n## Per-frame latency, 640x480 frame, 5 objects, network on {device}")
    print("ms: wall median [min-max] | process CPU median (both threads)")
    head = f"{'stage':<36}" + "".join(f"{r['name']:>{w}}" for r in results)
    print(head)
    print("-" * len(head))
    for key, label in LATENCY_ROWS:
        if any(key in r["times"] for r in results):
            print(f"{label:<36}" + "".join(f"{fmt_ms(r['times'].get(key)):>{w}}" for r in results))
    size = [f"{r['n_points']} / {'x'.join(map(str, r['rgb_size']))}" for r in results]
    print(f"{'points / network RGB size':<36}" + "".join(f"{s:>{w}}" for s in size))
    errs = [
        f"{r['n_poses']}, {r['max_rot_deg']:.2f} deg, {r['max_trans_mm']:.2f} mm" for r in results
    ]
    print(f"{'poses, max error (noisy GT votes)':<36}" + "".join(f"{e:>{w}}" for e in errs))
    flops = [f"{r['gflops']:.1f}" for r in results]
    print(f"{'network GFLOP per frame (matmul/conv)':<36}" + "".join(f"{f:>{w}}" for f in flops))
    if any("network (onnx)" in r["times"] for r in results):
        diffs = [f"{r['onnx_max_abs_diff']:.1e}" for r in results]
        print(f"{'max |ONNX - torch| output':<36}" + "".join(f"{d:>{w}}" for d in diffs))
    print(
        f"{'peak RSS of the process (MB)':<36}"
        + "".join(f"{r['peak_mb']:>{w}.0f}" for r in results)
    )
    if device.startswith("cuda"):
        gpu = "".join(f"{r['peak_gpu_mb']:>{w}.0f}" for r in results)
        print(f"{'peak CUDA memory allocated (MB)':<36}" + gpu)
    print("voting = (voting + fitting) - median fitting time, both on the same outputs.")
    print_pairs("\n## Optimisations: before -> after, measured in this run (wall ms | CPU ms)",
                results)  # fmt: skip


def print_pairs(title: str, results: list[dict]) -> None:
    """``title``, then one line per before -> after pair of each result's ``pairs``."""
    print(title)
    for r in results:
        for label, before, after in r["pairs"]:
            print(
                f"{r['name']:<6} {label:<72} {med(before) * 1e3:8.1f} -> {med(after) * 1e3:8.1f}"
                f"  ({med(before) / med(after):4.1f}x) | CPU {med(before, 'cpu') * 1e3:7.0f} -> "
                f"{med(after, 'cpu') * 1e3:7.0f} ({med(before, 'cpu') / med(after, 'cpu'):4.1f}x)"
            )


def print_train(results: list[dict]) -> None:
    device = results[0].get("device", "cpu") if results else "cpu"
    print(f"\n## Training on {device} (one step: forward, losses incl. SO3, backward, Adam)")
    head = (
        f"{'model':<8}{'batch':>6}{'points':>8}{'RGB':>9}{'step ms wall [min-max] | CPU':>34}"
        f"{'samples/s':>11}{'prep ms/sample':>16}{'peak RSS MB':>13}"
    )
    print(head)
    print("-" * len(head))
    for r in results:
        print(
            f"{r['name']:<8}{r['batch_size']:>6}{r['n_points']:>8}"
            f"{'x'.join(map(str, r['rgb_size'])):>9}{fmt_ms(r['step']):>34}"
            f"{r['batch_size'] / med(r['step']):>11.2f}{med(r['prep']) * 1e3:>16.1f}"
            f"{r['peak_mb']:>13.0f}"
        )


def missing_packages(names: tuple[str, ...]) -> list[str]:
    """The packages of ``names`` that cannot be imported."""
    import importlib

    out = []
    for name in names:
        try:
            importlib.import_module(name)
        except ImportError:
            out.append(name)
    return out


def resolve_backends(requested: list[str] | None) -> tuple[list[str], str | None]:
    """The latency table's backends and a one-line note when the ONNX rows are left out.

    ``requested`` None (the default): torch, and onnx when onnx and onnxruntime import. An
    explicit ``onnx`` without them is a :class:`So3poseError` naming the install command.
    """
    from so3pose.errors import So3poseError

    backends = list(requested or BACKENDS)
    if "onnx" not in backends:
        return backends, None
    absent = missing_packages(ONNX_PACKAGES)
    if not absent:
        return backends, None
    names = " and ".join(absent)
    if requested is not None:
        raise So3poseError(f"--backends onnx needs {names}, not installed here: {ONNX_INSTALL}")
    backends.remove("onnx")
    return backends, f"ONNX Runtime rows: not run ({names} not installed; {ONNX_INSTALL} adds them)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="CI-size run (small inputs, 2 repeats)")
    ap.add_argument("--models", nargs="+", default=["small", "paper"], metavar="NAME")
    ap.add_argument("--repeats", type=int, default=None, help="runs per figure (default 5)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    ap.add_argument(
        "--backends",
        nargs="+",
        default=None,
        choices=BACKENDS,
        help="network runtimes of the latency table (default: torch, and onnx when onnx and "
        "onnxruntime are installed)",
    )
    ap.add_argument("--skip", nargs="*", default=[], choices=SECTIONS, help="sections to skip")
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the raw figures")
    ap.add_argument(
        "--omp-wait-policy",
        default="auto",
        choices=("auto", "passive", "active", "inherit"),
        help="OMP_WAIT_POLICY of the measuring processes (default auto, as the so3pose CLI: "
        "active on an idle machine, passive once the load reaches half the cores, where "
        "spinning OpenMP workers made torch 10-30x slower)",
    )
    ap.add_argument(
        "--device",
        default="cpu",
        choices=("cpu", "cuda"),
        help="where the network runs in the latency and training sections (default cpu; cuda: "
        "the ONNX rows are left out, ONNX Runtime runs on the CPU here)",
    )
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    ap.add_argument("--malloc", default="keep", choices=("keep", "default"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    global DEVICE
    if args.device == "cuda" and not torch.cuda.is_available():
        from so3pose.errors import So3poseError

        raise So3poseError("--device cuda: no CUDA device is available")
    DEVICE = torch.device(args.device)
    repeats = args.repeats or (2 if args.quick else 5)
    if args.child:
        from so3pose.blas import one_blas_thread
        from so3pose.malloc import keep_freed_memory

        if args.malloc == "keep":
            keep_freed_memory()  # as the so3pose CLI does at start
        kind, name = args.child[0], args.child[1]
        with one_blas_thread():  # as so3pose.Estimator.predict and the so3pose CLI run
            if kind == "malloc":
                res = malloc_child(repeats, args.quick)
            elif kind == "latency":
                res = latency_child(name, repeats, args.quick, args.backends or ["torch"])
            elif kind == "ratios":
                res = {"rows": ratios(args.quick, repeats)}
            else:
                res = train_child(name, int(args.child[2]), repeats, args.quick)
        print(json.dumps(res))
        return 0

    if args.omp_wait_policy != "inherit":
        # Read by OpenMP when a process starts: applies to the measuring child processes.
        from so3pose.cli import default_wait_policy

        policy = args.omp_wait_policy.upper()
        os.environ["OMP_WAIT_POLICY"] = default_wait_policy() if policy == "AUTO" else policy
    # The children load numpy's BLAS at its own default (a thread per core) and limit it to one
    # thread as the so3pose CLI and Estimator.predict do, so that the pair above can undo it.
    os.environ.pop("OPENBLAS_NUM_THREADS", None)
    backends, onnx_note = resolve_backends(args.backends)
    if args.device == "cuda" and "onnx" in backends:
        backends.remove("onnx")
        onnx_note = "ONNX Runtime rows: not run with --device cuda (ONNX Runtime runs on the CPU)"
    common = ["--threads", str(args.threads), "--repeats", str(repeats), "--device", args.device]
    common += ["--quick"] if args.quick else []
    load0 = os.getloadavg()[0]
    print(
        f"so3pose benchmark: torch {torch.__version__}, {args.threads} threads, CPU "
        f"({os.cpu_count()} cores), {repeats} repeats{' (quick)' if args.quick else ''}, "
        f"load average {load0:.1f} at start, OMP_WAIT_POLICY "
        f"{os.environ.get('OMP_WAIT_POLICY', 'unset')}"
    )
    if args.device == "cuda":
        print(f"CUDA: {torch.cuda.get_device_name(DEVICE)}")
    elif not torch.cuda.is_available():
        print("CUDA: not run (no GPU on this machine)")
    if onnx_note:
        print(onnx_note)
    raw: dict[str, object] = {"argv": sys.argv[1:], "load_start": load0, "backends": backends}
    if "latency" not in args.skip:
        lat = [child(["latency", n, *common, "--backends", *backends]) for n in args.models]
        raw["latency"] = lat
        print_latency(lat)
    if "train" not in args.skip:
        tr = [child(["train", n, "2" if n == "paper" else "4", *common]) for n in args.models]
        raw["train"] = tr
        print_train(tr)
    if "malloc" not in args.skip:
        pairs = malloc_pairs(common)
        raw["malloc"] = pairs
        title = "glibc malloc: defaults -> freed memory kept (so3pose.malloc), fresh processes"
        print_pairs(f"\n## {title} (wall ms | CPU ms)", [{"name": "small", "pairs": pairs}])
    if "ratios" not in args.skip:
        rows = child(["ratios", "-", *common])["rows"]
        raw["ratios"] = rows
        print("\n## Ratios of the other issues")
        for label, value in rows:
            print(f"{label:<56} {value}")
    raw["load_end"] = os.getloadavg()[0]
    print(f"\nload average {raw['load_end']:.1f} at the end (2 cores: above 2 means shared CPUs)")
    if args.json:
        Path(args.json).write_text(json.dumps(raw, indent=1))
    return 0


if __name__ == "__main__":
    from so3pose.errors import So3poseError

    try:
        raise SystemExit(main())
    except So3poseError as e:
        print(f"benchmarks/run.py: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
