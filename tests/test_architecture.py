"""The dependency direction of the code base, checked from every module's imports (all of them, also those
inside functions): common <- roles <- application.

- toolgen_common imports no other toolgen package;
- a role imports common and nothing above it; the simulator never imports the planner (nor the model or the
  evaluation); the model imports only common;
- only the application imports the evaluation; nothing imports the application;
- no module imports a node module (`node.py`, `*_node.py`): the launcher starts them by name;
- pure cores import neither rclpy nor message packages, not even through a ROS adapter module (PointCloud2
  conversion, the client): only nodes, the named adapters, the command-line modules and the application do.
"""

import ast
import re
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
COMMON = "toolgen_common"
APP = "toolgen_app"
EVAL = "toolgen_eval"
MODEL = "toolgen_model"
ROLES = {"toolgen_perception", "toolgen_planner", "toolgen_executor", "toolgen_sim_bridge", MODEL, EVAL}
# What each package may import besides itself and common.
ALLOWED = {
    COMMON: set(),
    "toolgen_perception": set(),
    "toolgen_executor": set(),
    "toolgen_sim_bridge": set(),
    MODEL: set(),
    "toolgen_planner": {MODEL},
    EVAL: {MODEL, "toolgen_planner", "toolgen_sim_bridge"},
    APP: ROLES,
}
ROS_PACKAGES = {
    "rclpy", "sensor_msgs", "geometry_msgs", "std_msgs", "builtin_interfaces", "trajectory_msgs",
    "diagnostic_msgs", "rosgraph_msgs", "toolgen_interfaces", "rosbag2_py",
}  # fmt: skip
# Modules that are ROS adapters without being nodes: message conversion, the node runner, bags, the client.
ROS_ADAPTERS = {
    "toolgen_common.pointcloud2",
    "toolgen_common.ros_conversions",
    "toolgen_common.node_main",
    "toolgen_common.ros_spin",
    "toolgen_perception.bags",
    "toolgen_planner.client",
    "toolgen_planner.bench_service",  # starts a planner node process and calls it
    "toolgen_perception.bench_streams",  # starts a perception node process and streams clouds to it
}


def module_name(path: Path) -> str:
    parts = path.relative_to(SRC).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(name: str, path: Path) -> set[str]:
    """Every module named by an import statement anywhere in the file (absolute names)."""
    names = set()
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against the module's package
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            names.add(base)
            names |= {f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES}  # `from pkg import node`
    return names


def is_node_module(name: str) -> bool:
    leaf = name.rsplit(".", 1)[-1]
    return leaf == "node" or leaf.endswith("_node")


def is_pure_core(name: str) -> bool:
    """Everything but nodes, ROS adapters and command-line modules (which may call a client)."""
    return not (is_node_module(name) or name in ROS_ADAPTERS or name.endswith(".cli") or name.startswith(APP))


MODULES = {module_name(p): p for p in sorted(SRC.glob("toolgen_*/**/*.py"))}


def violations() -> list[str]:
    found = []
    for name, path in MODULES.items():
        package = name.split(".")[0]
        for imported in sorted(imports_of(name, path)):
            top = imported.split(".")[0]
            if top.startswith("toolgen_") and top != "toolgen_interfaces" and top not in (package, COMMON):
                if top not in ALLOWED.get(package, set()):
                    found.append(f"{name} imports {imported} ({package} may not depend on {top})")
            if imported in MODULES and is_node_module(imported) and imported != name:
                found.append(f"{name} imports the node module {imported} (start nodes by name)")
            if is_pure_core(name) and (top in ROS_PACKAGES or imported in ROS_ADAPTERS):
                found.append(f"{name} imports {imported}: a pure core must not import ROS")
    return found


def test_the_source_tree_has_the_packages_the_rules_name():
    packages = {name.split(".")[0] for name in MODULES}
    assert {COMMON, APP, "toolgen_perception", "toolgen_planner", "toolgen_executor", "toolgen_sim_bridge"} <= packages
    assert not packages - set(ALLOWED), f"a new package needs a rule here: {packages - set(ALLOWED)}"
    assert len(MODULES) > 40  # the glob found the tree


def test_no_forbidden_import_arrows():
    assert violations() == []


@pytest.mark.parametrize(
    "source, module, expected",
    [
        ("from toolgen_planner.geometry import chamfer\n", "toolgen_sim_bridge.sim.rollout", "may not depend"),
        ("import toolgen_executor.kinematics\n", COMMON + ".cli_support", "may not depend"),
        ("from toolgen_app import cli\n", "toolgen_planner.cli", "may not depend"),
        ("def f():\n    from toolgen_planner.node import main\n", "toolgen_planner.client", "node module"),
        ("from toolgen_perception import node\n", "toolgen_perception.offline", "node module"),
        ("from sensor_msgs.msg import PointCloud2\n", "toolgen_perception.fusion", "must not import ROS"),
        ("from toolgen_common.pointcloud2 import numpy_to_cloud\n", "toolgen_common.cloud_io", "must not import ROS"),
    ],
)
def test_the_checker_catches_each_kind_of_arrow(tmp_path, monkeypatch, source, module, expected):
    """Plant one forbidden import in a stand-in for a module and check that it is reported."""
    path = tmp_path / "planted.py"
    path.write_text(source)
    monkeypatch.setitem(MODULES, module, path)
    assert any(v.startswith(module) and expected in v for v in violations()), violations()


# ---- each package's docstring says what it holds and what it may import -------------------------------------
def package_doc(package: str) -> str:
    return ast.get_docstring(ast.parse((SRC / package / "__init__.py").read_text())) or ""


def stated_modules(doc: str) -> list[str]:
    """The `name` of every bullet under "Modules:" (dotted for subpackages: `sim.mpm`)."""
    block = doc.split("Modules:", 1)[1].split("\n\n", 1)[0] if "Modules:" in doc else ""
    return [m.group(1) for m in re.finditer(r"^- `([\w.]+)`", block, flags=re.MULTILINE)]


def stated_rules(doc: str) -> tuple[set[str], set[str] | None]:
    """(toolgen packages the "Imports:" clause names, modules its "ROS:" clause allows; None = any module)."""
    imports = re.search(r"^Imports: (.*?)(?=ROS:|\Z)", doc, flags=re.MULTILINE | re.DOTALL)
    ros = re.search(r"(?:^|\.\s)ROS: (.*?)(?:\n\n|\Z)", doc, flags=re.MULTILINE | re.DOTALL)
    assert imports and ros, "the docstring needs an 'Imports:' and a 'ROS:' clause"
    packages = set(re.findall(r"toolgen_\w+", imports.group(1)))
    if "every toolgen package" in imports.group(1):
        packages |= ALLOWED[APP] | {COMMON}
    ros_text = ros.group(1)
    if ros_text.startswith("any module"):
        return packages, None
    return packages, set(re.findall(r"`([\w.]+)`", ros_text)) | ({"*nodes*"} if "the nodes" in ros_text else set())


def package_modules(package: str) -> set[str]:
    return {name[len(package) + 1 :] for name in MODULES if name.startswith(package + ".")}


def docstring_problems(package: str) -> list[str]:
    doc, found = package_doc(package), []
    if not doc:
        return [f"{package} has no docstring"]
    named, actual = stated_modules(doc), package_modules(package)
    leaves = {m for m in actual if not any(other.startswith(m + ".") for other in actual)}  # not subpackages
    found += [f"{package}'s docstring names `{m}`, which does not exist" for m in named if m not in actual]
    found += [f"{package}'s docstring does not name its module `{m}`" for m in sorted(leaves - set(named))]
    packages, ros_allowed = stated_rules(doc)
    if not packages <= ALLOWED[package] | {COMMON}:
        found.append(f"{package}'s docstring allows {sorted(packages - ALLOWED[package] - {COMMON})}, the rules do not")
    for module in sorted(actual):
        name = f"{package}.{module}"
        uses_ros = False
        for imported in imports_of(name, MODULES[name]):
            top = imported.split(".")[0]
            if top.startswith("toolgen_") and top not in (package, "toolgen_interfaces") and top not in packages:
                found.append(f"{name} imports {top}, which {package}'s docstring does not allow")
            uses_ros |= top in ROS_PACKAGES or imported in ROS_ADAPTERS
        allowed = ros_allowed is None or module in ros_allowed or ("*nodes*" in ros_allowed and is_node_module(name))
        if uses_ros and not allowed:
            found.append(f"{name} imports ROS, which {package}'s docstring does not allow")
        if ros_allowed is not None and module in ros_allowed and is_pure_core(name):
            found.append(f"{package}'s docstring lets `{module}` import ROS, which the architecture rules do not")
    return found


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_each_package_docstring_names_its_modules_and_states_rules_that_hold(package):
    assert docstring_problems(package) == []


def test_the_docstring_check_catches_a_module_that_does_not_exist_and_one_left_out(monkeypatch):
    doc = package_doc("toolgen_executor")
    monkeypatch.setattr(
        sys.modules[__name__],
        "package_doc",
        lambda package: doc.replace("- `node`", "- `no_such_module`: gone.\n- `node`"),
    )
    assert any("`no_such_module`, which does not exist" in p for p in docstring_problems("toolgen_executor"))
    monkeypatch.setattr(sys.modules[__name__], "package_doc", lambda package: doc.replace("- `safety`", "- safety"))
    assert any("does not name its module `safety`" in p for p in docstring_problems("toolgen_executor"))
    ros_doc = doc.replace("ROS: only `node` and `cli`.", "ROS: only `cli`.")
    monkeypatch.setattr(sys.modules[__name__], "package_doc", lambda package: ros_doc)
    assert any("toolgen_executor.node imports ROS" in p for p in docstring_problems("toolgen_executor"))


def test_the_simulator_subpackage_imports_neither_the_demonstrations_nor_the_bridge():
    sim = [name for name in MODULES if name.startswith("toolgen_sim_bridge.sim.")]
    assert len(sim) >= 10
    arrows = [
        f"{name} imports {imported}"
        for name in sim
        for imported in imports_of(name, MODULES[name])
        if imported.startswith(("toolgen_sim_bridge.demos", "toolgen_sim_bridge.bridge"))
    ]
    assert not arrows
