"""The deployment image (`make image`) is built here (or reused when its inputs did not change) and, inside it, as
its non-root user: `toolgen --help` runs, and the planner graph answers a `toolgen plan` request over loopback DDS.
Slow: a cold build takes ~15 min on this machine, a reused image seconds; the request ~1 min."""

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from toolgen_common.ros_env import lease_free_domain

ROOT = Path(__file__).resolve().parents[1]
IMAGE = "localhost/toolgen:jazzy-test"

# Inside the image: the planner graph in the background, a plan request for the shipped Roll example, its answer.
PLAN_IN_IMAGE = """
set -u
id -u
toolgen --help > /dev/null && echo HELP_OK
toolgen launch planner > /tmp/planner.log 2>&1 &
cd /opt/toolgen/data/examples
for attempt in 1 2 3; do
  if toolgen plan --observation roll_observation.npy --goal roll_goal.npy --tool roll_tool.npy --timeout 120 \\
      --out /tmp/plan.json > /dev/null 2> /tmp/plan.err; then break; fi
done
echo PLAN_JSON; cat /tmp/plan.json 2>/dev/null || { cat /tmp/plan.err; tail -20 /tmp/planner.log; }
kill %1; wait
"""


def buildah(*args, timeout=600, check=True):
    return subprocess.run(["buildah", *args], capture_output=True, text=True, timeout=timeout, check=check)


@pytest.mark.slow
def test_the_image_builds_and_its_planner_answers_a_request():
    if shutil.which("docker") and subprocess.run(["docker", "info"], capture_output=True).returncode == 0:
        pytest.skip("a Docker engine runs here: this test drives buildah (see README for docker run)")
    started = time.monotonic()
    built = subprocess.run(["bash", "scripts/build_image.sh"], cwd=ROOT, capture_output=True, text=True,
                           timeout=3600, env={**os.environ, "TOOLGEN_IMAGE": IMAGE})  # fmt: skip
    assert built.returncode == 0, built.stderr[-3000:]
    report = json.loads(built.stdout.strip().splitlines()[-1])
    assert report["image"] == IMAGE and report["size_mb"] > 0
    build_s = time.monotonic() - started

    env = {**os.environ, "CONTAINERS_CONF": os.environ.get("CONTAINERS_CONF", str(ROOT / ".cache/containers.conf"))}
    container = subprocess.run(["buildah", "from", "--pull=never", IMAGE], capture_output=True, text=True, env=env,
                               check=True).stdout.strip()  # fmt: skip
    try:
        with lease_free_domain() as lease:
            ros = ["--env", "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST", "--env", f"ROS_DOMAIN_ID={lease.domain_id}"]
            t0 = time.monotonic()
            run = subprocess.run(["buildah", "run", "--isolation", "chroot", *ros, container, "--", "bash", "-c",
                                  PLAN_IN_IMAGE], capture_output=True, text=True, timeout=600, env=env)  # fmt: skip
            request_s = time.monotonic() - t0
    finally:
        subprocess.run(["buildah", "rm", container], capture_output=True, env=env)
    out = run.stdout
    assert out.splitlines()[0] == "1000", out  # the image's own user, not root
    assert "HELP_OK" in out
    plan = json.loads(out.split("PLAN_JSON", 1)[1])
    assert plan["success"], plan
    assert len(plan["tool_poses"]) == 51
    print(json.dumps({"build_or_reuse_s": round(build_s, 1), "in_image_request_s": round(request_s, 1),
                      "size_mb": report["size_mb"], "plan_timings_s": plan["timings_s"]}))  # fmt: skip


def test_the_compose_file_runs_each_node_on_the_host_network_on_loopback_by_default():
    import importlib.util
    import re

    import yaml

    from toolgen_perception.rig import load_rig

    text = (ROOT / "docker" / "compose.yaml").read_text()
    services = yaml.safe_load(text)["services"]
    assert set(services) == {"planner", "executor", "perception"}
    for name, service in services.items():
        assert service["network_mode"] == "host" and service["ipc"] == "host", name
        assert service["restart"] == "unless-stopped", name
        assert service["environment"]["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
        module = service["entrypoint"][-1]
        assert importlib.util.find_spec(module) is not None, f"{name}: no module {module}"
    rig = re.search(r"\$\{TOOLGEN_RIG:-(\S+)\}:", text).group(1)
    assert len(load_rig(ROOT / "docker" / rig).cameras) == 3  # the default rig file exists and loads
    dockerfile = (ROOT / "docker" / "Dockerfile").read_text()
    assert "FROM debian:bookworm-slim" in dockerfile and "USER toolgen" in dockerfile
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert {".venv", "datasets", "runs", "results", "out"} <= set(ignored)
