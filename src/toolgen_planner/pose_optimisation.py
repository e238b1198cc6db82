"""Sequential pose optimisation (ToolGen, Sec. IV-B, Alg. 1): align the real tool to a generated
tool point-cloud trajectory.

Inputs (numpy or torch, metres):
  tool        (N, 3)        P^tool, the real tool in its own frame
  observation (K, 3)        P^o, the dough, in the dough frame
  generated   (H+1, M, 3)   P^gen_0..H, the generated tool clouds, dough frame
Outputs (AlignmentResult): X_0 = T_0 (the reset pose) and X_1..X_H, poses of the tool frame in the dough
frame, plus the delta poses T_1..T_H (world-frame 4x4 with X_t = T_t X_{t-1}) and the costs.

Objectives (one definition, used by both optimisers and for reporting):
  J_reset(T)   = CD(P^gen_0 -> T P^tool) - lambda_c * CD(P^o -> T P^tool)
  J_delta(d)   = sum_t CD(P^gen_t -> X_t P^tool) + lambda_r * sum_t |d_t|
  CD(a -> b) is one-way, non-squared: the mean over a of the distance to the nearest point of b [m]
  (as in the public release). A delta d_t = (dp, e) in R^6 moves the tool origin by dp and rotates the
  tool about its origin by the extrinsic-xyz Euler angles e (world axes): R_t = E(e) R_{t-1},
  p_t = p_{t-1} + dp; |d_t| is the Euclidean norm of the 6-vector.
Both optimisers run on the tool expressed in its principal frame (`ToolFrame`: origin at its centroid), so the
result does not depend on the frame the tool cloud comes in and |d_t| is that of the centroid frame; the returned
poses and deltas are of the given tool frame.

Two optimisers:
- "paper": Adam on quaternion + translation from N random starts, quaternion projected back to unit
  norm after every step (lr 1e-2, 1000 iterations); then Adam on all Euler deltas from identity
  (lr 1e-3, 200 iterations). Full-resolution clouds throughout.
- "fast" (default): reset by batched IRLS-ICP on subsampled clouds from many starts (random plus 4
  principal-axis starts; closed-form Kabsch updates), pruning to the best few, a short full-objective
  Adam refinement and a full-resolution polish of the best; deltas warm-started from the rigid motion of
  the generated trajectory itself, then IRLS Gauss-Newton on the absolute poses.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import numpy as np
import open3d as o3d
import torch

from toolgen_common import geometry as geo
from toolgen_common.points import check_points
from toolgen_planner.config import PoseOptConfig

DTYPE = torch.float32  # all optimisation tensors; independent of torch's global default dtype


class TrajectoryShapeError(ValueError):
    """The generated trajectory is not an (H+1, M, 3) array with the configured horizon."""


class OptimisationFailedError(RuntimeError):
    """The optimisation produced non-finite poses or costs."""


@dataclass
class AlignmentResult:
    """reset_pose (4, 4); delta_poses (H, 4, 4) world-frame, X_t = T_t X_{t-1}; tool_poses (H+1, 4, 4)
    X_0..X_H; deltas (H, 6) as (dp [m], Euler xyz [rad]); costs at full resolution; timings [s]."""

    method: str
    reset_pose: np.ndarray
    delta_poses: np.ndarray
    tool_poses: np.ndarray
    deltas: np.ndarray
    reset_cost: float
    delta_cost: float
    timings: dict[str, float] = field(default_factory=dict)


# ------------------------------------------------------------------ objectives
class ToolCloud:
    """The real tool's points (tool frame) with a k-d tree over them.

    Distances are rigid-invariant, so CD(points -> T tool) = CD(T^-1 points -> tool): queries are moved
    into the tool frame and the tree is built once. The nearest-neighbour search runs without autograd;
    gradients flow through the matched pairs, as through the min of a brute-force Chamfer. The search is
    Open3D's exact k-d tree (float64, threaded): the same neighbours as scipy's cKDTree, and it took
    `toolgen bench plan`'s total_s from 0.99 to 0.87 s here (scipy with 2 workers was slower than with 1).
    """

    def __init__(self, points: torch.Tensor):
        self.points = points
        self._search = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(points.numpy().astype(np.float64)))
        self._search.knn_index()

    def match(self, local: torch.Tensor) -> torch.Tensor:
        """Nearest tool point (tool frame) of every point of `local` (..., S, 3), given in the tool frame."""
        query = o3d.core.Tensor(local.detach().reshape(-1, 3).numpy().astype(np.float64))
        idx = self._search.knn_search(query, 1)[0].numpy()[:, 0]
        return self.points[torch.from_numpy(idx)].reshape(local.shape)

    def one_way_cd(self, source: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """CD(source -> (R, t) tool): source (B, S, 3) [m] world, R (B, 3, 3), t (B, 3) -> (B,) [m]."""
        local = (source - t[:, None, :]) @ R  # R^T (p - t), row-vector form
        return ((local - self.match(local)).pow(2).sum(-1) + 1e-12).sqrt().mean(-1)


class ToolFrame:
    """The tool cloud's centroid and principal axes (geo.principal_frame). The optimisers work on the tool
    expressed in this frame and map the result back, so a plan does not depend on the frame the tool cloud
    is given in (where it was parked), and every rotation acts about the tool's centroid."""

    def __init__(self, points: torch.Tensor):
        self.origin = points.mean(0)
        self.axes = geo.principal_frame((points - self.origin)[None])[0]  # columns, in the given frame

    def local(self, points: torch.Tensor) -> torch.Tensor:
        """Points (N, 3) of the given frame -> this frame."""
        return (points - self.origin) @ self.axes

    def to_local_pose(self, R: torch.Tensor, p: torch.Tensor):
        """A pose (R (..., 3, 3), p (..., 3)) of the given frame -> the same placement of this frame."""
        return R @ self.axes, p + R @ self.origin

    def to_given_pose(self, R: torch.Tensor, p: torch.Tensor):
        """Inverse of to_local_pose."""
        R_given = R @ self.axes.T
        return R_given, p - R_given @ self.origin


def reset_cost(R, t, tool: ToolCloud, generated0, dough, lambda_collision):
    """J_reset for a batch of poses: R (B, 3, 3), t (B, 3) -> (B,)."""
    B = R.shape[0]
    cost = tool.one_way_cd(generated0.expand(B, -1, -1), R, t)
    if lambda_collision > 0:
        cost = cost - lambda_collision * tool.one_way_cd(dough.expand(B, -1, -1), R, t)
    return cost


def compose_deltas(R0, p0, deltas):
    """Tool poses from the reset pose and deltas (H, 6) -> R (H, 3, 3), p (H, 3) for X_1..X_H."""
    step_R = geo.euler_to_matrix(deltas[:, 3:])
    p = p0 + torch.cumsum(deltas[:, :3], dim=0)
    Rs, R = [], R0
    for t in range(deltas.shape[0]):
        R = step_R[t] @ R
        Rs.append(R)
    return torch.stack(Rs), p


def delta_cost(R0, p0, deltas, tool: ToolCloud, generated, lambda_regularisation):
    """J_delta for deltas (H, 6) against generated[1:] (H, M, 3) -> scalar."""
    R, p = compose_deltas(R0, p0, deltas)
    return tool.one_way_cd(generated, R, p).sum() + lambda_regularisation * deltas.norm(dim=-1).sum()


# ------------------------------------------------------------------ inputs
def _as_tensor(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float32))


def validate_inputs(tool, observation, generated, horizon: int):
    """Check shapes and values; return float32 tensors. Raises CloudError subclasses or TrajectoryShapeError."""
    tool = check_points(np.asarray(tool), "tool")
    observation = check_points(np.asarray(observation), "observation")
    generated = np.asarray(generated)
    if generated.ndim != 3 or generated.shape[-1] != 3:
        raise TrajectoryShapeError(f"generated: expected shape (H+1, M, 3), got {generated.shape}")
    if generated.shape[0] != horizon + 1:
        raise TrajectoryShapeError(
            f"generated: expected H+1 = {horizon + 1} clouds (horizon {horizon}), got {generated.shape[0]}"
        )
    for t in range(generated.shape[0]):
        check_points(generated[t], f"generated[{t}]")
    return _as_tensor(tool), _as_tensor(observation), _as_tensor(generated)


def _rotation_hint(R) -> torch.Tensor:
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.isfinite(R).all() or not np.allclose(R.T @ R, np.eye(3), atol=1e-3):
        raise ValueError(f"rotation_hint must be a (3, 3) rotation matrix, got {R.tolist()}")
    return torch.as_tensor(R, dtype=DTYPE)


def _subsample(points: torch.Tensor, n: int, gen: torch.Generator) -> torch.Tensor:
    if points.shape[-2] <= n:
        return points
    idx = torch.randperm(points.shape[-2], generator=gen)[:n]
    return points[..., idx, :]


def _tool_in_own_frame(tool: torch.Tensor, config, gen) -> tuple[ToolFrame, ToolCloud]:
    points = _subsample(tool, config.max_tool_points, gen)
    frame = ToolFrame(points)
    return frame, ToolCloud(frame.local(points))


def _random_starts(n, tool, generated0, config, gen):
    """n random rotations (uniform on SO(3)) with the tool centroid placed near the generated centroid."""
    q = torch.randn(n, 4, generator=gen, dtype=DTYPE)
    q = q / q.norm(dim=-1, keepdim=True)
    R = geo.quat_to_matrix(q)
    jitter = (torch.rand(n, 3, generator=gen, dtype=DTYPE) * 2 - 1) * config.init_translation_range_m
    t = generated0.mean(0) - (R @ tool.points.mean(0)) + jitter
    return q, t


def _principal_axis_starts(tool: ToolCloud, generated0):
    """4 starts that map the tool's principal axes onto the generated cloud's (the 4 proper sign
    choices), centroid on centroid: elongated tools start near the right basin even from partial clouds."""

    def axes(points):
        centred = points - points.mean(0)
        _, vecs = torch.linalg.eigh(centred.T @ centred)
        return vecs * torch.where(torch.det(vecs) < 0, -1.0, 1.0)  # columns, right-handed

    A_tool, A_gen = axes(tool.points), axes(generated0)
    flips = torch.tensor([[1, 1, 1], [-1, -1, 1], [-1, 1, -1], [1, -1, -1]], dtype=A_gen.dtype)
    R = (A_gen[None] * flips[:, None, :]) @ A_tool.T[None]
    t = generated0.mean(0) - R @ tool.points.mean(0)
    return geo.matrix_to_quat(R), t


class _Adam:
    """torch.optim.Adam's update as it runs on CPU tensors (its single-tensor path, op for op, so the same bits),
    without torch.optim: creating an optimiser there imports torch._dynamo and sympy (~1 s), the largest part
    of a process's first alignment."""

    def __init__(self, params: list[torch.Tensor], lr: float, betas=(0.9, 0.999), eps: float = 1e-8):
        self.params, self.lr, (self.beta1, self.beta2), self.eps = params, lr, betas, eps
        self.exp_avg = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in params]
        self.exp_avg_sq = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in params]
        self.steps = 0

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        self.steps += 1
        bias_correction1, bias_correction2 = 1 - self.beta1**self.steps, 1 - self.beta2**self.steps
        for p, m, v in zip(self.params, self.exp_avg, self.exp_avg_sq, strict=True):
            if p.grad is None:
                continue
            m.lerp_(p.grad, 1 - self.beta1)
            v.mul_(self.beta2).addcmul_(p.grad, p.grad, value=1 - self.beta2)
            denom = (v.sqrt() / bias_correction2**0.5).add_(self.eps)
            p.addcdiv_(m, denom, value=-(self.lr / bias_correction1))


# ------------------------------------------------------------------ reset stage
def _adam_reset(q, t, tool, generated0, dough, config, iters, lr, hint=None):
    """Projected Adam on (quaternion, translation) for a batch of starts; returns final q, t, cost (J_reset).
    With `hint` (3, 3), hint_weight_m * (1 - cos angle to it) joins the objective (`_slide_towards_hint`)."""
    q, t = q.clone().requires_grad_(True), t.clone().requires_grad_(True)
    opt = _Adam([q, t], lr=lr)
    for _ in range(iters):
        opt.zero_grad()
        R = geo.quat_to_matrix(q)
        cost = reset_cost(R, t, tool, generated0, dough, config.lambda_collision)
        if hint is not None:
            cost = cost + config.hint_weight_m * (1 - _rotation_cos(R, hint))
        cost.sum().backward()
        opt.step()
        with torch.no_grad():
            q /= q.norm(dim=-1, keepdim=True)  # projection onto unit quaternions
    with torch.no_grad():
        cost = reset_cost(geo.quat_to_matrix(q), t, tool, generated0, dough, config.lambda_collision)
    return q.detach(), t.detach(), cost


def _icp_reset(R, t, tool: ToolCloud, generated0, iters, prune_after=0, prune_keep=0, hint=None):
    """IRLS-ICP for CD(generated0 -> T tool), all starts at once: each generated point pulls its nearest
    tool point; the weights 1/|r| turn each closed-form weighted Kabsch fit into a step on the
    non-squared (mean distance) objective. With prune_after > 0, only the prune_keep starts that fit best
    after that many iterations go on, and with a `hint` also the prune_keep best within 90 degrees of it (of which
    `_optimise_reset` refines the best)."""
    for i in range(iters):
        target = generated0.expand(R.shape[0], -1, -1)
        local = (target - t[:, None, :]) @ R
        source = tool.match(local)
        distances = (local - source).norm(dim=-1)
        T = geo.kabsch(source, target, 1.0 / distances.clamp_min(1e-4))
        R, t = T[:, :3, :3], T[:, :3, 3]
        if i + 1 == prune_after:  # ranked by the fit before this update
            keep = _best_and_near_hint(distances.mean(-1).argsort(), R, hint, prune_keep, prune_keep)
            R, t = R[keep], t[keep]
    return R, t


def _best_and_near_hint(order, R, hint, best: int, near: int) -> torch.Tensor:
    """Indices of the first `best` starts of `order` (best first) and, with a hint (3, 3), of the first `near` of
    those whose rotation R (K, 3, 3) lies within 90 degrees of it."""
    keep = order[:best]
    if hint is None:
        return keep
    close = order[_rotation_angles(R[order], hint) < torch.pi / 2][:near]
    return torch.cat([keep, close[~torch.isin(close, keep)]])


def _rotation_cos(R: torch.Tensor, hint: torch.Tensor) -> torch.Tensor:
    """(K,) cosines of the angles between rotations R (K, 3, 3) and `hint` (3, 3)."""
    return ((hint.T[None] @ R).diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2


def _rotation_angles(R: torch.Tensor, hint: torch.Tensor) -> torch.Tensor:
    """(K,) angles [rad] between rotations R (K, 3, 3) and `hint` (3, 3)."""
    return torch.arccos(_rotation_cos(R, hint).clamp(-1.0, 1.0))


def _pick_reset(R: torch.Tensor, cost: torch.Tensor, hint, tie_m: float) -> int:
    """The lowest cost; with a hint, the closest rotation among those within `tie_m` of it."""
    if hint is None:
        return int(cost.argmin())
    tied = torch.nonzero(cost <= cost.min() + tie_m).flatten()
    return int(tied[_rotation_angles(R[tied], hint).argmin()])


def _hint_start(tool: ToolCloud, generated0, hint):
    """The hint's rotation, centroid on centroid."""
    return geo.matrix_to_quat(hint[None]), (generated0.mean(0) - hint @ tool.points.mean(0))[None]


def _slide_towards_hint(q, t, cost, tool, generated0, dough, config, hint):
    """A symmetric tool fits equally well along a valley of poses (a rolling pin turned about its axis): slide
    the best pose along it towards the hint's rotation, polish it without the pull; kept if J_reset rises by
    at most reset_tie_m."""
    q_s, t_s, _ = _adam_reset(q, t, tool, generated0, dough, config, config.hint_slide_iters,
                              config.hint_slide_lr, hint)  # fmt: skip
    q_s, t_s, cost_s = _adam_reset(q_s, t_s, tool, generated0, dough, config, config.fast_final_iters,
                                   config.fast_final_lr)  # fmt: skip
    return (q_s, t_s) if float(cost_s[0]) <= float(cost[0]) + config.reset_tie_m else (q, t)


def _optimise_reset(tool, dough, generated0, config, gen, hint=None):
    """T_0 (R, p) minimising J_reset; `hint` (3, 3): the held tool's rotation, which breaks ties (`_pick_reset`)."""
    if config.method == "paper":
        q, t = _random_starts(config.num_reset_inits, tool, generated0, config, gen)
        if hint is not None:
            q, t = (torch.cat(pair) for pair in zip(_hint_start(tool, generated0, hint), (q, t), strict=True))
        q, t, cost = _adam_reset(q, t, tool, generated0, dough, config, config.paper_reset_iters, config.paper_reset_lr)
        best = _pick_reset(geo.quat_to_matrix(q), cost.detach(), hint, config.reset_tie_m)
        q, t = q[best : best + 1], t[best : best + 1]
        if hint is not None:
            q, t = _slide_towards_hint(q, t, cost[best : best + 1], tool, generated0, dough, config, hint)
        return geo.quat_to_matrix(q[0]), t[0]

    n = max(config.num_reset_inits, config.fast_min_inits)
    q, t = _random_starts(n, tool, generated0, config, gen)
    q_pca, t_pca = _principal_axis_starts(tool, generated0)
    q, t = torch.cat([q_pca, q]), torch.cat([t_pca, t])
    if hint is not None:
        q, t = (torch.cat(pair) for pair in zip(_hint_start(tool, generated0, hint), (q, t), strict=True))
    gen_s, dough_s = _subsample(generated0, config.fast_points, gen), _subsample(dough, config.fast_points, gen)
    R, t = _icp_reset(geo.quat_to_matrix(q), t, tool, gen_s, config.fast_icp_iters, config.fast_icp_prune_after,
                      config.fast_icp_prune_keep, hint)  # fmt: skip
    order = reset_cost(R, t, tool, gen_s, dough_s, config.lambda_collision).argsort()
    # With a hint, also refine the best start within 90 degrees of it: a symmetric twin's rival.
    keep = _best_and_near_hint(order, R, hint, config.fast_keep, 1)
    # The collision term moves the pose only slightly off the alignment optimum: a short full-objective
    # refinement of the best starts, on clouds of `fast_refine_points`.
    gen_r, dough_r = (_subsample(x, config.fast_refine_points, gen) for x in (generated0, dough))
    q, t, _ = _adam_reset(
        geo.matrix_to_quat(R[keep]),
        t[keep],
        tool,
        gen_r,
        dough_r,
        config,
        config.fast_refine_iters,
        config.fast_refine_lr,
    )
    cost = reset_cost(geo.quat_to_matrix(q), t, tool, generated0, dough, config.lambda_collision)
    best = torch.tensor([_pick_reset(geo.quat_to_matrix(q).detach(), cost.detach(), hint, config.reset_tie_m)])
    q, t, cost = _adam_reset(
        q[best], t[best], tool, generated0, dough, config, config.fast_final_iters, config.fast_final_lr
    )
    if hint is not None:
        q, t = _slide_towards_hint(q, t, cost, tool, generated0, dough, config, hint)
    return geo.quat_to_matrix(q[0]), t[0]


# ------------------------------------------------------------------ delta stage
def _warm_start_deltas(R0, p0, generated):
    """Deltas that make the tool follow the rigid motion between consecutive generated clouds.

    The clouds of a generated trajectory are one cloud moved step by step, so point i corresponds across
    steps; the per-step Kabsch fit G_t maps cloud t-1 onto cloud t, and the tool pose follows:
    X_t = G_t X_{t-1}.
    """
    G = geo.kabsch(generated[:-1], generated[1:])
    deltas, R, p = [], R0, p0
    for t in range(G.shape[0]):
        R_next = G[t, :3, :3] @ R
        p_next = G[t, :3, :3] @ p + G[t, :3, 3]
        deltas.append(torch.cat([p_next - p, geo.matrix_to_euler(G[t, :3, :3])]))
        R, p = R_next, p_next
    return torch.stack(deltas)


def _adam_deltas(R0, p0, deltas, tool, generated, config, iters, lr):
    deltas = deltas.clone().requires_grad_(True)
    opt = _Adam([deltas], lr=lr)
    best_cost, best = float("inf"), deltas.detach().clone()
    for _ in range(iters):
        opt.zero_grad()
        cost = delta_cost(R0, p0, deltas, tool, generated, config.lambda_regularisation)
        if cost.item() < best_cost:
            best_cost, best = cost.item(), deltas.detach().clone()
        cost.backward()
        opt.step()
    return best


def deltas_from_poses(R0, p0, R, p):
    """Inverse of compose_deltas: poses X_1..X_H (R (H, 3, 3), p (H, 3)) -> deltas (H, 6)."""
    R_prev = torch.cat([R0[None], R[:-1]])
    p_prev = torch.cat([p0[None], p[:-1]])
    return torch.cat([p - p_prev, geo.matrix_to_euler(R @ R_prev.transpose(-1, -2))], dim=-1)


def _gauss_newton_poses(R0, p0, deltas, tool: ToolCloud, generated, config):
    """Minimise J_delta over the absolute poses X_1..X_H by iteratively reweighted Gauss-Newton.

    Both terms of J_delta are sums of Euclidean norms; with the current nearest-neighbour matches and the
    weights 1/|r| (IRLS) they become weighted least squares in a left se(3) perturbation xi_t of every
    pose. The alignment term of step t touches xi_t only, the regulariser couples xi_t and xi_{t-1}, so
    the normal equations are block-tridiagonal (6H unknowns, solved densely). Levenberg damping keeps
    every accepted step a decrease of the exact objective.
    """
    H, lam, M = deltas.shape[0], config.lambda_regularisation, generated.shape[1]
    eye3, eye6 = torch.eye(3, dtype=DTYPE), torch.eye(6, dtype=DTYPE)

    def evaluate(R, p):
        """Exact J_delta at poses (R, p), with the matches it used."""
        a = tool.match((generated - p[:, None, :]) @ R) @ R.transpose(-1, -2)  # matched R x, world
        r = generated - a - p[:, None, :]
        d = deltas_from_poses(R0, p0, R, p)
        cost = float(r.norm(dim=-1).mean(-1).sum() + lam * d.norm(dim=-1).sum())
        return cost, a, r, d

    R, p = compose_deltas(R0, p0, deltas)
    cost, a, r, d = evaluate(R, p)
    damping = config.fast_gn_damping
    for _ in range(config.fast_gn_iters):
        # Alignment term: r = g - (R x + p), dr/dxi = [-I, [a]x]; IRLS weights 1/|r| (mean over M points).
        w = 1.0 / r.norm(dim=-1).clamp_min(1e-4) / M
        J = torch.cat([-eye3.expand(a.shape + (3,)), geo.skew(a)], dim=-1)  # (H, M, 3, 6)
        A = torch.einsum("hm,hmki,hmkj->hij", w, J, J)
        b = torch.einsum("hm,hmki,hmk->hi", w, J, r)
        # Regulariser: d_t ~ d_t + xi_t - C_t xi_{t-1}, C_t = diag(I, R_t R_{t-1}^T); IRLS weight lam / |d_t|.
        v = lam / d.norm(dim=-1).clamp_min(1e-5)
        C = torch.zeros(H, 6, 6, dtype=DTYPE)
        C[:, :3, :3], C[:, 3:, 3:] = eye3, R @ torch.cat([R0[None], R[:-1]]).transpose(-1, -2)
        system = torch.zeros(H, 6, H, 6, dtype=DTYPE)
        rhs = b + v[:, None] * d
        idx = torch.arange(H)
        system[idx, :, idx, :] = A + v[:, None, None] * eye6
        t = idx[1:]  # step t couples with t-1 for t >= 2 (X_0 is fixed)
        vt = v[t, None, None]
        system[t - 1, :, t - 1, :] += vt * eye6
        system[t, :, t - 1, :] -= vt * C[t]
        system[t - 1, :, t, :] -= vt * C[t].transpose(-1, -2)
        rhs[t - 1] -= v[t, None] * (C[t].transpose(-1, -2) @ d[t, :, None]).squeeze(-1)
        system = system.reshape(6 * H, 6 * H)
        while damping < 1e3:
            xi = torch.linalg.solve(system + damping * torch.eye(6 * H, dtype=DTYPE), -rhs.reshape(-1)).reshape(H, 6)
            R_new, p_new = geo.axis_angle_to_matrix(xi[:, 3:]) @ R, p + xi[:, :3]
            cost_new, a_new, r_new, d_new = evaluate(R_new, p_new)
            if cost_new < cost:
                break
            damping *= 10
        else:
            break  # no decrease at any damping: converged
        improvement = (cost - cost_new) / cost
        R, p, cost, a, r, d = R_new, p_new, cost_new, a_new, r_new, d_new
        damping = max(damping / 10, 1e-9)
        if improvement < config.fast_gn_tolerance:
            break
    return d


def _optimise_deltas(R0, p0, tool, generated, config, gen):
    if config.method == "paper":
        zeros = torch.zeros(generated.shape[0] - 1, 6, dtype=DTYPE)
        return _adam_deltas(R0, p0, zeros, tool, generated[1:], config, config.paper_delta_iters, config.paper_delta_lr)
    warm = _warm_start_deltas(R0, p0, generated)
    return _gauss_newton_poses(R0, p0, warm, tool, generated[1:], config)


# ------------------------------------------------------------------ entry points
@contextmanager
def _torch_threads(n: int):
    """torch's intra-op threads set to n for the block, restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@dataclass
class ResetAlignment:
    """pose (4, 4) T_0; cost J_reset; fit_cost CD(P^gen_0 -> T_0 P^tool) [m], the alignment term alone."""

    pose: np.ndarray
    cost: float
    fit_cost: float
    seconds: float


def align_reset(
    tool, observation, generated0, config: PoseOptConfig | None = None, rotation_hint=None, **overrides
) -> ResetAlignment:
    """The reset stage of Alg. 1 alone: T_0 of the real tool (N, 3) against one generated cloud (M, 3).
    `rotation_hint` (3, 3): the held tool's current rotation (dough frame), which breaks ties between equally
    good poses (see PoseOptConfig.reset_tie_m)."""
    config = replace(config or PoseOptConfig(), **overrides)
    tool, dough, generated = validate_inputs(tool, observation, np.asarray(generated0)[None], 0)
    gen = torch.Generator().manual_seed(config.seed)
    dough = _subsample(dough, config.max_dough_points, gen)
    frame, tool = _tool_in_own_frame(tool, config, gen)
    hint = None if rotation_hint is None else _rotation_hint(rotation_hint) @ frame.axes
    start = time.perf_counter()
    with torch.inference_mode(False), _torch_threads(config.threads):
        R0, p0 = _optimise_reset(tool, dough, generated[0], config, gen, hint)
        with torch.no_grad():
            cost = float(reset_cost(R0[None], p0[None], tool, generated[0], dough, config.lambda_collision)[0])
            fit = float(tool.one_way_cd(generated[0][None], R0[None], p0[None])[0])
        R0, p0 = frame.to_given_pose(R0, p0)
    if not (np.isfinite(cost) and torch.isfinite(R0).all() and torch.isfinite(p0).all()):
        raise OptimisationFailedError(f"non-finite reset pose or cost ({cost})")
    return ResetAlignment(geo.make_pose(R0, p0).double().numpy(), cost, fit, time.perf_counter() - start)


def align_tool(
    tool, observation, generated, config: PoseOptConfig | None = None, reset_pose=None, **overrides
) -> AlignmentResult:
    """Run Alg. 1: reset pose from random starts (or `reset_pose` (4, 4) as given), then the delta poses.
    See the module docstring."""
    config = replace(config or PoseOptConfig(), **overrides)
    tool, dough, generated = validate_inputs(tool, observation, generated, config.horizon)
    gen = torch.Generator().manual_seed(config.seed)
    dough = _subsample(dough, config.max_dough_points, gen)
    frame, tool = _tool_in_own_frame(tool, config, gen)
    timings = {}
    with torch.inference_mode(False), _torch_threads(config.threads):
        start = time.perf_counter()
        if reset_pose is None:
            R0, p0 = _optimise_reset(tool, dough, generated[0], config, gen)
        else:
            given = torch.as_tensor(np.asarray(reset_pose), dtype=DTYPE)
            R0, p0 = frame.to_local_pose(given[:3, :3], given[:3, 3])
        timings["reset_s"] = time.perf_counter() - start
        start = time.perf_counter()
        deltas = _optimise_deltas(R0, p0, tool, generated, config, gen)
        timings["deltas_s"] = time.perf_counter() - start
        with torch.no_grad():
            j_reset = float(reset_cost(R0[None], p0[None], tool, generated[0], dough, config.lambda_collision)[0])
            j_delta = float(delta_cost(R0, p0, deltas, tool, generated[1:], config.lambda_regularisation))
            R, p = frame.to_given_pose(*compose_deltas(R0, p0, deltas))
            R0, p0 = frame.to_given_pose(R0, p0)
            deltas = deltas_from_poses(R0, p0, R, p)
    timings["total_s"] = timings["reset_s"] + timings["deltas_s"]

    rotations = geo.orthonormalise(torch.cat([R0[None], R]).double())
    poses = geo.make_pose(rotations, torch.cat([p0[None], p]).double())
    delta_poses = poses[1:] @ geo.pose_inverse(poses[:-1])
    if not (np.isfinite(j_reset) and np.isfinite(j_delta) and torch.isfinite(poses).all()):
        raise OptimisationFailedError(f"non-finite result (J_reset {j_reset}, J_delta {j_delta})")
    return AlignmentResult(
        method=config.method,
        reset_pose=poses[0].numpy(),
        delta_poses=delta_poses.numpy(),
        tool_poses=poses.numpy(),
        deltas=deltas.detach().double().numpy(),
        reset_cost=j_reset,
        delta_cost=j_delta,
        timings=timings,
    )
