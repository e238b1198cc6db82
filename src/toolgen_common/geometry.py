"""Geometry core used by every role: rotations, SE(3), rigid fits, Chamfer distances, the task metric.

Conventions (the only ones in the code base):
- Quaternions are (x, y, z, w), as in geometry_msgs, unit norm.
- Euler angles are (a, b, c) about the fixed x, y, z axes ("extrinsic xyz", scipy's "xyz"):
  R = Rz(c) @ Ry(b) @ Rx(a).
- A pose is a 4x4 homogeneous matrix mapping points of the child frame into the parent frame.
- se(3) tangent vectors are (rho, phi): translation part first, rotation vector second.
All functions take torch tensors with arbitrary leading batch dimensions (float32 or float64).
"""

from __future__ import annotations

import torch

_EPS = 1e-8


# ---------------------------------------------------------------- rotations
def skew(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrix."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(v.shape[:-1] + (3, 3))


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) quaternion (x, y, z, w) -> (..., 3, 3); q is normalised first."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    x, y, z, w = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation -> (..., 4) quaternion (x, y, z, w) with w >= 0."""
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # Four algebraically equal solutions (each scaled by 4 * one component); per element take the one
    # with the largest scale, which is the numerically stable choice.
    scales = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    cands = torch.stack(
        [
            torch.stack([m21 - m12, m02 - m20, m10 - m01, scales[..., 0]], -1),
            torch.stack([scales[..., 1], m01 + m10, m02 + m20, m21 - m12], -1),
            torch.stack([m01 + m10, scales[..., 2], m12 + m21, m02 - m20], -1),
            torch.stack([m02 + m20, m12 + m21, scales[..., 3], m10 - m01], -1),
        ],
        dim=-2,
    )
    pick = scales.argmax(-1)
    q = torch.gather(cands, -2, pick[..., None, None].expand(pick.shape + (1, 4))).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., 3:4] < 0, -q, q)


def axis_angle_to_matrix(v: torch.Tensor) -> torch.Tensor:
    """Rodrigues: (..., 3) rotation vector [rad] -> (..., 3, 3). Smooth at zero."""
    theta2 = (v * v).sum(-1, keepdim=True)[..., None]
    theta = theta2.clamp_min(_EPS**2).sqrt()
    small = theta2 < 1e-8
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2.clamp_min(_EPS**2))
    K = skew(v)
    eye = torch.eye(3, dtype=v.dtype, device=v.device).expand(K.shape)
    return eye + a * K + b * (K @ K)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 3) rotation vector [rad], angle in [0, pi]."""
    q = matrix_to_quat(R)
    s = q[..., :3].norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(s, q[..., 3:4])
    scale = torch.where(s < 1e-7, 2.0 / q[..., 3:4].clamp_min(_EPS), angle / s.clamp_min(_EPS))
    return q[..., :3] * scale


def euler_to_matrix(e: torch.Tensor) -> torch.Tensor:
    """(..., 3) extrinsic xyz Euler angles [rad] -> (..., 3, 3) = Rz(c) Ry(b) Rx(a)."""
    a, b, c = e.unbind(-1)
    ca, sa, cb, sb, cc, sc = a.cos(), a.sin(), b.cos(), b.sin(), c.cos(), c.sin()
    rows = [
        cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa,
        sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa,
        -sb, cb * sa, cb * ca,
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(e.shape[:-1] + (3, 3))


def matrix_to_euler(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 3) extrinsic xyz Euler angles [rad]; b in [-pi/2, pi/2]."""
    b = torch.asin((-R[..., 2, 0]).clamp(-1.0, 1.0))
    a = torch.atan2(R[..., 2, 1], R[..., 2, 2])
    c = torch.atan2(R[..., 1, 0], R[..., 0, 0])
    return torch.stack([a, b, c], dim=-1)


def orthonormalise(R: torch.Tensor) -> torch.Tensor:
    """Nearest rotation (..., 3, 3) to R in the Frobenius norm (SVD, det-corrected). Kabsch uses it; on a nearly
    orthonormal float32 R cast to float64 it makes the result rigid to float64 precision."""
    U, _, Vh = torch.linalg.svd(R)
    d = torch.det(U @ Vh)
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=-1))
    return U @ D @ Vh


def rotation_from_6d(x: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> rotations (..., 3, 3): the first two columns by Gram-Schmidt of the two 3-vectors, the third
    their cross product (a continuous parameterisation of SO(3), Zhou et al. 2019)."""
    first = torch.nn.functional.normalize(x[..., :3], dim=-1)
    second = x[..., 3:]
    second = torch.nn.functional.normalize(second - (first * second).sum(-1, keepdim=True) * first, dim=-1)
    return torch.stack([first, second, torch.linalg.cross(first, second)], dim=-1)


def principal_frame(points: torch.Tensor) -> torch.Tensor:
    """Rotations R (B, 3, 3) whose columns are the principal axes of centred clouds (B, N, 3), largest variance
    first, each axis signed so the third moment along it is positive; right-handed."""
    cov = points.transpose(1, 2) @ points / points.shape[1]
    _, vectors = torch.linalg.eigh(cov.double())  # ascending
    axes = vectors.flip(-1).to(points.dtype)
    skew = ((points @ axes) ** 3).mean(1)  # (B, 3)
    axes = axes * torch.where(skew < 0, -1.0, 1.0)[:, None, :]
    third = torch.linalg.cross(axes[..., 0], axes[..., 1])
    return torch.stack([axes[..., 0], axes[..., 1], third], dim=-1)


def principal_frame_variants(points: torch.Tensor, min_skew: float) -> torch.Tensor:
    """The principal frame (`principal_frame`) of one centred cloud (N, 3), and, when the normalised third moment
    |E[x^3]| / sigma^3 along its second axis is below min_skew (the sign of that axis a guess: across a
    mirror-symmetric tool, which a one-sided view flips), the same frame turned over about its first axis (the
    second and third axes negated): (V, 3, 3), V 1 or 2, the principal frame first."""
    R = principal_frame(points[None])[0]
    along = points @ R[:, 1]
    skew = (along**3).mean() / along.var(unbiased=False).clamp_min(1e-30) ** 1.5
    if skew.abs() >= min_skew:
        return R[None]
    return torch.stack([R, R * torch.tensor([1.0, -1.0, -1.0], dtype=R.dtype)])


# ---------------------------------------------------------------- SE(3)
def make_pose(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3), (..., 3) -> (..., 4, 4)."""
    T = torch.zeros(R.shape[:-2] + (4, 4), dtype=R.dtype, device=R.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1
    return T


def pose_inverse(T: torch.Tensor) -> torch.Tensor:
    R_t = T[..., :3, :3].transpose(-1, -2)
    return make_pose(R_t, -(R_t @ T[..., :3, 3:]).squeeze(-1))


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply (..., 4, 4) poses to (..., N, 3) points."""
    return points @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]


def _so3_left_jacobian(phi: torch.Tensor) -> torch.Tensor:
    theta2 = (phi * phi).sum(-1, keepdim=True)[..., None]
    theta = theta2.clamp_min(_EPS**2).sqrt()
    small = theta2 < 1e-8
    a = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2.clamp_min(_EPS**2))
    b = torch.where(small, 1.0 / 6 - theta2 / 120, (theta - torch.sin(theta)) / (theta2 * theta).clamp_min(_EPS**3))
    K = skew(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device).expand(K.shape)
    return eye + a * K + b * (K @ K)


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """(..., 6) tangent (rho, phi) -> (..., 4, 4)."""
    rho, phi = xi[..., :3], xi[..., 3:]
    t = (_so3_left_jacobian(phi) @ rho[..., None]).squeeze(-1)
    return make_pose(axis_angle_to_matrix(phi), t)


def se3_log(T: torch.Tensor) -> torch.Tensor:
    """(..., 4, 4) -> (..., 6) tangent (rho, phi); inverse of se3_exp for angles below pi."""
    phi = matrix_to_axis_angle(T[..., :3, :3])
    rho = torch.linalg.solve(_so3_left_jacobian(phi), T[..., :3, 3:]).squeeze(-1)
    return torch.cat([rho, phi], dim=-1)


def kabsch(source: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Rigid pose T (..., 4, 4) minimising sum_i w_i |T source_i - target_i|^2 (SVD, det-corrected).

    source, target: (..., N, 3) corresponding points; weights: (..., N) >= 0 or None (uniform).
    """
    if weights is None:
        weights = torch.ones(source.shape[:-1], dtype=source.dtype, device=source.device)
    w = (weights / weights.sum(-1, keepdim=True).clamp_min(_EPS))[..., None]
    mu_s, mu_t = (w * source).sum(-2), (w * target).sum(-2)
    H = ((source - mu_s[..., None, :]) * w).transpose(-1, -2) @ (target - mu_t[..., None, :])
    R = orthonormalise(H.transpose(-1, -2))  # the rotation nearest to H^T maximises tr(R H)
    return make_pose(R, mu_t - (R @ mu_s[..., None]).squeeze(-1))


# ---------------------------------------------------------------- Chamfer
def nearest_neighbours(query: torch.Tensor, reference: torch.Tensor, chunk: int = 1024) -> torch.Tensor:
    """Index of the nearest reference point of every query point (exact, no autograd).

    query (..., N, 3), reference (..., M, 3) with matching batch dims -> (..., N) int64. Large unbatched
    CPU clouds go through a k-d tree; otherwise brute force in chunks (memory O(batch x chunk x M)).
    """
    if query.ndim == 2 and query.device.type == "cpu" and query.shape[0] * reference.shape[0] > 4_000_000:
        from scipy.spatial import cKDTree

        _, index = cKDTree(reference.detach().numpy()).query(query.detach().numpy(), workers=-1)
        return torch.from_numpy(index).to(torch.int64)
    with torch.no_grad():
        ref_sq = (reference * reference).sum(-1)[..., None, :]
        parts = []
        for start in range(0, query.shape[-2], chunk):
            q = query[..., start : start + chunk, :]
            # |q|^2 is constant per row, so argmin(|r|^2 - 2 q.r) is the nearest point.
            parts.append((ref_sq - 2 * q @ reference.transpose(-1, -2)).argmin(dim=-1))
        return torch.cat(parts, dim=-1)


def nearest_sq_dist(query: torch.Tensor, reference: torch.Tensor, chunk: int = 1024) -> torch.Tensor:
    """Squared distance from every query point to its nearest reference point: (..., N) [m^2].

    Differentiable: the gradient flows through the matched pairs only (as through a min), so the backward
    pass costs O(N), not O(N x M).
    """
    idx = nearest_neighbours(query, reference, chunk)
    matched = torch.gather(reference, -2, idx[..., None].expand(idx.shape + (3,)))
    return ((query - matched) ** 2).sum(-1)


def chamfer(
    a: torch.Tensor, b: torch.Tensor, two_way: bool = True, squared: bool = True, chunk: int = 1024
) -> torch.Tensor:
    """Chamfer distance between clouds a (..., N, 3) and b (..., M, 3) -> (...).

    one-way (two_way=False): mean over points of a of the distance to the nearest point of b.
    two-way: the one-way term a->b plus the one-way term b->a (the sum, as pytorch3d's chamfer_distance).
    squared=True averages squared distances [m^2]; squared=False averages Euclidean distances [m].
    """

    def one_way(x, y):
        d2 = nearest_sq_dist(x, y, chunk)
        return (d2 if squared else (d2 + 1e-12).sqrt()).mean(-1)

    return one_way(a, b) + one_way(b, a) if two_way else one_way(a, b)


def task_chamfer(dough: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """The evaluation distance between a dough cloud and the goal: two-way, squared, mean per direction [m^2]."""
    return chamfer(dough, goal, two_way=True, squared=True)


def normalized_chamfer_decrease(initial_dough, final_dough, goal) -> torch.Tensor:
    """The paper's metric s = (s_0 - s_H) / s_0 with s = task_chamfer(dough, goal); 1 = goal reached."""
    s0 = task_chamfer(initial_dough, goal)
    return (s0 - task_chamfer(final_dough, goal)) / s0.clamp_min(1e-12)
