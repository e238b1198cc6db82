"""Training losses and validation metrics of the three networks (model-frame units unless named _mm)."""

from __future__ import annotations

import torch
from torch.nn import functional as F

from toolgen_common.geometry import axis_angle_to_matrix, chamfer, kabsch
from toolgen_model.config import TrainConfig
from toolgen_model.data import Batch
from toolgen_model.networks import ToolGenNet
from toolgen_model.procrustes import apply_motions, flows_to_motions

PATH_SCALE = 10.0  # flows are ~0.1 model units per step; losses on 10x flows keep the terms comparable


def losses(net: ToolGenNet, batch: Batch, train: TrainConfig, g: torch.Generator) -> dict[str, torch.Tensor]:
    """{'reset', 'centre', 'rotation', 'score', 'path', 'total'} (those of train.trained_parts): flow matching of
    G_reset, its centroid regression and source rotation (rotation_modes > 0), BCE of D_score over every training
    tool (the demo's positive, the others negative), G_path's flow MSE plus TFN's SVD terms."""
    parts = train.trained_parts
    terms = {}
    if "score" in parts or "reset" in parts:
        B, T = batch.candidates.shape[:2]
        scene = net.encode_scene(batch.dough, batch.goal)
        tools = net.encode_tool(batch.candidates.flatten(0, 1)).view(B, T, -1)
    if "score" in parts:
        logits = net.score_logits(scene[:, None].expand(-1, T, -1).flatten(0, 1), tools.flatten(0, 1)).view(B, T)
        target = F.one_hot(batch.positive, T).float()
        terms["score"] = F.binary_cross_entropy_with_logits(logits, target)
    if "reset" in parts:
        condition = net.reset_condition(scene, tools[torch.arange(B), batch.positive])
        x1 = batch.reset
        terms["centre"], nearest = centre_loss(net, condition, x1.mean(1))
        turn = None
        if net.config.rotation_modes > 0:
            truth = kabsch(batch.source, x1 - x1.mean(1, keepdim=True))[:, :3, :3]
            terms["rotation"], turn = rotation_loss(net, condition, batch.source, truth, train.rotation_mode_weight)
        x0 = net.reset_source(batch.source, condition, g, centre=nearest, rotation=turn)
        t = torch.rand(B, generator=g)
        xt = (1 - t[:, None, None]) * x0 + t[:, None, None] * x1
        terms["reset"] = F.mse_loss(net.reset_velocity(xt, t, condition), x1 - x0)
    if "path" in parts:
        terms["path"] = path_loss(net, batch, train, g)
    weights = {"reset": 1.0, "centre": train.centre_weight, "rotation": train.rotation_weight,
               "score": train.score_weight, "path": train.path_weight}  # fmt: skip
    terms["total"] = sum(weights[k] * v for k, v in terms.items())
    return terms


WTA_RELAXATION = 0.05  # share of the candidate loss spread over the losing candidates (none is left untrained)
MODE_WEIGHT = 0.01  # of the candidates' cross-entropy, against the winner's squared distance (~5e-3 model units^2)


def centre_loss(net: ToolGenNet, condition: torch.Tensor, truth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """G_reset's centroid loss against the true reset centroids (B, 3), and the candidate nearest to each (B, 3),
    where training places the source. One candidate: its MSE. K: relaxed winner-takes-all (the nearest candidate's
    squared distance, WTA_RELAXATION of it spread over the others) plus the cross-entropy of the weights
    against the nearest."""
    means, logits = net.centre_candidates(condition)
    if means.shape[1] == 1:
        return F.mse_loss(means[:, 0], truth), means[:, 0]
    loss, winner = winner_takes_all((means - truth[:, None]).pow(2).mean(-1), logits)
    return loss, means[torch.arange(len(winner)), winner]


def rotation_loss(net: ToolGenNet, condition: torch.Tensor, source: torch.Tensor, truth: torch.Tensor,
                  mode_weight: float = MODE_WEIGHT) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """G_reset's source-rotation loss against the rotations (B, 3, 3) that carry the canonicalised source points
    (B, N, 3) onto the centred reset cloud, and the candidate nearest to each (B, 3, 3). A candidate's error is the
    mean squared distance between the source points turned by it and by the truth (a tool's long axis weighs
    more than its thickness); K > 1 as centre_loss, the weights' cross-entropy weighted by mode_weight."""
    rotations, logits = net.rotation_candidates(condition)
    moment = source.transpose(1, 2) @ source / source.shape[1]  # (B, 3, 3): sum_i |D p_i|^2 / N = tr(D S D^T)
    difference = rotations - truth[:, None]
    squared = (difference @ moment[:, None] * difference).sum((-1, -2)) / 3  # (B, K), per coordinate as centre's
    if rotations.shape[1] == 1:
        return squared[:, 0].mean(), rotations[:, 0]
    loss, winner = winner_takes_all(squared, logits, mode_weight)
    return loss, rotations[torch.arange(len(winner)), winner]


def winner_takes_all(squared: torch.Tensor, logits: torch.Tensor,
                     mode_weight: float = MODE_WEIGHT) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """Relaxed winner-takes-all over candidates' squared errors (B, K): the nearest's error, WTA_RELAXATION of it
    spread over the others, plus mode_weight x the cross-entropy of the weights (B, K) against the nearest; and
    its index (B,)."""
    K = squared.shape[1]
    winner = squared.argmin(1)
    share = F.one_hot(winner, K) * (1 - WTA_RELAXATION) + WTA_RELAXATION / K
    return (share * squared).sum(1).mean() + mode_weight * F.cross_entropy(logits, winner), winner


def off_reset(reset: torch.Tensor, flows: torch.Tensor, radius: torch.Tensor, train: TrainConfig,
              g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """The reset cloud (B, N, 3) moved by a random rigid error (TrainConfig.reset_error_m, reset_error_rad) and
    cumulative flows (B, H, N, 3) from there that shrink the error linearly to nothing at step recovery_steps: step
    t's cloud is the demo's, turned about its centroid by (1 - t / recovery_steps) of the rotation error and shifted
    by as much of the translation error. Every step stays a rigid motion of the reset cloud; model frame."""
    if train.reset_error_m == 0 and train.reset_error_rad == 0:
        return reset, flows
    B, H = flows.shape[:2]
    steps = torch.cat([reset[:, None], reset[:, None] + flows], 1)
    share = (1 - torch.arange(H + 1, dtype=reset.dtype) / train.recovery_steps).clamp_min(0)[None, :, None]
    rotation = axis_angle_to_matrix(share * train.reset_error_rad * torch.randn(B, 1, 3, generator=g))
    shift = share * (train.reset_error_m * torch.randn(B, 1, 3, generator=g) / radius.view(B, 1, 1))
    centroid = steps.mean(2, keepdim=True)
    moved = (steps - centroid) @ rotation.transpose(-1, -2) + centroid + shift[:, :, None]
    return moved[:, 0], moved[:, 1:] - moved[:, :1]


def path_loss(net: ToolGenNet, batch: Batch, train: TrainConfig, g: torch.Generator) -> torch.Tensor:
    reset, flows = off_reset(batch.reset, batch.flows, batch.radius, train, g)
    reset_in = reset + (train.reset_noise_m * torch.randn(reset.shape, generator=g)) / batch.radius.view(-1, 1, 1)
    predicted = net.path_flows(batch.dough, reset_in, batch.goal) * PATH_SCALE
    truth = flows * PATH_SCALE
    rigid = apply_motions(flows_to_motions(reset_in, predicted / PATH_SCALE), reset_in) - reset_in[:, None]
    rigid = rigid * PATH_SCALE
    return (
        F.mse_loss(predicted, truth)
        + F.mse_loss(rigid, truth)
        + train.svd_consistency_weight * F.mse_loss(rigid, predicted)
    )


def symmetric_chamfer_m(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Mean of the two one-way mean nearest distances between clouds (..., N, 3) and (..., M, 3) -> (...)."""
    return chamfer(a, b, two_way=True, squared=False) / 2


@torch.no_grad()
def validation_metrics(net: ToolGenNet, batch: Batch, truth_reset_m: torch.Tensor, truth_steps_m: torch.Tensor,
                       g: torch.Generator) -> dict[str, float]:  # fmt: skip
    """reset_chamfer_mm: a generated P^gen_0 against the true reset cloud; path_chamfer_mm: the trajectory G_path
    generates from the true reset cloud against the true clouds, mean over steps; score_accuracy: the demo's tool
    scores highest among the training tools. truth_*: world-frame clouds (B, M, 3) and (B, H, M, 3) [m]."""
    from toolgen_model.scene import from_model

    B, T = batch.candidates.shape[:2]
    scene = net.encode_scene(batch.dough, batch.goal)
    tools = net.encode_tool(batch.candidates.flatten(0, 1)).view(B, T, -1)
    logits = net.score_logits(scene[:, None].expand(-1, T, -1).flatten(0, 1), tools.flatten(0, 1)).view(B, T)
    accuracy = float((logits.argmax(1) == batch.positive).float().mean())
    own = tools[torch.arange(B), batch.positive]
    generated = net.sample_reset(net.reset_condition(scene, own), batch.source, g)
    reset_mm = symmetric_chamfer_m(from_model(generated, batch.centre, batch.radius), truth_reset_m).mean() * 1e3
    flows = net.path_flows(batch.dough, batch.reset, batch.goal)
    moved = apply_motions(flows_to_motions(batch.reset, flows), batch.reset)
    moved_m = from_model(moved.flatten(1, 2), batch.centre, batch.radius).view(moved.shape)
    path_mm = symmetric_chamfer_m(moved_m, truth_steps_m).mean() * 1e3
    return {"reset_chamfer_mm": float(reset_mm), "path_chamfer_mm": float(path_mm), "score_accuracy": accuracy}
