"""`toolgen launch GRAPH`: start the nodes of a graph as separate processes and supervise them.

launch / launch_ros are not installable from wheels, so this is the project's launcher. It
- sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a free ROS_DOMAIN_ID unless the user set them,
- prefixes every output line of a node with its name,
- on Ctrl-C (SIGINT) or SIGTERM stops all nodes (SIGINT, then SIGTERM, then SIGKILL after grace periods),
- when a node crashes (non-zero exit) stops the others and exits with status 1,
- gives the run a folder of its own (printed; kept afterwards): `{run_dir}` in a node's args becomes its path
  (the `sim` graph passes the bridge's rig file to the perception node that way).
Children get PR_SET_PDEATHSIG so they die with the launcher even if it is killed with SIGKILL.
"""

from __future__ import annotations

import ctypes
import importlib
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from toolgen_common.ros_env import localhost_ros_env
from toolgen_common.validation import check_range


@dataclass(frozen=True)
class NodeSpec:
    """One node process: `python -m <module> <args...>`, ROS node renamed to `name`."""

    name: str
    module: str
    args: tuple[str, ...] = ()


@dataclass(frozen=True)
class LaunchConfig:
    nodes: tuple[NodeSpec, ...]
    sigint_grace_s: float = 5.0  # wait after SIGINT before SIGTERM
    sigterm_grace_s: float = 2.0  # wait after SIGTERM before SIGKILL
    extra_env: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        if not self.nodes:
            raise GraphError("a graph needs at least one node")
        check_range("sigint_grace_s", self.sigint_grace_s, 0.0, 600.0)
        check_range("sigterm_grace_s", self.sigterm_grace_s, 0.0, 600.0)


# Graphs known by name. Each capability that adds a node adds it here.
BUILTIN_GRAPHS: dict[str, tuple[NodeSpec, ...]] = {
    "planner": (NodeSpec("planner", "toolgen_planner.node"),),
    "executor": (NodeSpec("executor", "toolgen_executor.node"),),
    "perception": (NodeSpec("perception", "toolgen_perception.node"),),
    "planner_executor": (NodeSpec("planner", "toolgen_planner.node"), NodeSpec("executor", "toolgen_executor.node")),
    "sim_bridge": (NodeSpec("sim_bridge", "toolgen_sim_bridge.bridge.node"),),
    # The whole graph on the simulator: everyone on the bridge's /clock; perception reads the bridge's rig.
    # Four nodes share the CPU with the simulator: cameras at 1 Hz, a fusion every 2 s, one torch thread, and
    # simulated time at most half as fast as wall time, so that a starved executor does not fall behind /clock.
    # In contact the simulator runs at 0.1-0.2 x real time, so 1 Hz simulated camera frames come up to 10 s apart
    # in wall time: perception's camera timeout (wall time) is 15 s here; the bridge renders its cameras one after
    # the other (the third up to 2 s after the first on this CPU), so a set waits up to 3 s for its late clouds.
    "sim": (
        NodeSpec(
            "sim_bridge",
            "toolgen_sim_bridge.bridge.node",
            (
                "--ros-args",
                "-p",
                "rig_out:={run_dir}/rig.yaml",
                "-p",
                "camera_rate_hz:=1.0",
                "-p",
                "max_real_time_factor:=0.5",
            ),
        ),
        NodeSpec(
            "perception",
            "toolgen_perception.node",
            (
                "--ros-args",
                "-p",
                "rig:={run_dir}/rig.yaml",
                "-p",
                "use_sim_time:=true",
                "-p",
                "fuse_rate_hz:=0.5",
                "-p",
                "camera_timeout_s:=15.0",
                "-p",
                "max_wait_s:=3.0",
            ),
        ),
        NodeSpec("planner", "toolgen_planner.node", ("--ros-args", "-p", "use_sim_time:=true", "-p", "threads:=1")),
        # The executor sends each joint sample 0.25 s of simulated time before its stamp; the bridge applies it at
        # the stamp, so a starved executor changes nothing about the motion.
        NodeSpec(
            "executor", "toolgen_executor.node", ("--ros-args", "-p", "use_sim_time:=true", "-p", "send_ahead_s:=0.25")
        ),
    ),
}


class GraphError(ValueError):
    """A graph name or graph file is unknown or malformed."""


def load_graph(graph: str) -> tuple[NodeSpec, ...]:
    """Resolve a built-in graph name or a YAML file `{nodes: [{name, module, args}]}`."""
    if graph in BUILTIN_GRAPHS:
        return BUILTIN_GRAPHS[graph]
    path = Path(graph)
    if path.suffix not in (".yaml", ".yml"):
        raise GraphError(f"unknown graph {graph!r}; built-in graphs: {sorted(BUILTIN_GRAPHS)}, or a .yaml file")
    if not path.is_file():
        raise GraphError(f"graph file {path} does not exist")
    data = yaml.safe_load(path.read_text()) or {}
    entries = data.get("nodes")
    if not isinstance(entries, list) or not entries:
        raise GraphError(f"{path}: expected a non-empty list under 'nodes'")
    nodes = []
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict) or not {"name", "module"} <= entry.keys():
            raise GraphError(f"{path}: node {i} needs 'name' and 'module'")
        args = entry.get("args", [])
        if not isinstance(args, list):
            raise GraphError(f"{path}: node {entry['name']!r}: 'args' must be a list")
        nodes.append(NodeSpec(str(entry["name"]), str(entry["module"]), tuple(str(a) for a in args)))
    names = [n.name for n in nodes]
    if len(set(names)) != len(names):
        raise GraphError(f"{path}: node names must be unique, got {names}")
    return tuple(nodes)


def _die_with_parent() -> None:
    """preexec_fn: own process group, and SIGTERM when the launcher dies."""
    os.setsid()
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class Launcher:
    def __init__(self, config: LaunchConfig, out=None):
        self.config = config
        self.out = out or sys.stdout
        self._print_lock = threading.Lock()
        self._procs: dict[str, subprocess.Popen] = {}
        self._stop_requested = threading.Event()

    def _say(self, name: str, line: str) -> None:
        with self._print_lock:
            self.out.write(f"[{name}] {line.rstrip()}\n")
            self.out.flush()

    def _pump(self, name: str, stream) -> None:
        for raw in iter(stream.readline, b""):
            self._say(name, raw.decode(errors="replace"))
        stream.close()

    def request_stop(self, *_):
        self._stop_requested.set()

    def run(self) -> int:
        """Start every node, supervise, and return the exit status (0 clean, 1 a node crashed)."""
        env, lease = localhost_ros_env()
        env.update(self.config.extra_env)
        env["PYTHONUNBUFFERED"] = "1"
        run_dir = tempfile.mkdtemp(prefix="toolgen-run-")
        self._say(
            "launch",
            f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} "
            f"ROS_AUTOMATIC_DISCOVERY_RANGE={env['ROS_AUTOMATIC_DISCOVERY_RANGE']} "
            f"nodes: {', '.join(n.name for n in self.config.nodes)}; run folder {run_dir}",
        )
        pumps = []
        crashed: list[str] = []
        try:
            for spec in self.config.nodes:
                cmd = [
                    sys.executable,
                    "-m",
                    spec.module,
                    *(arg.replace("{run_dir}", run_dir) for arg in spec.args),
                    "--ros-args",
                    "-r",
                    f"__node:={spec.name}",
                ]
                proc = subprocess.Popen(
                    cmd,
                    env=env,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT,
                    preexec_fn=_die_with_parent,
                )
                self._procs[spec.name] = proc
                self._say("launch", f"started {spec.name} (pid {proc.pid}): python -m {spec.module}")
                pump = threading.Thread(target=self._pump, args=(spec.name, proc.stdout), daemon=True)
                pump.start()
                pumps.append(pump)

            running = dict(self._procs)
            while running and not self._stop_requested.is_set():
                for name, proc in list(running.items()):
                    code = proc.poll()
                    if code is None:
                        continue
                    del running[name]
                    if code != 0:
                        crashed.append(name)
                        self._say("launch", f"{name} crashed with exit status {code}; stopping the graph")
                        self._stop_requested.set()
                    else:
                        self._say("launch", f"{name} exited normally")
                time.sleep(0.05)
            if self._stop_requested.is_set() and not crashed:
                self._say("launch", "stop requested; shutting down all nodes")
        finally:
            self._shutdown(crashed)
            for pump in pumps:
                pump.join(timeout=1.0)
            if lease is not None:
                lease.release()
        return 1 if crashed else 0

    def _shutdown(self, crashed: list[str]) -> None:
        alive = lambda: [p for p in self._procs.values() if p.poll() is None]  # noqa: E731
        for sig, grace in (
            (signal.SIGINT, self.config.sigint_grace_s),
            (signal.SIGTERM, self.config.sigterm_grace_s),
        ):
            for proc in alive():
                try:
                    os.killpg(proc.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + grace
            while alive() and time.monotonic() < deadline:
                time.sleep(0.05)
        for proc in alive():
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)  # SIGKILL cannot be ignored; only the reaping is waited for
        for name, proc in self._procs.items():
            if name not in crashed and proc.returncode not in (0, None):
                self._say("launch", f"{name} ended with status {proc.returncode} during shutdown")


def run_node_module(module: str, program: str, argv: list[str]) -> int:
    """Run the `main(argv)` of node module `module` in this process, found by name (how the CLI starts a one-off
    node such as the cloud publisher without importing node modules). `program` is its name in messages."""
    importlib.import_module(module).main([program, *argv])
    return 0


def launch(graph: str) -> int:
    """Entry point of `toolgen launch`: run until Ctrl-C, SIGTERM or a crash."""
    launcher = Launcher(LaunchConfig(nodes=load_graph(graph)))
    signal.signal(signal.SIGINT, launcher.request_stop)
    signal.signal(signal.SIGTERM, launcher.request_stop)
    return launcher.run()
