"""`toolgen bench perception-node`: the perception node process under camera streams over loopback DDS.

Three publishers stream the synthetic scene's clouds (320 x 288 depth images, ~0.9 MB per cloud) with
fresh stamps and independent phases. Phases: 30/30/30 Hz, 30/15/5 Hz, and 30/30 Hz with the third camera
sending a 5M-point cloud inside the workspace once a second. Per phase: fusions per second, the cameras
each fusion used, fusion times, and the longest gap between two perception_status messages.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np

PHASES = (
    ("30_30_30_hz", (30.0, 30.0, 30.0), None),
    ("30_15_5_hz", (30.0, 15.0, 5.0), None),
    ("5M_points_on_cam2_at_1_hz", (30.0, 30.0, 1.0), 5_000_000),
)


def _camera_thread(publisher, message, rate_hz, clock, stop, phase_offset):
    period, next_at = 1.0 / rate_hz, time.monotonic() + phase_offset
    while not stop.is_set():
        delay = next_at - time.monotonic()
        if delay > 0:
            stop.wait(delay)
        message.header.stamp = clock.now().to_msg()
        publisher.publish(message)
        next_at += period


def run_benchmark(phase_s: float = 10.0, seed: int = 0) -> dict:
    import os

    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    from toolgen_common.pointcloud2 import numpy_to_cloud
    from toolgen_common.ros_env import localhost_ros_env
    from toolgen_common.ros_spin import BackgroundNode
    from toolgen_perception.synthetic import make_scene

    env, lease = localhost_ros_env()
    os.environ.update(env)
    scene = make_scene(seed, width=320, height=288, focal=252.0)
    folder = Path(tempfile.mkdtemp(prefix="toolgen-bench-perception-"))
    (folder / "rig.yaml").write_text(scene.rig.to_yaml())
    node = subprocess.Popen(
        [sys.executable, "-m", "toolgen_perception.node", "--ros-args", "-p", f"rig:={folder / 'rig.yaml'}"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    spinner = BackgroundNode("bench_cameras")
    client = spinner.node
    qos = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
    publishers = [client.create_publisher(PointCloud2, c.topic, qos) for c in scene.rig.cameras]
    statuses = []  # (receive time, status)
    client.create_subscription(
        DiagnosticStatus, "perception_status", lambda s: statuses.append((time.monotonic(), s)), 100
    )
    spinner.start()
    rng = np.random.default_rng(seed)
    report: dict = {"benchmark": "perception-node", "phase_s": phase_s}
    report["points_per_camera"] = [len(c) for c in scene.clouds]
    try:
        deadline = time.monotonic() + 60
        while not statuses and time.monotonic() < deadline:  # node up and discovered
            time.sleep(0.1)
        for name, rates, big_points in PHASES:
            messages = [numpy_to_cloud(c, f"cam{k}") for k, c in enumerate(scene.clouds)]
            if big_points:
                base = np.repeat(scene.clouds[2], -(-big_points // len(scene.clouds[2])), axis=0)[:big_points]
                messages[2] = numpy_to_cloud(base + rng.normal(scale=0.001, size=base.shape).astype(np.float32), "cam2")
            print(f"[bench] {name}: {phase_s:g} s...", file=sys.stderr, flush=True)
            stop = threading.Event()
            threads = [
                threading.Thread(
                    target=_camera_thread,
                    args=(publishers[k], messages[k], rates[k], client.get_clock(), stop, rng.uniform(0, 1 / rates[k])),
                    daemon=True,
                )
                for k in range(3)
            ]
            start = time.monotonic()
            for thread in threads:
                thread.start()
            time.sleep(phase_s)
            stop.set()
            for thread in threads:
                thread.join(10.0)  # each publishes until `stop`, at most one period more
            end = time.monotonic()
            window = [(t, s) for t, s in statuses if start + 2.0 <= t <= end]  # after a 2 s start-up
            fusions = [dict((kv.key, kv.value) for kv in s.values) for _, s in window if s.values]
            times = [t for t, _ in window]
            fusion_s = [float(f["fusion_s"]) for f in fusions]
            report[name] = {
                "rates_hz": rates,
                "fusions_per_s": round(len(fusions) / (end - start - 2.0), 2),
                "cameras_used": dict(Counter(f["cameras_used"] for f in fusions)),
                "fusion_s_median": round(statistics.median(fusion_s), 3) if fusion_s else None,
                "fusion_s_max": round(max(fusion_s), 3) if fusion_s else None,
                "status_per_s": round(len(window) / (end - start - 2.0), 2),
                "status_max_gap_s": round(max(np.diff([start + 2.0, *times, end])), 2),
                "levels": dict(Counter({0: "OK", 1: "WARN", 2: "ERROR"}[s.level[0]] for _, s in window)),
            }
            print(f"[bench] {report[name]}", file=sys.stderr, flush=True)
            time.sleep(2.5)  # let the cameras go stale before the next phase
    finally:
        node.terminate()
        node.wait(timeout=20)
        spinner.close()
        if lease is not None:
            lease.release()
    return report
