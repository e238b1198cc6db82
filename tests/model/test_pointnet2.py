"""PointNet++ operators against brute-force numpy, and the modules' shapes."""

import numpy as np
import pytest
import torch

from toolgen_model.pointnet2 import (
    PointNet2Encoder,
    PointNet2Segmentation,
    ball_query,
    farthest_point_sample,
    three_nn_interpolate,
)


def brute_fps(points: np.ndarray, n: int) -> list[int]:
    chosen = [0]
    for _ in range(n - 1):
        d = np.min([((points - points[c]) ** 2).sum(1) for c in chosen], axis=0)
        chosen.append(int(d.argmax()))
    return chosen


def test_farthest_point_sample_matches_brute_force():
    xyz = torch.rand(3, 200, 3, generator=torch.Generator().manual_seed(0))
    index = farthest_point_sample(xyz, 25)
    for b in range(3):
        assert index[b].tolist() == brute_fps(xyz[b].numpy().astype(np.float64), 25)


def test_ball_query_returns_the_nearest_points_inside_the_ball():
    g = torch.Generator().manual_seed(1)
    xyz = torch.rand(2, 300, 3, generator=g)
    centres = xyz[:, :40]
    radius, k = 0.15, 8
    index = ball_query(xyz, centres, radius, k)
    assert index.shape == (2, 40, k)
    for b in range(2):
        for s in range(40):
            d = np.linalg.norm(xyz[b].numpy() - centres[b, s].numpy(), axis=1)
            inside = np.flatnonzero(d <= radius)
            nearest = inside[np.argsort(d[inside], kind="stable")][:k]
            got = index[b, s].numpy()
            assert set(got[: len(nearest)]) == set(nearest)
            assert set(got) <= set(inside)  # padding repeats a point inside the ball (the nearest)


def test_three_nn_interpolation_matches_brute_force():
    g = torch.Generator().manual_seed(2)
    xyz, features, query = (
        torch.rand(1, 50, 3, generator=g),
        torch.rand(1, 50, 4, generator=g),
        torch.rand(1, 7, 3, generator=g),
    )
    out = three_nn_interpolate(query, xyz, features)[0].numpy()
    for q in range(7):
        d2 = ((xyz[0].numpy() - query[0, q].numpy()) ** 2).sum(1)
        nn = np.argsort(d2)[:3]
        w = 1 / (d2[nn] + 1e-8)
        np.testing.assert_allclose(out[q], (features[0].numpy()[nn] * (w / w.sum())[:, None]).sum(0), rtol=1e-4)


@pytest.mark.parametrize("n", [64, 257])
def test_module_shapes_and_query_subset(n):
    torch.manual_seed(0)
    xyz, labels = torch.rand(2, n, 3), torch.rand(2, n, 3)
    assert PointNet2Encoder(3, 48)(xyz, labels).shape == (2, 48)
    seg = PointNet2Segmentation(3, 16)
    full = seg(xyz, labels)
    assert full.shape == (2, n, 16)
    query = torch.arange(5, 20)[None].expand(2, -1)
    torch.testing.assert_close(seg(xyz, labels, query), full[:, 5:20])
