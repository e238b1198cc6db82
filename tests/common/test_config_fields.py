"""Every field of every config class is validated: a wrong type, NaN, inf or a string where a number belongs
raises ConfigError naming the field. New config classes join the sweep by being listed in CONFIGS (a test
fails when a `*Config` class of src/ is missing from it)."""

import ast
import dataclasses
import importlib
import math
from pathlib import Path

import pytest

from toolgen_common.validation import ConfigError

SRC = Path(__file__).resolve().parents[2] / "src"
# class -> keyword arguments for a valid instance (most need none)
CONFIGS = {
    "toolgen_perception.config:FusionConfig": {},
    "toolgen_perception.config:StreamConfig": {},
    "toolgen_executor.config:SmoothingConfig": {},
    "toolgen_executor.config:IKConfig": {},
    "toolgen_executor.config:ExecutorConfig": {},
    "toolgen_planner.config:PoseOptConfig": {},
    "toolgen_planner.config:PlannerConfig": {},
    "toolgen_eval.config:EvalConfig": {},
    "toolgen_model.config:ModelConfig": {},
    "toolgen_model.config:BaselineConfig": {},
    "toolgen_model.config:TrainConfig": {},
    "toolgen_sim_bridge.sim.config:MaterialConfig": {},
    "toolgen_sim_bridge.sim.config:SimConfig": None,  # built by sim_config("cpu")
    "toolgen_sim_bridge.sim.config:TrajOptConfig": {},
    "toolgen_sim_bridge.sim.cameras:CameraRigConfig": {},
    "toolgen_sim_bridge.bridge.arm:ArmConfig": {},
    "toolgen_sim_bridge.bridge.core:BridgeConfig": {},
    "toolgen_sim_bridge.bridge.core:BridgeNodeConfig": {},
    "toolgen_app.run_task:RunTaskConfig": {"task": "roll"},
}
# Fields that hold free text (paths, names) or an optional number (None: unset), where a string or None is valid.
FREE = {"weights", "tool", "tool_mesh", "out", "rig", "name", "mesh_scale", "mesh_longest_side_m", "profile_name"}


def instance(spec: str):
    module, name = spec.split(":")
    if CONFIGS[spec] is None:
        from toolgen_sim_bridge.sim.config import sim_config

        return sim_config("cpu")
    return getattr(importlib.import_module(module), name)(**CONFIGS[spec])


def wrong_values(value) -> list:
    if isinstance(value, bool):
        return ["yes", 1]
    if isinstance(value, int):
        return [math.nan, "3", 1.5]
    if isinstance(value, float):
        return [math.nan, math.inf, "3"]
    if isinstance(value, str):
        return [3]
    if isinstance(value, tuple | list):
        return ["x", None]
    return [None]


def test_every_config_class_of_the_source_is_swept():
    found = set()
    for path in SRC.rglob("*.py"):
        module = ".".join(path.relative_to(SRC).with_suffix("").parts)
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.ClassDef) and node.name.endswith("Config") and not node.name.startswith("_"):
                found.add(f"{module}:{node.name}")
    assert found - set(CONFIGS) <= {"toolgen_common.launcher:LaunchConfig"}  # a graph file's, checked by the launcher
    assert set(CONFIGS) <= found


@pytest.mark.parametrize("spec", sorted(CONFIGS))
def test_a_wrong_value_in_any_field_raises_config_error_naming_the_field(spec):
    base = instance(spec)
    problems = []
    for field in dataclasses.fields(base):
        if not field.init or field.name in FREE:
            continue
        for wrong in wrong_values(getattr(base, field.name)):
            try:
                dataclasses.replace(base, **{field.name: wrong})
                problems.append(f"{field.name}={wrong!r} accepted")
            except ConfigError as error:
                if field.name not in str(error):
                    problems.append(f"{field.name}={wrong!r}: the error does not name it: {error}")
            except Exception as error:  # noqa: BLE001 - collected: any other exception is a finding
                problems.append(f"{field.name}={wrong!r}: {type(error).__name__} instead of ConfigError: {error}")
    assert not problems, problems
