import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from toolgen_common import geometry as g


@pytest.fixture(autouse=True)
def float64_default():
    """These tests compare against scipy in double precision; restore the default afterwards."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(previous)


@pytest.fixture
def rotations():
    return Rotation.random(64, random_state=0)


def test_quaternion_convention_matches_scipy_xyzw(rotations):
    q = torch.tensor(rotations.as_quat())  # scipy: (x, y, z, w)
    np.testing.assert_allclose(g.quat_to_matrix(q), rotations.as_matrix(), atol=1e-12)
    back = g.matrix_to_quat(torch.tensor(rotations.as_matrix()))
    sign = torch.sign((back * q).sum(-1, keepdim=True))
    np.testing.assert_allclose(back * sign, q, atol=1e-10)
    assert (back[:, 3] >= 0).all()


def test_euler_convention_is_extrinsic_xyz(rotations):
    e = torch.tensor(rotations.as_euler("xyz"))
    np.testing.assert_allclose(g.euler_to_matrix(e), rotations.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(g.euler_to_matrix(g.matrix_to_euler(torch.tensor(rotations.as_matrix()))),
                               rotations.as_matrix(), atol=1e-10)  # fmt: skip


def test_axis_angle_round_trip_and_small_angles(rotations):
    v = torch.tensor(rotations.as_rotvec())
    np.testing.assert_allclose(g.axis_angle_to_matrix(v), rotations.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(g.matrix_to_axis_angle(g.axis_angle_to_matrix(v)), v, atol=1e-9)
    tiny = torch.tensor([[1e-9, -2e-9, 3e-9]])
    np.testing.assert_allclose(g.matrix_to_axis_angle(g.axis_angle_to_matrix(tiny)), tiny, atol=1e-15)


def test_se3_exp_log_inverse_compose():
    xi = torch.randn(32, 6, generator=torch.Generator().manual_seed(1))
    xi[:, 3:] *= (
        2.5 * torch.rand(32, 1, generator=torch.Generator().manual_seed(5)) / xi[:, 3:].norm(dim=1, keepdim=True)
    )
    T = g.se3_exp(xi)
    np.testing.assert_allclose(g.se3_log(T), xi, atol=1e-9)
    eye = torch.eye(4).expand(32, 4, 4)
    np.testing.assert_allclose(T @ g.pose_inverse(T), eye, atol=1e-12)
    p = torch.randn(32, 10, 3)
    np.testing.assert_allclose(g.transform_points(T[1:2] @ T[0:1], p[:1]),
                               g.transform_points(T[1:2], g.transform_points(T[0:1], p[:1])), atol=1e-12)  # fmt: skip


def test_kabsch_recovers_pose_and_weights_matter():
    gen = torch.Generator().manual_seed(2)
    src = torch.randn(100, 3, generator=gen)
    T = g.se3_exp(torch.tensor([0.1, -0.2, 0.3, 0.5, -1.0, 2.0]))
    np.testing.assert_allclose(g.kabsch(src, g.transform_points(T, src)), T, atol=1e-10)
    dst = g.transform_points(T, src)
    dst[:10] += 5.0  # outliers: zero weight removes them
    w = torch.ones(100)
    w[:10] = 0
    np.testing.assert_allclose(g.kabsch(src, dst, w), T, atol=1e-10)
    reflected = src * torch.tensor([1.0, 1.0, -1.0])  # a reflection is never returned
    assert torch.det(g.kabsch(src, reflected)[:3, :3]) > 0


def test_chamfer_definitions():
    a = torch.tensor([[0.0, 0, 0], [1, 0, 0]])
    b = torch.tensor([[0.0, 0, 0.5]])
    # a->b distances: 0.5 and sqrt(1.25); b->a: 0.5
    assert g.chamfer(a, b, two_way=False, squared=True) == pytest.approx((0.25 + 1.25) / 2)
    assert g.chamfer(a, b, two_way=False, squared=False) == pytest.approx((0.5 + 1.25**0.5) / 2)
    assert g.chamfer(a, b) == pytest.approx((0.25 + 1.25) / 2 + 0.25)


def test_chunked_chamfer_equals_direct_and_batches():
    gen = torch.Generator().manual_seed(3)
    a, b = torch.rand(3, 1000, 3, generator=gen), torch.rand(3, 700, 3, generator=gen)
    direct = torch.cdist(a, b).pow(2).min(-1).values.mean(-1) + torch.cdist(b, a).pow(2).min(-1).values.mean(-1)
    np.testing.assert_allclose(g.chamfer(a, b, chunk=97), direct, rtol=1e-9)


def test_normalized_chamfer_decrease():
    gen = torch.Generator().manual_seed(4)
    goal = torch.rand(500, 3, generator=gen)
    start = goal + 0.3
    assert g.normalized_chamfer_decrease(start, goal, goal) == pytest.approx(1.0)
    assert g.normalized_chamfer_decrease(start, start, goal) == pytest.approx(0.0)
    assert g.normalized_chamfer_decrease(start, goal + 0.15, goal) > 0.5


def test_principal_frame_variants_turn_the_frame_over_when_its_second_axis_sign_is_a_guess():
    rng = np.random.default_rng(0)
    # A "ladle": skewed along its long axis (x), mirror-symmetric across y, skewed in z; a lopsided cloud.
    ladle = np.stack([rng.exponential(0.05, 4000), rng.normal(0, 0.02, 4000), rng.exponential(0.01, 4000)], 1)
    lopsided = rng.exponential(size=(4000, 3)) * [0.05, 0.02, 0.01]
    for cloud, count in ((ladle, 2), (lopsided, 1)):
        points = torch.from_numpy(cloud - cloud.mean(0))
        frames = g.principal_frame_variants(points, 0.3)
        assert len(frames) == count
        torch.testing.assert_close(frames[0], g.principal_frame(points[None])[0])
    points = torch.from_numpy(ladle - ladle.mean(0))
    principal, turned = g.principal_frame_variants(points, 0.3)
    assert torch.allclose(torch.linalg.det(turned), torch.ones((), dtype=turned.dtype))  # still a rotation
    torch.testing.assert_close(torch.diag(principal.T @ turned), torch.tensor([1.0, -1.0, -1.0], dtype=turned.dtype))
    assert len(g.principal_frame_variants(points, 0.0)) == 1
