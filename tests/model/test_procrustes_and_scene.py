"""The per-step SVD recovers known rigid motions exactly; the model frame and the canonical tool behave."""

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from toolgen_model.procrustes import apply_motions, flows_to_motions
from toolgen_model.scene import canonical_tool, resample, scene_frame, to_model


def rigid(n: int, seed: int) -> torch.Tensor:
    R = Rotation.random(n, random_state=seed).as_matrix()
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, np.random.default_rng(seed).normal(0, 0.1, (n, 3))
    return torch.from_numpy(T)


def test_svd_recovers_known_rigid_flows():
    points = torch.rand(2, 300, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    truth = torch.stack([rigid(50, 1), rigid(50, 2)])  # (2, 50, 4, 4)
    flows = apply_motions(truth, points) - points[:, None]
    motions = flows_to_motions(points, flows)
    torch.testing.assert_close(motions, truth, atol=1e-9, rtol=0)


def test_weighted_svd_ignores_zero_weight_outliers():
    points = torch.rand(1, 100, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    truth = rigid(4, 4)[None]
    flows = apply_motions(truth, points) - points[:, None]
    flows[:, :, :10] += 0.5  # ten corrupted points
    weights = torch.ones(1, 100, dtype=torch.float64)
    weights[:, :10] = 0
    torch.testing.assert_close(flows_to_motions(points, flows, weights), truth, atol=1e-9, rtol=0)
    assert (flows_to_motions(points, flows) - truth).abs().max() > 1e-3


def test_scene_is_in_the_unit_ball_centred_at_the_dough():
    g = torch.Generator().manual_seed(5)
    dough, goal = torch.rand(2, 100, 3, generator=g) + 3.0, torch.rand(2, 80, 3, generator=g) * 2 + 3.0
    centre, radius = scene_frame(dough, goal)
    torch.testing.assert_close(to_model(dough, centre, radius).mean(1), torch.zeros(2, 3), atol=1e-5, rtol=0)
    scene = torch.cat([to_model(dough, centre, radius), to_model(goal, centre, radius)], 1)
    torch.testing.assert_close(scene.norm(dim=-1).amax(1), torch.ones(2))


def test_canonical_tool_ignores_the_tool_frame_and_keeps_the_size():
    rng = np.random.default_rng(6)
    tool = rng.normal(size=(500, 3)) * [0.1, 0.03, 0.01] + [0.02, 0, 0]
    tool[:, 0] += 0.05 * tool[:, 1] ** 2 * 100  # asymmetric, so the axis signs are defined
    T = rigid(1, 7)[0].numpy()
    moved = tool @ T[:3, :3].T + T[:3, 3]
    radius = torch.tensor([0.5])
    a = canonical_tool(torch.from_numpy(tool)[None].float(), radius)
    b = canonical_tool(torch.from_numpy(moved)[None].float(), radius)
    torch.testing.assert_close(a, b, atol=1e-4, rtol=0)
    twice = canonical_tool(torch.from_numpy(tool * 2)[None].float(), radius)
    torch.testing.assert_close(twice, 2 * a, atol=1e-4, rtol=0)


def test_resample_handles_small_and_huge_clouds():
    rng = np.random.default_rng(0)
    assert resample(np.zeros((3, 3)), 10, rng).shape == (10, 3)
    big = rng.normal(size=(200_000, 3))
    out = resample(big, 512, rng)
    assert out.shape == (512, 3) and len(np.unique(out, axis=0)) == 512


def test_an_off_reset_is_a_rigid_error_that_the_flows_take_back_to_the_demo_by_recovery_steps():
    from toolgen_common.geometry import axis_angle_to_matrix
    from toolgen_model.config import TrainConfig
    from toolgen_model.losses import off_reset

    g = torch.Generator().manual_seed(0)
    B, H, N = 3, 12, 64
    reset = torch.randn(B, N, 3, generator=g) * 0.2
    turns = axis_angle_to_matrix(torch.linspace(0, 0.6, H)[None, :, None] * torch.tensor([0.0, 0.3, 1.0]))
    demo = (reset[:, None] @ turns.transpose(-1, -2)) + torch.linspace(0, 0.5, H)[None, :, None, None]
    flows = demo - reset[:, None]
    radius = torch.full((B,), 0.1)
    train = TrainConfig(reset_error_m=0.005, reset_error_rad=0.05, recovery_steps=4)
    moved, moved_flows = off_reset(reset, flows, radius, train, g)
    offset = (moved.mean(1) - reset.mean(1)).norm(dim=-1) * radius
    assert (offset > 1e-4).all() and (offset < 0.05).all()  # metres: a few mm off
    # each step's cloud is a rigid motion of the reset cloud: pairwise distances are kept
    steps = moved[:, None] + moved_flows
    exact = "donot_use_mm_for_euclid_dist"
    kept = torch.cdist(reset, reset, compute_mode=exact)[:, None].expand(B, H, N, N)
    assert torch.allclose(torch.cdist(steps, steps, compute_mode=exact), kept, atol=1e-5)
    # from step recovery_steps on, the tool is where the demo put it; before, it is not yet
    assert torch.allclose(steps[:, 3:], demo[:, 3:], atol=1e-6)  # flows[:, t - 1] is step t
    assert not torch.allclose(steps[:, 1], demo[:, 1], atol=1e-4)
    unchanged = off_reset(reset, flows, radius, TrainConfig(reset_error_m=0.0, reset_error_rad=0.0), g)
    assert unchanged[0] is reset and unchanged[1] is flows
