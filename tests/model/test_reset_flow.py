"""G_reset's flow moves each point on its own: the planner ranks samples on part of their points and generates the
kept one's other points afterwards, which is only right if a subset of a source sample flows to that subset."""

import torch

from toolgen_model.config import ModelConfig
from toolgen_model.networks import ToolGenNet


def test_a_subset_of_a_source_sample_flows_to_that_subset_of_its_reset_cloud():
    config = ModelConfig(scene_width=32, tool_width=32, condition_width=32, velocity_width=48, velocity_layers=2,
                         path_width=32, sampling_steps=4)  # fmt: skip
    net = ToolGenNet(config).eval()
    g = torch.Generator().manual_seed(0)
    condition = torch.randn(3, config.condition_width, generator=g)
    x0 = net.reset_source(0.3 * torch.randn(3, 200, 3, generator=g), condition, g)

    whole = net.flow_reset(x0, condition)
    head = net.flow_reset(x0[:, :50], condition)
    rest = net.flow_reset(x0[1:2, 50:], condition[1:2])

    assert (whole - x0).norm(dim=-1).mean() > 0.05  # the flow moves the points
    torch.testing.assert_close(head, whole[:, :50], atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.cat([head[1:2], rest], 1), whole[1:2], atol=1e-5, rtol=0)
