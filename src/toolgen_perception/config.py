"""The perception pipeline's configuration (one validated `FusionConfig`). No Open3D import."""

from __future__ import annotations

from dataclasses import dataclass

from toolgen_common.validation import ConfigError, check_choice, check_range

ICP_METHODS = ("generalized", "point_to_plane")
FILL_AXES = ("x", "y", "z")


@dataclass(frozen=True)
class FusionConfig:
    voxel_m: float = 0.002  # output grid (the paper's 2 mm)
    icp_voxels_m: tuple[float, ...] = (0.01, 0.003)  # coarse to fine ICP resolutions
    icp_max_distance_factor: float = 2.5  # correspondence distance = factor x ICP voxel
    icp_iterations: int = 30
    icp_method: str = "generalized"  # one of ICP_METHODS: GICP (plane-to-plane) or point-to-plane
    icp_table_voxel_m: float = 0.03  # the table plane is thinned to this spacing for ICP
    plane_distance_m: float = 0.003  # RANSAC inlier distance for the table plane
    above_table_m: float = 0.004  # points closer to the table than this are table
    cluster_eps_m: float = 0.008  # DBSCAN neighbourhood of the object clustering
    cluster_min_points: int = 10
    dough_search_radius_m: float = 0.12  # the dough is the biggest cluster this close to rig.dough_position
    fill_axis: str = "z"  # cross-sections along z are filled from the table up (the dough lies on it)
    sample_points: int = 0  # > 0: also return a fixed-size random sample of the dough for the planner
    seed: int = 0

    def __post_init__(self):
        check_range("voxel_m", self.voxel_m, 0.0, 0.05, low_inclusive=False)
        if not self.icp_voxels_m:
            raise ConfigError("icp_voxels_m must name at least one ICP resolution")
        for voxel in self.icp_voxels_m:
            check_range("icp_voxels_m", voxel, 0.0, 0.1, low_inclusive=False)
        check_range("icp_max_distance_factor", self.icp_max_distance_factor, 0.0, 100.0, low_inclusive=False)
        check_range("icp_iterations", self.icp_iterations, 1, 10000, integer=True)
        check_choice("icp_method", self.icp_method, ICP_METHODS)
        check_range("icp_table_voxel_m", self.icp_table_voxel_m, 0.0, 1.0, low_inclusive=False)
        check_range("plane_distance_m", self.plane_distance_m, 0.0, 0.1, low_inclusive=False)
        check_range("above_table_m", self.above_table_m, 0.0, 0.1)
        check_range("cluster_eps_m", self.cluster_eps_m, 0.0, 0.2, low_inclusive=False)
        check_range("cluster_min_points", self.cluster_min_points, 1, integer=True)
        check_range("dough_search_radius_m", self.dough_search_radius_m, 0.0, 2.0, low_inclusive=False)
        check_choice("fill_axis", self.fill_axis, FILL_AXES)
        check_range("sample_points", self.sample_points, 0, integer=True)
        check_range("seed", self.seed, 0, integer=True)
