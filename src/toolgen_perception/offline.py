"""`toolgen perceive` (the perception pipeline on files) and `toolgen bench perception`."""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from toolgen_common import transforms
from toolgen_common.cloud_io import load_cloud, save_cloud
from toolgen_perception.config import FusionConfig
from toolgen_perception.fusion import PerceptionPipeline, PerceptionResult
from toolgen_perception.rig import load_rig
from toolgen_perception.synthetic import make_scene


def correction_summary(T: np.ndarray) -> dict:
    return {
        "translation_mm": float(np.linalg.norm(T[:3, 3]) * 1000),
        "rotation_deg": float(np.degrees(Rotation.from_matrix(T[:3, :3]).magnitude())),
    }


def summary(result: PerceptionResult, cameras: list[str]) -> dict:
    return {
        "cameras_used": result.cameras_used,
        "cameras_excluded": result.excluded,
        "icp_fitness": result.icp_fitness,
        "dough_points": len(result.dough),
        "tool_points": len(result.tool),
        "dough_volume_cm3": len(result.dough) * 0.002**3 * 1e6,
        "dough_centroid_m": result.dough_centroid.tolist(),
        "dough_frame": result.dough_frame.tolist(),
        "table_plane": result.table_plane.tolist(),
        "icp_correction": {
            name: correction_summary(T) for name, T in zip(result.cameras_used, result.corrections, strict=True)
        },
        "known_cameras": cameras,
        "timings_s": result.timings,
    }


def perceive_files(cloud_paths, rig_path, out_dough=None, out_tool=None, voxel_m=0.002) -> dict:
    """Run the pipeline on one cloud file per camera (each in its camera frame, in rig order)."""
    rig = load_rig(rig_path)
    if len(cloud_paths) != len(rig.cameras):
        raise ValueError(f"{len(cloud_paths)} cloud files for a rig of {len(rig.cameras)} cameras")
    result = PerceptionPipeline(rig, FusionConfig(voxel_m=voxel_m)).run([load_cloud(p) for p in cloud_paths])
    if out_dough:
        save_cloud(out_dough, result.dough)
    if out_tool and len(result.tool):
        save_cloud(out_tool, result.tool)
    return summary(result, [c.name for c in rig.cameras])


def write_synthetic_inputs(folder: str | Path, seed: int = 0) -> list[Path]:
    """The synthetic scene as files (cam0.ply.. and rig.yaml), to try `toolgen perceive` without cameras."""
    folder = Path(folder)
    scene = make_scene(seed)
    paths = []
    for k, cloud in enumerate(scene.clouds):
        paths.append(folder / f"cam{k}.ply")
        save_cloud(paths[-1], cloud)
    (folder / "rig.yaml").write_text(scene.rig.to_yaml())
    return paths


def run_benchmark(repeats: int = 5, seed: int = 0) -> dict:
    """Three clouds of ~300k points (Azure Kinect NFOV resolution) -> fused, filled, voxelised output."""
    scene = make_scene(seed)
    pipeline = PerceptionPipeline(scene.rig)
    pipeline.run(list(scene.clouds))  # warm-up
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = pipeline.run(list(scene.clouds))
        runs.append((time.perf_counter() - start, result))
    errors = []
    for k in range(1, len(scene.clouds)):
        estimate, truth = runs[-1][1].corrections[k] @ scene.rig.cameras[k].extrinsics, scene.true_extrinsics[k]
        points = scene.clouds[k].astype(np.float64)
        moved = [transforms.apply(T, points) for T in (estimate, truth)]
        errors.append(float(np.linalg.norm(moved[0] - moved[1], axis=1).mean() * 1000))
    stages = runs[-1][1].timings
    return {
        "benchmark": "perception",
        "points_per_camera": [len(c) for c in scene.clouds],
        "repeats": repeats,
        "total_s": statistics.median(t for t, _ in runs),
        "total_s_max": max(t for t, _ in runs),
        "stages_s": {k: v for k, v in stages.items() if k != "total_s"},
        "align_error_mm": max(errors),
        "align_error_mm_per_camera": errors,
        "dough_volume_error": len(runs[-1][1].dough) * 0.002**3 / (2 / 3 * np.pi * 0.05 * 0.04 * 0.03) - 1,
    }
