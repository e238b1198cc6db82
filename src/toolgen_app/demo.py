"""`make demo` / `toolgen demo`: run the most complete real pipeline that exists, and say what it ran.

Now:
1. the planner graph is started by the launcher in its own processes (loopback DDS, private domain), a
   planning request with the dough, goal and tool clouds of a held-out Cut demo (data/examples) goes over DDS
   to /plan_tool_trajectory, where ToolGen (the shipped weights) plans it, and a corrupted request shows the
   validation path;
2. sequential pose optimisation (the non-learned half of ToolGen) aligns a tool to a synthetic generated
   trajectory whose true poses are known, and the demo prints the pose errors and the timings;
3. the executor pipeline (Panda IK, Ruckig smoothing, dense limit checks) plans a reachable 51-waypoint
   tool sweep and plots it against the limits;
4. the perception pipeline fuses three ray-cast depth-camera clouds of a known scene into the dough cloud;
5. the dough simulator executes ToolGen's plan (the simulator's plan execution) and scores it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from toolgen_common.cloud_io import save_cloud
from toolgen_common.ros_env import localhost_ros_env
from toolgen_planner.bench_plan import load_example

DEMO_TASK, DEMO_SEED = "cut", 9  # data/examples/cut_* come from the held-out demo of seed 9


def align_known_problem(out: Path) -> dict:
    """Run the fast pose optimiser where the answer is known and report how close it got."""
    from toolgen_planner.alignment_problems import make_problem
    from toolgen_planner.pose_optimisation import align_tool

    problem = make_problem(seed=0, shape="spatula")
    result = align_tool(problem.tool, problem.observation, problem.generated, lambda_collision=0.0)
    np.save(out / "alignment_poses.npy", result.tool_poses)
    position_mm = np.linalg.norm(result.tool_poses[:, :3, 3] - problem.true_poses[:, :3, 3], axis=1) * 1000
    relative = np.einsum("tji,tjk->tik", result.tool_poses[:, :3, :3], problem.true_poses[:, :3, :3])
    angle_deg = np.degrees(np.arccos(np.clip((np.trace(relative, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    return {
        "horizon": len(result.delta_poses),
        "total_s": result.timings["total_s"],
        "reset_cost": result.reset_cost,
        "delta_cost": result.delta_cost,
        "max_position_error_mm": float(position_mm.max()),
        "max_rotation_error_deg": float(angle_deg.max()),
    }


def plan_tool_sweep(out: Path) -> dict:
    """Offline executor run on a reachable tool sweep near the ready pose; writes executor.png."""
    from toolgen_common.panda import Q_READY
    from toolgen_executor.offline import demo_tool_path, plot_plan, summary
    from toolgen_executor.planning import TrajectoryPlanner

    planner = TrajectoryPlanner()
    plan = planner.plan(*demo_tool_path(planner), Q_READY)
    plot_plan(plan, out / "executor.png")
    return summary(plan)


def perceive_synthetic_scene(out: Path) -> dict:
    """The perception pipeline on a ray-cast three-camera scene with known geometry."""
    from toolgen_perception.offline import perceive_files, write_synthetic_inputs
    from toolgen_perception.synthetic import dough_volume

    folder = out / "perception"
    clouds = write_synthetic_inputs(folder)
    report = perceive_files(clouds, folder / "rig.yaml", folder / "dough.ply", folder / "tool.ply")
    report["true_dough_volume_cm3"] = dough_volume() * 1e6
    return report


def simulate_plan(out: Path, poses: np.ndarray) -> dict:
    """The dough simulator (cpu profile) executes ToolGen's plan for the example scene (its tool parked at the
    scene's random pose, teleported to T_0, bounded tracking of every waypoint), rendered."""
    from toolgen_sim_bridge.config import sim_config
    from toolgen_sim_bridge.library import load_library_tool, training_tool
    from toolgen_sim_bridge.render import VIEW_ELEVATION_DEG, render_summary, tool_cloud_world
    from toolgen_sim_bridge.rollout import run_rollout
    from toolgen_sim_bridge.runtime import init_taichi
    from toolgen_sim_bridge.tasks import task_config

    init_taichi("cpu")
    tool = load_library_tool(training_tool(DEMO_TASK).name)
    result = run_rollout(task_config(sim_config("cpu"), DEMO_TASK), DEMO_TASK, tool, seed=DEMO_SEED,
                         random_initial_pose=True, plan=poses)  # fmt: skip
    clouds = [tool_cloud_world(tool.points, pose) for pose in result.tool_poses[[0, -1]]]
    render_summary(out / f"sim_{DEMO_TASK}.png", result.frames[0], result.goal, result.frames[-1], *clouds,
                   title=f"{DEMO_TASK} / {tool.name} (ToolGen plan)  NCD {result.normalized_chamfer_decrease:.2f}",
                   elevation=VIEW_ELEVATION_DEG[DEMO_TASK])  # fmt: skip
    return result.summary()


def poses_of(answer: dict) -> np.ndarray:
    from toolgen_common.poses import pose_matrix

    return np.stack([pose_matrix(p["position"], p["orientation_xyzw"]) for p in answer["tool_poses"]])


def run_demo(out_dir: str = "out/demo") -> int:
    from toolgen_planner.client import PlanRequestSpec, build_request, call_plan_service, response_summary

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    problem = load_example(DEMO_TASK)
    for name, points in problem.items():
        save_cloud(out / f"{name}.npy", points)

    env, lease = localhost_ros_env()
    os.environ.update(env)
    print(f"[demo] ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} discovery={env['ROS_AUTOMATIC_DISCOVERY_RANGE']}")
    print("[demo] step 1: `toolgen launch planner` (planner node in its own process)")
    launcher = subprocess.Popen([sys.executable, "-m", "toolgen_app.cli", "launch", "planner"], env=env)
    results = {}
    try:
        spec = PlanRequestSpec(task=DEMO_TASK, **problem)
        t0 = time.perf_counter()
        print(f"[demo] step 2: ToolGen request over DDS (dough, goal and knife of a held-out {DEMO_TASK} demo)")
        results["valid_request"] = response_summary(call_plan_service(build_request(spec), wait_for_server_s=30))
        results["valid_request"]["round_trip_s"] = time.perf_counter() - t0
        print("[demo] step 3: request with a NaN in the observation (validation path)")
        request = build_request(spec)
        # numpy_to_cloud refuses NaN, so corrupt the encoded bytes the way a faulty driver would.
        raw = np.frombuffer(bytes(request.observation.data), dtype=np.float32).copy()
        raw[7 * 3 + 2] = np.nan
        request.observation.data = raw.tobytes()
        results["nan_request"] = response_summary(call_plan_service(request))
    finally:
        launcher.send_signal(signal.SIGINT)
        launcher_status = launcher.wait(timeout=20)
        if lease is not None:
            lease.release()

    print("[demo] step 4: sequential pose optimisation on a synthetic generated trajectory (known poses)")
    results["alignment"] = align_known_problem(out)
    print("[demo] step 5: executor dry run: Panda IK + Ruckig smoothing + limit checks of a 51-waypoint tool sweep")
    results["executor"] = plan_tool_sweep(out)
    print("[demo] step 6: perception: three ray-cast depth-camera clouds (perturbed calibration) -> dough cloud")
    results["perception"] = perceive_synthetic_scene(out)
    print(f"[demo] step 7: dough simulator: ToolGen's plan executed on the {DEMO_TASK} scene (Taichi MPM, cpu)")
    if results["valid_request"]["success"]:
        results["simulator"] = simulate_plan(out, poses_of(results["valid_request"]))
    (out / "responses.json").write_text(json.dumps(results, indent=2) + "\n")
    valid, nan = results["valid_request"], results["nan_request"]
    print("\n[demo] what ran: setup, the launcher, a real planner node process, two service calls over DDS,")
    print("[demo]           the fast sequential pose optimiser on a problem with a known answer, and the")
    print("[demo]           executor pipeline (IK, smoothing, checks), the perception pipeline offline and")
    print("[demo]           ToolGen's plan executed in the dough simulator")
    print(f"[demo] valid request  -> {valid['error_name']}: {valid['message']}")
    print(f"[demo]                   round trip {valid['round_trip_s']:.2f} s (includes DDS discovery)")
    print(f"[demo] NaN request    -> {nan['error_name']}: {nan['message']}")
    print(f"[demo] launcher exit status after Ctrl-C: {launcher_status}")
    a = results["alignment"]
    print(
        f"[demo] pose optimisation (fast, H={a['horizon']}): {a['total_s']:.2f} s, worst pose error "
        f"{a['max_position_error_mm']:.2f} mm / {a['max_rotation_error_deg']:.2f} deg over {a['horizon'] + 1} poses"
    )
    print("[demo]   (lambda_r = 0.1 trades exact rotation tracking for smaller motions, as in the paper;")
    print("[demo]    the time includes first-call warm-up)")
    e, et = results["executor"], results["executor"]["timings_s"]
    print(
        f"[demo] executor dry run: IK {et['ik_s']:.2f} s + smoothing {et['smoothing_s']:.3f} s, "
        f"{e['duration_s']:.1f} s of motion, worst limit ratio {e['worst_limit_ratio']:.3f} (<= 1 is within limits)"
    )
    pr = results["perception"]
    corrections = ", ".join(f"{k} {v['translation_mm']:.1f} mm" for k, v in pr["icp_correction"].items())
    print(
        f"[demo] perception: {pr['timings_s']['total_s']:.2f} s, ICP corrections {corrections}; dough "
        f"{pr['dough_volume_cm3']:.1f} cm3 (true {pr['true_dough_volume_cm3']:.1f}), tool {pr['tool_points']} points"
    )
    sim = results.get("simulator")
    if sim:
        print(
            f"[demo] simulator: ToolGen's plan, {sim['steps']} steps, {sim['sim']['n_particles']} particles, "
            f"{sim['wall_s']:.1f} s; normalized Chamfer decrease {sim['normalized_chamfer_decrease']:.2f}"
        )
    print("[demo] not run yet: the sim-bridge node (the closed loop: cameras -> plan -> arm -> dough in one graph)")
    print(f"[demo] files: {out}/observation.npy goal.npy tool.npy responses.json alignment_poses.npy executor.png,")
    print(f"[demo]        {out}/perception/ (camera clouds, rig.yaml, dough.ply, tool.ply), {out}/sim_{DEMO_TASK}.png")
    ok = launcher_status == 0 and nan["error_name"] == "NAN_IN_CLOUD" and valid["success"] and sim
    return 0 if ok else 1
