"""Tests of the chunked kNN against brute force (torch.cdist + topk, and scikit-learn)."""

import numpy as np
import pytest
import torch

from so3pose.errors import So3poseError
from so3pose.nn.knn import gather_neighbors, knn_indices, max_over_neighbors


@pytest.mark.parametrize(
    "method,chunk_size", [("brute", 1), ("brute", 7), ("brute", 64), ("brute", 1024), ("kdtree", 1)]
)
def test_knn_matches_cdist(method, chunk_size):
    gen = torch.Generator().manual_seed(0)
    pts = torch.rand(3, 200, 3, generator=gen, dtype=torch.float64) + 5.0  # far from origin
    idx = knn_indices(pts, 16, chunk_size=chunk_size, method=method)
    ref = torch.cdist(pts, pts).topk(16, dim=-1, largest=False, sorted=True).indices
    assert idx.dtype == torch.int64 and idx.shape == (3, 200, 16)
    assert torch.equal(idx, ref)


@pytest.mark.parametrize("method", ["brute", "kdtree"])
def test_knn_matches_sklearn_float32(method):
    from sklearn.neighbors import NearestNeighbors

    rng = np.random.default_rng(1)
    pts = rng.normal(size=(500, 3)).astype(np.float32)
    idx = knn_indices(torch.from_numpy(pts)[None], 8, chunk_size=100, method=method)[0].numpy()
    dist_ref, _ = NearestNeighbors(n_neighbors=8).fit(pts).kneighbors(pts)
    # compare distances (robust to float32 near-ties), and the self index in column 0
    dist = np.linalg.norm(pts[idx] - pts[:, None], axis=-1)
    np.testing.assert_allclose(np.sort(dist, axis=1), dist_ref, atol=1e-5)
    assert (idx[:, 0] == np.arange(500)).all()


@pytest.mark.parametrize("method", ["brute", "kdtree"])
@pytest.mark.parametrize("k", [1, 3, 5])
def test_self_first_with_duplicates(method, k):
    pts = torch.zeros(1, 10, 3)
    pts[0, 5:] = 1.0  # two groups of five identical points
    idx = knn_indices(pts, k, chunk_size=3, method=method)
    assert idx.shape == (1, 10, k)
    assert torch.equal(idx[0, :, 0], torch.arange(10))
    assert (idx[0, :5] < 5).all() and (idx[0, 5:] >= 5).all()
    for row in idx[0]:  # no repeated neighbour
        assert len(set(row.tolist())) == k


def test_auto_is_kdtree_on_cpu_and_equals_brute():
    pts = torch.randn(2, 300, 3)
    assert torch.equal(knn_indices(pts, 10), knn_indices(pts, 10, method="kdtree"))
    assert torch.equal(knn_indices(pts, 10), knn_indices(pts, 10, method="brute"))


def test_gather_neighbors():
    x = torch.randn(2, 4, 3, 30)
    idx = knn_indices(torch.randn(2, 30, 3), 5)
    g = gather_neighbors(x, idx)
    assert g.shape == (2, 4, 3, 30, 5)
    ref = torch.stack([x[b][..., idx[b]] for b in range(2)])
    assert torch.equal(g, ref)
    assert torch.equal(gather_neighbors(x, idx[:, 7:12]), ref[..., 7:12, :])  # a chunk of rows


def test_max_over_neighbors_against_a_loop():
    x = torch.randn(3, 7, 40, dtype=torch.float64)
    idx = knn_indices(torch.randn(3, 40, 3), 6)
    ref = torch.empty(3, 7, 40, dtype=torch.float64)
    for b in range(3):
        for i in range(40):
            ref[b, :, i] = torch.stack([x[b, :, j] for j in idx[b, i]], -1).max(-1).values
    assert torch.equal(max_over_neighbors(x, idx), ref)
    assert torch.equal(max_over_neighbors(x, idx[:, 5:9]), ref[..., 5:9])  # a chunk of rows
    with pytest.raises(So3poseError, match="idx must be"):
        max_over_neighbors(x, idx[0])


def test_errors():
    with pytest.raises(So3poseError, match="points must be"):
        knn_indices(torch.randn(10, 3), 2)
    with pytest.raises(So3poseError, match="k must be"):
        knn_indices(torch.randn(1, 10, 3), 11)
    with pytest.raises(So3poseError, match="method must be"):
        knn_indices(torch.randn(1, 10, 3), 2, method="ball")
    with pytest.raises(So3poseError, match="NaN"):
        knn_indices(torch.full((1, 10, 3), float("nan")), 2)
    with pytest.raises(So3poseError, match="idx must be"):
        gather_neighbors(torch.randn(1, 2, 3, 10), torch.zeros(2, 9, 2, dtype=torch.int64))
