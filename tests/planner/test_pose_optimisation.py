import numpy as np
import pytest
import torch

from toolgen_common import geometry as geo
from toolgen_common.points import CloudLayoutError, EmptyCloudError, NonFiniteCloudError
from toolgen_planner.alignment_problems import make_problem
from toolgen_planner.config import PoseOptConfig
from toolgen_planner.pose_optimisation import (
    ToolCloud,
    TrajectoryShapeError,
    align_tool,
    compose_deltas,
    deltas_from_poses,
)


def pose_error(A, B):
    """(position error [mm], rotation error [deg]) between 4x4 poses."""
    cos = np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2, -1, 1)
    return np.linalg.norm(A[:3, 3] - B[:3, 3]) * 1000, np.degrees(np.arccos(cos))


def seen_by_three_cameras(cloud: np.ndarray) -> np.ndarray:
    """What the paper's rig sees: the union of three cameras 0.5 m away, 120 degrees apart in azimuth and
    45 degrees up (Open3D hidden point removal per camera); surfaces facing the table stay hidden."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.astype(np.float64)))
    seen = set()
    for azimuth in np.radians([0, 120, 240]):
        direction = np.array([np.cos(azimuth), np.sin(azimuth), 1.0]) / np.sqrt(2)
        _, visible = pcd.hidden_point_removal(cloud.mean(0) + 0.5 * direction, radius=50.0)
        seen.update(visible)
    return cloud[sorted(seen)]


def test_tool_cloud_distances_and_gradients_equal_brute_force():
    g = torch.Generator().manual_seed(3)
    tool = ToolCloud(torch.randn(700, 3, generator=g) * torch.tensor([0.15, 0.02, 0.01]))
    source = torch.randn(5, 300, 3, generator=g) * 0.1
    R = geo.quat_to_matrix(torch.randn(5, 4, generator=g))
    t = (torch.randn(5, 3, generator=g) * 0.05).requires_grad_(True)
    cost = tool.one_way_cd(source, R, t)
    moved = tool.points @ R.transpose(1, 2) + t[:, None]  # the tool at each pose, world frame
    truth = torch.cdist(source, moved).min(-1).values.mean(-1)
    torch.testing.assert_close(cost, truth, rtol=1e-5, atol=1e-7)
    (grad,) = torch.autograd.grad(cost.sum(), t)
    (grad_truth,) = torch.autograd.grad(truth.sum(), t)
    torch.testing.assert_close(grad, grad_truth, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("shape,seed", [("spatula", 0), ("spatula", 5), ("knife", 1), ("knife", 6)])
def test_reset_recovers_a_known_pose_with_noise_and_partial_clouds(shape, seed):
    p = make_problem(seed, shape=shape, n_tool=2000, noise_m=0.001)
    seen = seen_by_three_cameras(p.generated[0])
    assert len(seen) < 0.9 * len(p.generated[0])  # really partial
    generated = p.generated.copy()
    generated[0] = seen[np.random.default_rng(seed).choice(len(seen), generated.shape[1])]  # resampled to M
    result = align_tool(p.tool, p.observation, generated, lambda_collision=0.0, seed=seed)
    mm, deg = pose_error(result.reset_pose, p.true_poses[0])
    assert mm < 2.0 and deg < 2.0, (mm, deg)


@pytest.mark.parametrize("shape", ["spatula", "knife"])
def test_the_plan_does_not_depend_on_the_frame_the_tool_cloud_is_given_in(shape):
    """The same tool cloud in a frame turned and moved far off (parked elsewhere): the same placements."""
    p = make_problem(2, shape=shape, n_tool=1500, noise_m=0.001)
    F = np.eye(4)
    F[:3, :3] = geo.euler_to_matrix(torch.tensor([2.0, -1.1, 0.4], dtype=torch.float64)).numpy()
    F[:3, 3] = [0.8, -0.5, 1.2]
    moved = p.tool @ F[:3, :3].T + F[:3, 3]
    a = align_tool(p.tool, p.observation, p.generated, seed=4)
    b = align_tool(moved, p.observation, p.generated, seed=4)
    placed_a = np.einsum("tij,nj->tni", a.tool_poses[:, :3, :3], p.tool) + a.tool_poses[:, None, :3, 3]
    placed_b = np.einsum("tij,nj->tni", b.tool_poses[:, :3, :3], moved) + b.tool_poses[:, None, :3, 3]
    assert np.linalg.norm(placed_a - placed_b, axis=-1).max() < 1e-3  # 1 mm, every point of every step
    np.testing.assert_allclose(a.delta_poses, b.delta_poses, atol=1e-3)
    Rs, ps = compose_deltas(
        torch.tensor(b.reset_pose[:3, :3]), torch.tensor(b.reset_pose[:3, 3]), torch.tensor(b.deltas)
    )
    np.testing.assert_allclose(ps.numpy(), b.tool_poses[1:, :3, 3], atol=1e-6)  # deltas of the given frame


def test_symmetric_rolling_pin_is_aligned_by_chamfer():
    p = make_problem(3, shape="rolling_pin", n_tool=1500)
    result = align_tool(p.tool, p.observation, p.generated, lambda_collision=0.0)

    def two_way_at(pose):
        placed = torch.tensor(p.tool @ pose[:3, :3].T + pose[:3, 3], dtype=torch.float32)
        return float(geo.chamfer(placed, torch.tensor(p.generated[0]), squared=False))

    # The spin about the axis is unobservable, so compare the fit with the fit at the true pose (the floor
    # set by sampling and noise), not the poses.
    assert two_way_at(result.reset_pose) < 1.05 * two_way_at(p.true_poses[0])


def test_collision_term_moves_the_reset_pose_away_from_the_dough():
    p = make_problem(2, shape="spatula")
    # Put the generated tool into the dough so that the two terms disagree.
    generated = p.generated - np.array([0, 0, 0.06], np.float32)
    dough = torch.tensor(p.observation)

    def dough_to_tool(result):
        placed = torch.tensor(p.tool) @ torch.tensor(result.reset_pose[:3, :3]).float().T
        placed = placed + torch.tensor(result.reset_pose[:3, 3]).float()
        return float(geo.chamfer(dough, placed, two_way=False, squared=False))

    plain = align_tool(p.tool, p.observation, generated, lambda_collision=0.0)
    careful = align_tool(p.tool, p.observation, generated, lambda_collision=0.5)
    assert dough_to_tool(careful) > dough_to_tool(plain) + 0.002


def test_deltas_reproduce_a_known_rigid_trajectory():
    p = make_problem(4, shape="knife", n_tool=2000)
    result = align_tool(p.tool, p.observation, p.generated, lambda_collision=0.0, lambda_regularisation=0.001)
    errors = np.array([pose_error(a, b) for a, b in zip(result.tool_poses, p.true_poses, strict=True)])
    assert errors[:, 0].max() < 2.0 and errors[:, 1].max() < 2.0, errors.max(0)


def test_result_is_consistent_and_deterministic():
    p = make_problem(7, horizon=10)
    config = PoseOptConfig(horizon=10, seed=11)
    a, b = (
        align_tool(p.tool, p.observation, p.generated, config),
        align_tool(p.tool, p.observation, p.generated, config),
    )
    np.testing.assert_array_equal(a.tool_poses, b.tool_poses)
    assert a.tool_poses.shape == (11, 4, 4) and a.delta_poses.shape == (10, 4, 4) and a.deltas.shape == (10, 6)
    np.testing.assert_allclose(a.tool_poses[1:], a.delta_poses @ a.tool_poses[:-1], atol=1e-6)
    R = a.tool_poses[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
    # The deltas are the documented parameterisation of the same poses.
    R0, p0 = torch.tensor(a.reset_pose[:3, :3]), torch.tensor(a.reset_pose[:3, 3])
    Rs, ps = compose_deltas(R0, p0, torch.tensor(a.deltas))
    np.testing.assert_allclose(Rs, a.tool_poses[1:, :3, :3], atol=1e-6)
    np.testing.assert_allclose(deltas_from_poses(R0, p0, Rs, ps), a.deltas, atol=1e-6)


def test_alignment_runs_on_its_own_thread_count_and_restores_torchs(monkeypatch):
    import toolgen_planner.pose_optimisation as po

    seen = []
    original = po._optimise_deltas
    monkeypatch.setattr(po, "_optimise_deltas", lambda *a: seen.append(torch.get_num_threads()) or original(*a))
    p = make_problem(3, horizon=5, n_tool=300)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        align_tool(p.tool, p.observation, p.generated, PoseOptConfig(horizon=5, threads=1))
        assert seen == [1] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    with pytest.raises(ValueError, match="threads"):
        PoseOptConfig(threads=0)


def test_paper_optimiser_runs_and_fast_is_not_worse_on_a_small_problem():
    p = make_problem(8, horizon=5, n_tool=300)
    config = PoseOptConfig(horizon=5, paper_reset_iters=150, paper_delta_iters=60)
    paper = align_tool(p.tool, p.observation, p.generated, config, method="paper")
    fast = align_tool(p.tool, p.observation, p.generated, config, method="fast")
    assert np.isfinite([paper.reset_cost, paper.delta_cost]).all()
    assert fast.reset_cost + fast.delta_cost <= 1.02 * (paper.reset_cost + paper.delta_cost)


def test_bad_inputs_raise_specific_errors():
    p = make_problem(0, horizon=3, n_tool=200)
    with pytest.raises(EmptyCloudError, match="tool"):
        align_tool(np.zeros((0, 3)), p.observation, p.generated, horizon=3)
    bad = p.generated.copy()
    bad[2, 5, 1] = np.nan
    with pytest.raises(NonFiniteCloudError, match=r"generated\[2\]"):
        align_tool(p.tool, p.observation, bad, horizon=3)
    with pytest.raises(TrajectoryShapeError, match="expected H\\+1 = 51 clouds"):
        align_tool(p.tool, p.observation, p.generated)  # default horizon 50
    with pytest.raises(TrajectoryShapeError, match=r"\(H\+1, M, 3\)"):
        align_tool(p.tool, p.observation, p.generated[..., :2], horizon=3)
    with pytest.raises(CloudLayoutError, match="observation"):
        align_tool(p.tool, p.observation[:, :2], p.generated, horizon=3)
    with pytest.raises(ValueError, match="method"):
        PoseOptConfig(method="newton")
    with pytest.raises(ValueError, match="lambda"):
        PoseOptConfig(lambda_collision=-1)
