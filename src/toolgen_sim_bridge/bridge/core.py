"""The sim bridge's core (ROS-free): the Taichi dough scene held by a simulated Panda, stepped in robot time.

Frames: `panda_link0` (the robot base, z up) and the simulator's world (z up, table at z = 0) differ by a
translation only: the world's origin sits at `world_in_base` (the table, and the cameras on it, stay put;
the dough frame, its centroid projected onto the table, lands where each sampled dough settles). The arm holds
the tool rigidly: the grasp `tool_in_flange` is the held frame in the flange. The held frame is the tool's own
frame, unless that frame's origin lies off the tool (more than `held_origin_m` outside its surface, as the
bounding-box corner of a library tool in its modeller frame, or a bowl's centre): such a tool is held at its
surface point nearest that origin, axes as its frame's, so that the executor's checks of the held frame (above
the table, in the workspace) hold for the tool itself (a user's mesh is held at its frame). The tool starts where
the arm holds it at `q_start` (the arm parks it: the task's own parked pose is not used):
beside the dough, 20 cm up, where the three cameras see it; a tool that sticks out of the cameras' box there
(a long one held at its end) is turned about the flange axis by 90, -90 or 180 deg until it fits.
`random_initial_pose` draws the start configuration around that one among those that keep the whole tool in
view, above the table and clear of the dough.

Time: `advance(dt)` moves the arm (robot time, which runs on across resets: a clock never goes back); every
`mpm_period_s` the simulator's tool follows the arm's tool pose with at most `max_steps_per_period` env
steps within the per-step motion limits (the evaluation protocol's K = 5 steps per 0.5 s waypoint at the
default 0.1 s). While neither the simulator's tool nor the arm's is within `contact_margin_m` of the dough's
bounding box, the tool is moved there at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toolgen_common import HORIZON, transforms
from toolgen_common.panda import Q_MAX, Q_MIN, PandaModel
from toolgen_common.poses import PoseError, pose_matrix, pose_vectors
from toolgen_common.validation import ConfigError, check_bool, check_choice, check_instance, check_range, check_vector
from toolgen_sim_bridge.bridge.arm import ArmConfig, SimulatedPanda
from toolgen_sim_bridge.sim.cameras import CameraRigConfig, render_views
from toolgen_sim_bridge.sim.config import PROFILES
from toolgen_sim_bridge.sim.env import SimulationDivergedError
from toolgen_sim_bridge.sim.plan_execution import dough_frame, settle, tracking_actions


@dataclass(frozen=True)
class BridgeConfig:
    """The sim bridge's scene: simulator profile, arm, grasp, start pose and cameras."""

    profile: str = "cpu"  # simulator profile (toolgen_sim_bridge.sim.config)
    mpm_period_s: float = 0.1  # robot time per simulator update
    max_steps_per_period: int = 5  # env steps a simulator update may take to catch up with the arm
    contact_margin_m: float = 0.02  # farther than this from the dough's box, the tool is moved at once
    world_in_base: tuple[float, float, float] = (0.45, 0.0, 0.0)  # the simulator's origin in panda_link0 [m]
    tool_in_flange: tuple[float, ...] = (0.0, 0.0, 0.15, 1.0, 0.0, 0.0, 0.0)  # grasp: tool frame in the flange (xyz, q)
    # start: the tool 12 cm beside the dough towards the robot, 20 cm up, turned 90 deg (every camera sees both)
    q_start: tuple[float, ...] = (0.5827, -0.6888, -0.6248, -2.8331, -0.4735, 2.1883, -1.2077)
    random_start_rad: float = 0.3  # random_initial_pose: each joint of q_start moved by up to this
    # where a (random) start may put the tool: the cameras' box above the table, clear of the dough
    start_box_m: tuple[tuple[float, ...], tuple[float, ...]] = ((-0.4, -0.4, 0.05), (0.4, 0.4, 0.6))
    start_clearance_m: float = 0.05  # from the dough's bounding box
    held_origin_m: float = 0.01  # a library tool whose frame's origin is this far outside it is held elsewhere
    arm: ArmConfig = field(default_factory=ArmConfig)
    cameras: CameraRigConfig = field(default_factory=CameraRigConfig)  # the three virtual depth cameras

    def __post_init__(self):
        check_choice("profile", self.profile, PROFILES)
        check_vector("world_in_base", self.world_in_base, 3, -10.0, 10.0)
        check_vector("q_start", self.q_start, 7, -2 * np.pi, 2 * np.pi)
        if not isinstance(self.start_box_m, list | tuple) or len(self.start_box_m) != 2:
            raise ConfigError(f"start_box_m must be (minimum, maximum), got {self.start_box_m!r}")
        check_vector("start_box_m minimum", self.start_box_m[0], 3, -10.0, 10.0)
        check_vector("start_box_m maximum", self.start_box_m[1], 3, -10.0, 10.0)
        check_instance("arm", self.arm, ArmConfig)
        check_instance("cameras", self.cameras, CameraRigConfig)
        check_range("mpm_period_s", self.mpm_period_s, 0.0, 10.0, low_inclusive=False)
        check_range("start_clearance_m", self.start_clearance_m, 0.0, 1.0)
        check_range("max_steps_per_period", self.max_steps_per_period, 1, 1000, integer=True)
        check_range("contact_margin_m", self.contact_margin_m, 0.0, 1.0)
        check_range("random_start_rad", self.random_start_rad, 0.0, 1.0)
        check_range("held_origin_m", self.held_origin_m, 0.0, 1.0)
        check_vector("tool_in_flange", self.tool_in_flange, 7)
        try:
            pose_matrix(self.tool_in_flange[:3], self.tool_in_flange[3:], name="tool_in_flange")  # a unit quaternion
        except PoseError as exc:
            raise ConfigError(str(exc)) from None


@dataclass(frozen=True)
class ToolMesh:
    """A user's tool mesh for a reset (the import options of `toolgen sim rollout --tool-mesh`)."""

    path: str
    scale: float | None = None  # multiplies the file's coordinates (0.001 for millimetres)
    longest_side_m: float | None = None  # or: scale to this longest side
    friction: float = 0.0


@dataclass
class EpisodeState:
    task: str
    tool_name: str
    goal_world: np.ndarray  # (N, 3)
    start_particles: np.ndarray  # (N, 3) after the reset: s_0 of the score
    world_in_base: np.ndarray  # (4, 4), a translation
    particle_radius_m: float  # for the cameras: spheres of about the particles' spacing
    start_s: float  # robot time of the reset [s]
    diverged: str = ""  # why the simulation stopped, if it did
    mpm_steps: int = 0
    lag_m: float = 0.0  # worst distance of the simulator's tool origin behind the arm's after an update


class SimBridgeCore:
    def __init__(self, config: BridgeConfig | None = None, threads: int | None = None):
        self.config = config or BridgeConfig()
        self.threads = threads
        self.model = PandaModel()
        self.grasp = pose_matrix(self.config.tool_in_flange[:3], self.config.tool_in_flange[3:])
        self.arm: SimulatedPanda | None = None
        self.episode: EpisodeState | None = None
        self.time_s = 0.0
        self._since_update = 0.0

    # ---- episode --------------------------------------------------------------------------------
    def reset(self, task: str, goal_seed: int = 0, tool_name: str | None = None, random_initial_pose: bool = False,
              library=None, mesh: ToolMesh | None = None) -> EpisodeState:  # fmt: skip
        """Sample the task's goal configuration, settle the dough, put the arm at its start holding the tool (a
        library tool by name, the task's training tool by default, or a user's `mesh`)."""
        from toolgen_sim_bridge.demos.generation import worker_sim
        from toolgen_sim_bridge.sim.library import load_library_tool
        from toolgen_sim_bridge.sim.rollout import load_tool, simulate
        from toolgen_sim_bridge.sim.tasks import sample_task, scripted_actions

        sim, sim_config = worker_sim(self.config.profile, task, self.threads)
        instance = sample_task(task, goal_seed, sim_config.n_particles)
        if mesh is not None:
            tool = load_tool(mesh_path=mesh.path, scale=mesh.scale, longest_side_m=mesh.longest_side_m,
                             friction=mesh.friction, resolution=sim_config.sdf_resolution)  # fmt: skip
        else:
            tool = load_library_tool(tool_name or instance.tool_name, sim_config.sdf_resolution, library=library)
        self.sim, self.episode = sim, None  # from here on the previous scene is gone
        if instance.goal is not None:
            goal = instance.goal
        else:  # scoops: where the scripted skill with the training tool takes the dough (as the evaluation)
            training = load_library_tool(instance.tool_name, resolution=sim_config.sdf_resolution)
            goal = simulate(self.sim, instance, training, scripted_actions(instance, HORIZON))[0][-1]
        self.tool = tool
        self.tool_frame_in_flange = self.grasp @ (np.eye(4) if mesh is not None else self._tool_in_held(tool))
        settle(self.sim, instance, tool)
        particles = self.sim.particles()[0]
        world_in_base = np.eye(4)
        world_in_base[:3, 3] = self.config.world_in_base
        q0 = self._start_configuration(particles, world_in_base, goal_seed if random_initial_pose else None)
        self.arm = SimulatedPanda(q0, self.config.arm)
        radius = 0.6 * (instance.volume_m3 / len(particles)) ** (1 / 3)
        self.episode = EpisodeState(task, tool.name, np.asarray(goal), particles.copy(), world_in_base, radius,
                                    start_s=self.time_s)  # fmt: skip
        self.sim.teleport_tools(np.concatenate(pose_vectors(self.arm_tool_world())))
        self._since_update = 0.0
        return self.episode

    def _tool_in_held(self, tool) -> np.ndarray:
        """The tool's frame in the frame the arm holds (see the module docstring): identity, or a translation."""
        offset = np.eye(4)
        if tool.signed_distance(np.zeros((1, 3)))[0] > self.config.held_origin_m:
            offset[:3, 3] = -tool.points[int(np.argmin(np.linalg.norm(tool.points, axis=1)))]
        return offset

    def _start_configuration(self, particles: np.ndarray, world_in_base: np.ndarray, seed: int | None) -> np.ndarray:
        """q_start, turned about the flange axis until the tool fits (`start_box_m`, clear of the dough), or (seed
        given) a seeded draw around that one which fits too (rejection sampling)."""
        box_lo, box_hi = (np.asarray(b) for b in self.config.start_box_m)
        dough_lo = particles.min(axis=0) - self.config.start_clearance_m
        dough_hi = particles.max(axis=0) + self.config.start_clearance_m
        to_world = np.linalg.inv(world_in_base)

        def acceptable(q):
            T = to_world @ self.model.fk(q) @ self.tool_frame_in_flange
            points = transforms.apply(T, self.tool.points)
            inside = np.all((points >= box_lo) & (points <= box_hi))
            return inside and not np.all((points >= dough_lo) & (points <= dough_hi), axis=1).any()

        turns = [np.asarray(self.config.q_start, dtype=np.float64) + [0, 0, 0, 0, 0, 0, a]
                 for a in (0.0, np.pi / 2, -np.pi / 2, np.pi, -np.pi)]  # fmt: skip
        parked = next((q for q in turns if np.all((q >= Q_MIN) & (q <= Q_MAX)) and acceptable(q)), None)
        if parked is None:
            raise ValueError(f"{self.tool.name} held at q_start (turned about the flange by 0, +-90 or 180 deg) leaves "
                             f"the cameras' box {self.config.start_box_m} m or touches the dough's box")  # fmt: skip
        if seed is None:
            return parked
        rng = np.random.default_rng([seed, 1])
        for _ in range(200):
            q = parked + rng.uniform(-1, 1, 7) * self.config.random_start_rad
            if np.all((q >= Q_MIN) & (q <= Q_MAX)) and acceptable(q):
                return q
        raise ValueError(f"no random start for {self.tool.name} in 200 draws: lower random_start_rad")

    def episode_time_s(self) -> float:
        """Robot time since the reset [s]."""
        return self.time_s - self.episode.start_s

    # ---- poses ----------------------------------------------------------------------------------
    def arm_tool_world(self) -> np.ndarray:
        """(4, 4) pose of the tool held by the arm, in the simulator's world."""
        return np.linalg.inv(self.episode.world_in_base) @ self.model.fk(self.arm.q) @ self.tool_frame_in_flange

    def dough_in_base(self) -> np.ndarray:
        frame = dough_frame(self.sim.particles()[0])
        return self.episode.world_in_base @ frame

    # ---- stepping -------------------------------------------------------------------------------
    def command(self, q, t: float) -> None:
        self.arm.command(q, t)

    def advance(self, dt: float) -> None:
        """Move the arm for `dt` seconds of robot time; update the simulator when its period is due."""
        self.arm.advance(dt)
        self.time_s += dt
        self._since_update += dt
        if self._since_update >= self.config.mpm_period_s - 1e-9 and not self.episode.diverged:
            self._since_update = 0.0
            self._follow_arm()

    def _follow_arm(self) -> None:
        target = np.concatenate(pose_vectors(self.arm_tool_world()))
        current = self.sim.tool_poses()[0]
        particles = self.sim.particles()[0]
        box = (
            particles.min(axis=0) - self.config.contact_margin_m,
            particles.max(axis=0) + self.config.contact_margin_m,
        )
        if not (self._touches(current, box) or self._touches(target, box)):
            self.sim.teleport_tools(target[None])
            return
        try:
            for action in tracking_actions(current, target, self.sim.config, self.config.max_steps_per_period):
                self.sim.step(action[None])
                self.episode.mpm_steps += 1
        except SimulationDivergedError as exc:
            self.episode.diverged = str(exc)
        lag = float(np.linalg.norm(self.sim.tool_poses()[0][:3] - target[:3]))
        self.episode.lag_m = max(self.episode.lag_m, lag)

    def inject_divergence(self) -> None:
        """Fault injection: kick the dough past the simulator's speed limit and step, so it diverges the way a
        real blow-up does (reported in `episode.diverged`; the arm keeps following commands)."""
        self.sim.kick_particles([0.0, 0.0, 2.0 * self.sim.config.max_particle_speed_m_s])
        try:
            self.sim.step(np.zeros((1, 6)))
        except SimulationDivergedError as exc:
            self.episode.diverged = str(exc)

    def _touches(self, pose: np.ndarray, box: tuple[np.ndarray, np.ndarray]) -> bool:
        """Whether the tool at `pose` (7,) has a surface point inside `box` (lo, hi)."""
        lo, hi = box
        T = pose_matrix(pose[:3], pose[3:])
        points = transforms.apply(T, self.tool.points)
        return bool(np.all((points >= lo) & (points <= hi), axis=1).any())

    # ---- observations ---------------------------------------------------------------------------
    def score(self) -> float:
        """Normalized Chamfer decrease from the reset's dough to now (the paper's metric)."""
        return self.chamfers()[0]

    def chamfers(self) -> tuple[float, float, float]:
        """(normalized Chamfer decrease, Chamfer distance to the goal after the reset, and now [m])."""
        from toolgen_sim_bridge.sim.rollout import chamfer_scores

        return chamfer_scores(self.episode.start_particles, self.sim.particles()[0], self.episode.goal_world)

    def camera_views(self, seed: int = 0):
        """The three virtual cameras' views (clouds in their optical frames, nominal extrinsics in the world)."""
        tool_world = pose_matrix(*np.split(self.sim.tool_poses()[0], [3]))
        mesh = self.tool.mesh.transformed(tool_world[:3, :3], tool_world[:3, 3])
        return render_views(self.sim.particles()[0], self.episode.particle_radius_m, mesh, self.config.cameras, seed)


@dataclass(frozen=True)
class BridgeNodeConfig:
    """The bridge node's streams and fault injection (its ROS parameters; the core's are in BridgeConfig)."""

    control_rate_hz: float = 100.0  # arm updates, /clock and joint_states per simulated second
    camera_rate_hz: float = 2.0  # camera clouds per simulated second
    max_real_time_factor: float = 1.0  # never run faster than this many simulated seconds per wall second
    drop_camera: str = ""  # fault: this camera publishes nothing
    cloud_noise_m: float = 0.0  # fault: extra Gaussian noise on every cloud point [m]
    stall_joint_states: bool = False  # fault: joint_states stop (the arm keeps following commands)
    slow_down_s: float = 0.0  # fault: extra wall seconds per simulator update (a slower simulator)
    diverge: bool = False  # fault: the simulation diverges (a kick past its speed limit) at the next tick

    def __post_init__(self):
        check_range("control_rate_hz", self.control_rate_hz, 1.0, 10000.0)
        check_range("camera_rate_hz", self.camera_rate_hz, 0.0, 100.0)
        check_range("max_real_time_factor", self.max_real_time_factor, 0.0, 1000.0, low_inclusive=False)
        check_range("cloud_noise_m", self.cloud_noise_m, 0.0, 0.1)
        check_range("slow_down_s", self.slow_down_s, 0.0, 60.0)
        check_bool("stall_joint_states", self.stall_joint_states)
        check_bool("diverge", self.diverge)
        check_choice("drop_camera", self.drop_camera, ("", "cam0", "cam1", "cam2"))


def rig_description(config: BridgeConfig, base_frame: str = "panda_link0") -> dict:
    """The perception node's rig file for the bridge's cameras (nominal extrinsics, in the base frame)."""
    from toolgen_sim_bridge.sim.cameras import rig_poses

    world_in_base = np.eye(4)
    world_in_base[:3, 3] = config.world_in_base
    cameras = []
    for k, T in enumerate(rig_poses(config.cameras)):
        position, quaternion = pose_vectors(world_in_base @ T)
        cameras.append({"name": f"cam{k}", "topic": f"/cam{k}/points", "frame_id": f"cam{k}",
                        "translation": position, "quaternion": quaternion})  # fmt: skip
    origin = np.asarray(config.world_in_base, dtype=float)
    return {
        "base_frame": base_frame,
        "cameras": cameras,
        # The cameras' box: the start box (a held tool) down to just under the table.
        "workspace": {
            "min": (origin + [*config.start_box_m[0][:2], -0.02]).tolist(),
            "max": (origin + config.start_box_m[1]).tolist(),
        },  # fmt: skip
        "dough_position": origin.tolist(),
    }
