"""The perception pipeline's configuration (one validated `FusionConfig`). No Open3D import."""

from __future__ import annotations

from dataclasses import dataclass

from toolgen_common.validation import ConfigError, check_choice, check_range

ICP_METHODS = ("generalized", "point_to_plane")
FILL_AXES = ("x", "y", "z")


@dataclass(frozen=True)
class FusionConfig:
    """Camera clouds -> the fused, filled, voxelised dough and the tool (`fusion.fuse`)."""

    voxel_m: float = 0.002  # output grid (the paper's 2 mm)
    max_camera_points: int = 1_000_000  # larger clouds are thinned (every k-th point) first: bounds the time
    outlier_cell_spacings: float = 1.5  # outlier cells, in point spacings: neighbours count in 3x3x3 cells
    outlier_density_ratio: float = 0.1  # kept: at least this share of the 90th-percentile count (0: keep all)
    outlier_min_points: int = 3  # ... and at least this many points in the block
    min_camera_points: int = 200  # a camera left with fewer points (after crop and outlier removal) is excluded
    min_icp_fitness: float = 0.3  # a camera whose ICP fitness is lower does not overlap the others: excluded
    icp_voxels_m: tuple[float, ...] = (0.01, 0.003)  # coarse to fine ICP resolutions
    icp_max_distance_factor: float = 2.5  # correspondence distance = factor x ICP voxel
    icp_iterations: int = 30  # ICP iterations per resolution
    icp_method: str = "generalized"  # one of ICP_METHODS: GICP (plane-to-plane) or point-to-plane
    icp_table_voxel_m: float = 0.03  # the table plane is thinned to this spacing for ICP
    plane_distance_m: float = 0.003  # RANSAC inlier distance for the table plane
    above_table_m: float = 0.004  # points closer to the table than this are table
    cluster_eps_m: float = 0.008  # DBSCAN neighbourhood of the object clustering
    cluster_min_points: int = 10  # DBSCAN core-point neighbours
    dough_search_radius_m: float = 0.12  # the dough is the biggest cluster this close to rig.dough_position
    resting_height_m: float = 0.01  # ... among those reaching this close to the table (a held tool does not)
    fill_axis: str = "z"  # cross-sections along z are filled from the table up (the dough lies on it)
    sample_points: int = 0  # > 0: also return a fixed-size random sample of the dough for the planner
    seed: int = 0  # the sample's seed

    def __post_init__(self):
        check_range("voxel_m", self.voxel_m, 0.0, 0.05, low_inclusive=False)
        check_range("max_camera_points", self.max_camera_points, 1000, 10**9, integer=True)
        check_range("outlier_cell_spacings", self.outlier_cell_spacings, 0.0, 100.0, low_inclusive=False)
        check_range("outlier_density_ratio", self.outlier_density_ratio, 0.0, 1.0)
        check_range("outlier_min_points", self.outlier_min_points, 1, 10**6, integer=True)
        check_range("min_camera_points", self.min_camera_points, 1, 10**8, integer=True)
        check_range("min_icp_fitness", self.min_icp_fitness, 0.0, 1.0)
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
        check_range("cluster_min_points", self.cluster_min_points, 1, 10**6, integer=True)
        check_range("dough_search_radius_m", self.dough_search_radius_m, 0.0, 2.0, low_inclusive=False)
        check_range("resting_height_m", self.resting_height_m, 0.0, 1.0)
        check_choice("fill_axis", self.fill_axis, FILL_AXES)
        check_range("sample_points", self.sample_points, 0, 10**8, integer=True)
        check_range("seed", self.seed, 0, 2**63 - 1, integer=True)


@dataclass(frozen=True)
class StreamConfig:
    """How the perception node turns camera streams into fusions (the node's ROS parameters)."""

    fuse_rate_hz: float = 2.0  # fusions per second at most (one runs at a time, off the callback thread)
    sync_window_s: float = 0.2  # clouds of one set: header stamps within this of the set's reference stamp
    max_wait_s: float = 1.0  # a set with a camera missing is fused once its newest cloud is this old
    camera_timeout_s: float = 2.0  # a camera with no cloud received for this long is silent
    buffer_depth: int = 30  # clouds kept per camera for matching (about 1 s at 30 Hz)
    status_period_s: float = 0.5  # perception_status is published at least this often

    def __post_init__(self):
        check_range("fuse_rate_hz", self.fuse_rate_hz, 0.0, 100.0, low_inclusive=False)
        check_range("sync_window_s", self.sync_window_s, 0.0, 10.0)
        check_range("max_wait_s", self.max_wait_s, 0.0, 60.0)
        check_range("camera_timeout_s", self.camera_timeout_s, 0.0, 600.0, low_inclusive=False)
        check_range("buffer_depth", self.buffer_depth, 1, 1000, integer=True)
        check_range("status_period_s", self.status_period_s, 0.0, 60.0, low_inclusive=False)
