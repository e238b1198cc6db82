"""Multi-camera fusion into the dough and tool clouds ToolGen needs (the paper's real-world pipeline).

per-camera clouds (camera frames) -> thinned to at most `max_camera_points` -> base frame through the rig
extrinsics -> crop to the workspace -> outlier removal (sparse neighbourhoods) -> ICP refinement of every
camera against the cameras before it (GICP or point-to-plane, coarse to fine; a camera that does not
overlap them is excluded) -> table plane removal (RANSAC) -> dough / tool segmentation (clustering) ->
hollow fill of the dough -> 2 mm voxel grid -> optional fixed-size sample.

A camera whose cloud is unusable (nothing in the workspace, only noise, no overlap with the others) is
excluded and named in `PerceptionResult.excluded`; the fusion fails only when no camera is left.
Time is bounded whatever the input size: every stage after the thinning sees at most
`max_camera_points` per camera, and ICP only each camera's voxel grids.

All clouds are (N, 3) float arrays [m]; outputs are in the rig's base frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from toolgen_common import transforms
from toolgen_common.points import check_points
from toolgen_perception.config import FusionConfig
from toolgen_perception.rig import Rig


class PerceptionError(ValueError):
    """The clouds cannot be fused into a dough cloud (nothing in the workspace, no dough found, ...)."""


@dataclass
class PerceptionResult:
    """dough (N, 3) solid, voxelised; tool (M, 3) surface, voxelised (may be empty); dough_centroid (3,);
    dough_frame (4, 4): origin at the dough centroid projected onto the table, z along the table normal;
    corrections: per camera the ICP correction applied on top of its extrinsics (4, 4); table plane
    (a, b, c, d) with a x + b y + c z + d = 0; timings [s]."""

    dough: np.ndarray
    tool: np.ndarray
    dough_sample: np.ndarray | None
    dough_centroid: np.ndarray
    dough_frame: np.ndarray
    corrections: list[np.ndarray]
    table_plane: np.ndarray
    cameras_used: list[str]
    excluded: dict[str, str] = field(default_factory=dict)  # camera name -> why its cloud was not fused
    icp_fitness: dict[str, float] = field(default_factory=dict)  # per used camera after camera 0
    timings: dict[str, float] = field(default_factory=dict)


def _pcd(points: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))


def crop(points: np.ndarray, lo: np.ndarray, hi: np.ndarray, exclude=()) -> np.ndarray:
    """Points inside the box [lo, hi] and outside every (min, max) box of `exclude`."""
    keep = np.all((points >= lo) & (points <= hi), axis=1)
    for box_lo, box_hi in exclude:
        keep &= ~np.all((points >= box_lo) & (points <= box_hi), axis=1)
    return points[keep]


def _registration_cloud(points: np.ndarray, config: FusionConfig, voxel: float) -> o3d.geometry.PointCloud:
    """The cloud ICP sees, from points already on the `voxel` grid: objects at `voxel`, the table plane much
    sparser. The table fixes height and tilt but says nothing about sliding along it; thinned out, it no
    longer outweighs the objects that do fix x, y and yaw."""
    cloud = _pcd(points)
    _, inliers = cloud.segment_plane(config.plane_distance_m * 2, 3, 100)
    table = cloud.select_by_index(inliers).voxel_down_sample(config.icp_table_voxel_m)
    merged = cloud.select_by_index(inliers, invert=True) + table
    merged.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=voxel * 3, max_nn=30))
    return merged


def refine_alignment(clouds: list[np.ndarray], config: FusionConfig) -> tuple[list[np.ndarray | None], list[float]]:
    """ICP correction of each camera (base frame clouds) against the cameras aligned before it (camera 0
    is the reference), coarse to fine. Returns per camera the 4x4 correction (None for a camera whose
    fitness is below `min_icp_fitness`: it is left out of the later cameras' target) and that fitness
    (1.0 for the reference): the share of its points, table included, at the finest ICP resolution, that
    lie within the final correspondence distance of the others' once aligned."""
    o3d.utility.random.seed(config.seed)
    # Each camera on each ICP grid once; a target is the union of the aligned cameras' grids.
    grids = {voxel: [voxelise(c, voxel) for c in clouds] for voxel in config.icp_voxels_m}
    corrections, fitness = [np.eye(4)], [1.0]
    for k in range(1, len(clouds)):
        T = np.eye(4)
        for voxel in config.icp_voxels_m:
            aligned = [
                transforms.apply(corrections[i], grids[voxel][i]) for i in range(k) if corrections[i] is not None
            ]
            target = _registration_cloud(np.concatenate(aligned), config, voxel)
            source = _registration_cloud(grids[voxel][k], config, voxel)
            distance = voxel * config.icp_max_distance_factor
            criteria = o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=config.icp_iterations)
            if config.icp_method == "generalized":
                estimation = o3d.pipelines.registration.TransformationEstimationForGeneralizedICP()
                result = o3d.pipelines.registration.registration_generalized_icp(
                    source, target, distance, T, estimation, criteria
                )
            else:  # "point_to_plane"
                estimation = o3d.pipelines.registration.TransformationEstimationPointToPlane()
                result = o3d.pipelines.registration.registration_icp(source, target, distance, T, estimation, criteria)
            T = result.transformation
        score = o3d.pipelines.registration.evaluate_registration(  # at the finest grid, the last one used
            _pcd(grids[voxel][k]), _pcd(np.concatenate(aligned)), distance, T
        ).fitness
        fitness.append(float(score))
        corrections.append(np.asarray(T) if score >= config.min_icp_fitness else None)
    return corrections, fitness


def remove_outliers(points: np.ndarray, config: FusionConfig) -> np.ndarray:
    """Drop points in sparse neighbourhoods (flying pixels, speckle, stray returns) of one camera's cloud.
    A point's neighbourhood is the 3 x 3 x 3 block of cells around its own, cells of `outlier_cell_spacings`
    times the cloud's point spacing (10th percentile of nearest-neighbour distances: the densest surfaces;
    at least `voxel_m`, and coarse enough for at most 2^24 cells); it is kept when the block holds at least
    `outlier_density_ratio` times the 90th percentile of the counts (and at least `outlier_min_points`).
    Both scales follow the camera's own resolution, and hold while noise is most of the cloud."""
    if config.outlier_density_ratio == 0 or len(points) < 2:
        return points
    from scipy.spatial import cKDTree

    probe = points[np.random.default_rng(config.seed).choice(len(points), min(len(points), 2000), replace=False)]
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)  # faster to build, as fast to query here
    spacing = float(np.percentile(tree.query(probe, k=2)[0][:, 1], 10))
    extent = np.ptp(points, axis=0) + 1e-9
    cell = max(config.voxel_m, config.outlier_cell_spacings * spacing, (np.prod(extent) / 2**24) ** (1 / 3))
    index = np.floor((points - points.min(axis=0)) / cell).astype(np.int64) + 1
    shape = index.max(axis=0) + 2
    strides = np.array([shape[1] * shape[2], shape[2], 1])
    cells, inverse, counts = np.unique(index @ strides, return_inverse=True, return_counts=True)
    grid = np.zeros(int(np.prod(shape)), dtype=np.int32)  # at most ~2^24 cells (64 MB)
    grid[cells] = counts
    block = np.zeros(len(cells), dtype=np.int64)
    for offset in np.stack(np.meshgrid(*[(-1, 0, 1)] * 3, indexing="ij"), -1).reshape(-1, 3) @ strides:
        block += grid[cells + offset]
    neighbours = block[inverse.reshape(-1)]
    threshold = max(config.outlier_min_points, config.outlier_density_ratio * float(np.percentile(neighbours, 90)))
    return points[neighbours >= threshold]


def fill_cross_sections(points: np.ndarray, voxel: float, axis: str = "z", floor: float | None = None) -> np.ndarray:
    """Make a solid from a surface cloud: group the points into lines along `axis` (one per voxel column),
    and fill every line with the voxels whose centres lie between the line's lowest and highest surface
    point (from `floor` instead of the lowest point when given: a dough lying on a table is not seen from
    below). Lines end at point heights, not voxel indices, which keeps tops and bottoms unbiased; lines
    through the rim of steep-sided objects still count whole columns (about +half a voxel times the
    silhouette perimeter; +1 to +4 % for the dough scene at 2 mm). Returns voxel centres (K, 3)."""
    k = "xyz".index(axis)
    others = [i for i in range(3) if i != k]
    origin = points.min(axis=0)
    if floor is not None:
        origin[k] = min(origin[k], floor)
    columns = np.floor((points[:, others] - origin[others]) / voxel).astype(np.int64)
    keys, inverse = np.unique(columns, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    along = (points[:, k] - origin[k]) / voxel  # in voxel units from the origin
    # A line ends at the mean height of its points within `band` voxels of its extreme point: the extreme
    # point alone sits on the tail of the depth noise and inflates the volume.
    band = 0.5

    def end(sign: float) -> np.ndarray:
        extreme = np.full(len(keys), -np.inf)
        np.maximum.at(extreme, inverse, sign * along)
        near = sign * along >= extreme[inverse] - band
        return (
            sign
            * np.bincount(inverse[near], sign * along[near], len(keys))
            / np.bincount(inverse[near], None, len(keys))
        )

    top = end(1.0)
    bottom = end(-1.0) if floor is None else np.full(len(keys), (floor - origin[k]) / voxel)
    first = np.ceil(bottom - 0.5).astype(np.int64)  # voxel j has its centre at j + 0.5
    last = np.floor(top - 0.5).astype(np.int64)
    lengths = np.maximum(last - first + 1, 0)
    line = np.repeat(np.arange(len(keys)), lengths)
    offsets = np.arange(lengths.sum()) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    filled = np.empty((len(line), 3))
    filled[:, others] = (keys[line] + 0.5) * voxel + origin[others]
    filled[:, k] = (first[line] + offsets + 0.5) * voxel + origin[k]
    return filled


def fill_enclosed(points: np.ndarray, voxel: float) -> np.ndarray:
    """Alternative fill where cross-sections fail (undercuts, objects that do not rest on a support): the
    surface is voxelised, small gaps are closed, and every voxel enclosed by the surface in 3-D is filled
    (scipy.ndimage.binary_fill_holes). Needs a closed surface; counts the surface layer whole, so it
    over-estimates thin objects slightly. Returns voxel centres (K, 3)."""
    from scipy import ndimage

    origin = points.min(axis=0) - 2 * voxel
    index = np.floor((points - origin) / voxel).astype(np.int64)
    grid = np.zeros(index.max(axis=0) + 3, dtype=bool)
    grid[tuple(index.T)] = True
    grid = ndimage.binary_closing(grid, iterations=1)
    solid = ndimage.binary_fill_holes(grid)
    return (np.argwhere(solid) + 0.5) * voxel + origin


def fit_table_plane(points: np.ndarray, config: FusionConfig) -> np.ndarray:
    """RANSAC for the dominant plane, then a least-squares fit to its inliers; (a, b, c, d), unit normal up."""
    o3d.utility.random.seed(config.seed)
    _, inliers = _pcd(points).segment_plane(config.plane_distance_m, 3, 200)
    table = points[inliers]
    centre = table.mean(axis=0)
    normal = np.linalg.svd(table - centre, full_matrices=False)[2][2]
    normal = normal if normal[2] > 0 else -normal
    return np.append(normal, -normal @ centre)


def voxelise(points: np.ndarray, voxel: float) -> np.ndarray:
    if len(points) == 0:
        return points.reshape(0, 3)
    return np.asarray(_pcd(points).voxel_down_sample(voxel).points)


class PerceptionPipeline:
    def __init__(self, rig: Rig, config: FusionConfig | None = None):
        self.rig = rig
        self.config = config or FusionConfig()

    def run(self, clouds: list[np.ndarray | None], exclude_boxes=()) -> PerceptionResult:
        """clouds[i]: camera i's cloud in its own frame, or None if that camera delivered nothing.
        exclude_boxes: extra (min, max) boxes in the base frame to drop, e.g. around the gripper at its
        current pose (the rig file's static `exclude` boxes always apply)."""
        cfg, rig = self.config, self.rig
        if len(clouds) != len(rig.cameras):
            raise PerceptionError(f"got {len(clouds)} clouds for a rig of {len(rig.cameras)} cameras")
        timings = {}
        start = time.perf_counter()
        names, in_base, excluded = [], [], {}
        for camera, cloud in zip(rig.cameras, clouds, strict=True):
            if cloud is None:
                continue
            cloud = check_points(cloud, camera.name)
            if len(cloud) > cfg.max_camera_points:
                cloud = cloud[:: -(-len(cloud) // cfg.max_camera_points)]
            points = crop(transforms.apply(camera.extrinsics, cloud), rig.workspace_min, rig.workspace_max)
            if len(points) == 0:
                excluded[camera.name] = "no points inside the workspace box; check its extrinsics and frame"
                continue
            points = remove_outliers(points, cfg)
            if len(points) < cfg.min_camera_points:
                excluded[camera.name] = (
                    f"only {len(points)} points in the workspace after outlier removal "
                    f"(minimum {cfg.min_camera_points})"
                )
                continue
            names.append(camera.name)
            in_base.append(points)
        if not in_base:
            reasons = "; ".join(f"{name}: {why}" for name, why in excluded.items())
            raise PerceptionError(f"no camera delivered a usable cloud{': ' + reasons if reasons else ''}")
        timings["reduce_s"] = time.perf_counter() - start

        start = time.perf_counter()
        corrections, fitness = refine_alignment(in_base, cfg)
        for name, T, score in zip(names, corrections, fitness, strict=True):
            if T is None:
                excluded[name] = (
                    f"ICP fitness {score:.2f} < {cfg.min_icp_fitness:g}: its cloud does not overlap the others"
                )
        kept = [k for k, T in enumerate(corrections) if T is not None]
        used = [names[k] for k in kept]
        fused = np.concatenate([transforms.apply(corrections[k], in_base[k]) for k in kept])
        fused = voxelise(fused, cfg.voxel_m)
        # Exclusion boxes apply to the aligned cloud (before ICP, cameras may be off by a centimetre).
        fused = crop(fused, rig.workspace_min, rig.workspace_max, exclude=(*rig.exclude_boxes, *exclude_boxes))
        timings["icp_s"] = time.perf_counter() - start

        start = time.perf_counter()
        plane = fit_table_plane(fused, cfg)
        height = fused @ plane[:3] + plane[3]
        above = height > cfg.above_table_m
        objects = fused[above]
        timings["table_s"] = time.perf_counter() - start
        if len(objects) < cfg.cluster_min_points:
            raise PerceptionError("nothing above the table plane in the workspace")

        start = time.perf_counter()
        labels = np.asarray(_pcd(objects).cluster_dbscan(cfg.cluster_eps_m, cfg.cluster_min_points))
        dough_label, tool_label = self._pick_clusters(objects, labels, height[above])
        surface = objects[labels == dough_label]
        tool = objects[labels == tool_label] if tool_label is not None else np.zeros((0, 3))
        timings["segment_s"] = time.perf_counter() - start

        start = time.perf_counter()
        # Fill in a table-aligned frame so that cross-sections run along the table normal.
        frame = _table_frame(plane, surface.mean(axis=0))
        local = transforms.apply(np.linalg.inv(frame), surface)
        solid = fill_cross_sections(local, cfg.voxel_m, cfg.fill_axis, floor=0.0 if cfg.fill_axis == "z" else None)
        dough = transforms.apply(frame, solid)
        timings["fill_s"] = time.perf_counter() - start

        centroid = dough.mean(axis=0)
        dough_frame = _table_frame(plane, centroid)
        sample = None
        if cfg.sample_points > 0:
            rng = np.random.default_rng(cfg.seed)
            sample = dough[rng.choice(len(dough), cfg.sample_points, replace=len(dough) < cfg.sample_points)]
        timings["total_s"] = sum(timings.values())
        return PerceptionResult(
            dough=dough, tool=tool, dough_sample=sample, dough_centroid=centroid, dough_frame=dough_frame,
            corrections=[corrections[k] for k in kept], table_plane=plane, cameras_used=used, excluded=excluded,
            icp_fitness={names[k]: fitness[k] for k in kept[1:]}, timings=timings,
        )  # fmt: skip

    def _pick_clusters(self, objects: np.ndarray, labels: np.ndarray, heights: np.ndarray):
        """The dough: the biggest cluster near the expected position that rests on the table (when one does: a
        tool held above the table does not; a tool pressing into the dough joins its cluster); the tool: the
        biggest other cluster."""
        ids = [i for i in np.unique(labels) if i >= 0]
        if not ids:
            raise PerceptionError("no object clusters above the table")
        sizes = {i: int((labels == i).sum()) for i in ids}
        centroids = {i: objects[labels == i].mean(axis=0) for i in ids}
        near = [
            i for i in ids
            if np.linalg.norm((centroids[i] - self.rig.dough_position)[:2]) < self.config.dough_search_radius_m
        ]  # fmt: skip
        if not near:
            raise PerceptionError(
                f"no cluster within {self.config.dough_search_radius_m} m of the expected dough position "
                f"{self.rig.dough_position.tolist()}"
            )
        resting = [i for i in near if heights[labels == i].min() <= self.config.resting_height_m]
        dough = max(resting or near, key=sizes.get)
        others = [i for i in ids if i != dough]
        return dough, (max(others, key=sizes.get) if others else None)


def _table_frame(plane: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Frame with z along the table normal, x along the base x projected on the table, origin = `point`
    projected onto the table."""
    normal = plane[:3] / np.linalg.norm(plane[:3])
    x = np.array([1.0, 0, 0]) - normal[0] * normal
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(normal, x), normal], axis=1)
    T[:3, 3] = point - (point @ normal + plane[3] / np.linalg.norm(plane[:3])) * normal
    return T
