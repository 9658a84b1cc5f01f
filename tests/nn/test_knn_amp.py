"""kNN under mixed precision (``so3pose train`` on CUDA runs the forward under autocast).

``baddbmm`` is on autocast's lower-precision list, so the brute-force distances were computed in
bfloat16, where neighbours a few millimetres apart in a cloud 0.8 m from the camera tie or swap.
CPU autocast has the same op list, so this runs without a GPU.
"""

import torch

from so3pose.nn.knn import knn_indices


def test_brute_knn_is_exact_under_bf16_autocast():
    torch.manual_seed(0)
    pts = torch.rand(2, 2048, 3) * 0.3 + torch.tensor([0.0, 0.0, 0.8])
    ref = knn_indices(pts, 16, method="kdtree")
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = knn_indices(pts, 16, method="brute")
    assert got.dtype == torch.int64
    assert torch.equal(got[..., 0], ref[..., 0])  # the point itself first
    assert torch.equal(got.sort(-1).values, ref.sort(-1).values)
