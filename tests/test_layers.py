"""The import layers of docs/architecture.md, read from the source: which room may import which.

The node and the drivers run without torch: they import only the model's numpy runtime and its data I/O. The
command line (node/cli/: its main and the groups of the training and evaluation commands) is the one place that
wires every room together, so those modules are exempt. Hardware libraries stay in their own driver. No module
imports itself back through others.
"""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("model", "node", "drivers")
COMPOSITION_ROOT = {"skelcast.node.cli", "skelcast.node.cli.training", "skelcast.node.cli.evaluation"}
LOWER_ROOMS = ("skelcast.model.runtime", "skelcast.model.data")
TORCH_LIBRARIES = ("torch", "onnx", "onnxscript")
HARDWARE = {"depthai": "skelcast.drivers.depthai_pose", "serial": "skelcast.drivers.serial_bridge"}


def modules():
    """{dotted name: path} of every module of the three packages."""
    found = {}
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            parts = path.relative_to(REPO).with_suffix("").parts
            name = ".".join(("skelcast", *parts))
            found[name.removesuffix(".__init__")] = path
    return found


def imports(path):
    """Every module name an import statement of the file names, at any depth (lazy imports count)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


MODULES = modules()
IMPORTS = {name: imports(path) for name, path in MODULES.items()}


def within(name, prefixes):
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def skelcast_imports(name):
    return {i for i in IMPORTS[name] if i in MODULES and i != name and not i.startswith(name + ".")}


@pytest.mark.parametrize("name", sorted(n for n in MODULES if within(n, ("skelcast.node", "skelcast.drivers"))
                                        and n not in COMPOSITION_ROOT))
def test_the_node_and_the_drivers_use_only_the_models_runtime_and_data(name):
    model = {i for i in skelcast_imports(name) if within(i, ("skelcast.model",)) and i != "skelcast.model"}
    assert all(within(i, LOWER_ROOMS) for i in model), sorted(i for i in model if not within(i, LOWER_ROOMS))
    assert not any(within(i, TORCH_LIBRARIES) for i in IMPORTS[name])


@pytest.mark.parametrize("name", sorted(n for n in MODULES if within(n, LOWER_ROOMS)))
def test_the_runtime_and_data_rooms_need_no_torch_and_no_higher_room(name):
    assert not any(within(i, TORCH_LIBRARIES) for i in IMPORTS[name])
    higher = {i for i in skelcast_imports(name) if not within(i, LOWER_ROOMS) and i != "skelcast.model"}
    assert not higher, sorted(higher)
    if within(name, ("skelcast.model.runtime",)):
        assert not any(within(i, ("skelcast.model.data",)) for i in skelcast_imports(name))


# Each room and the rooms it may import (docs/architecture.md, section 1); the CLI may import every room.
BELOW = {
    "skelcast.model.runtime": set(),
    "skelcast.model.data": {"skelcast.model.runtime"},
    "skelcast.model.nets": {"skelcast.model.runtime", "skelcast.model.data"},
    "skelcast.model.evaluation": {"skelcast.model.runtime", "skelcast.model.data", "skelcast.model.nets"},
    "skelcast.model.training": {"skelcast.model.runtime", "skelcast.model.data", "skelcast.model.nets",
                                "skelcast.model.evaluation"},
    "skelcast.drivers": {"skelcast.model.runtime", "skelcast.model.data"},
    "skelcast.node": {"skelcast.model.runtime", "skelcast.model.data", "skelcast.drivers"},
    "skelcast.node.client": {"skelcast.model.runtime", "skelcast.model.data", "skelcast.node"},
    "skelcast.node.checks": {"skelcast.model.runtime", "skelcast.model.data", "skelcast.drivers", "skelcast.node",
                             "skelcast.node.client"},
}


def room(name):
    """The room of a module: the longest BELOW key it lies in (node/cli is a room of its own)."""
    if within(name, ("skelcast.node.cli",)):
        return "skelcast.node.cli"
    return max((r for r in BELOW if within(name, (r,))), key=len, default=None)


def test_each_room_imports_only_itself_and_the_rooms_below_it():
    upwards = {}
    for name in MODULES:
        if room(name) in (None, "skelcast.node.cli"):
            continue
        for other in skelcast_imports(name):
            target = room(other)
            if target not in (None, room(name)) and target not in BELOW[room(name)] and name != "skelcast.node.__main__":
                upwards.setdefault(name, []).append(other)
    assert not upwards, upwards


def test_hardware_libraries_stay_in_their_driver():
    for library, owner in HARDWARE.items():
        users = {n for n, found in IMPORTS.items() if any(within(i, (library,)) for i in found)}
        assert users <= {owner}, (library, sorted(users - {owner}))


def test_no_module_imports_itself_back():
    graph = {name: skelcast_imports(name) for name in MODULES}
    done, path = set(), []

    def visit(name):
        if name in path:
            raise AssertionError("import cycle: " + " -> ".join(path[path.index(name):] + [name]))
        if name in done:
            return
        path.append(name)
        for other in sorted(graph[name]):
            visit(other)
        path.pop()
        done.add(name)

    for name in sorted(graph):
        visit(name)


MAX_MODULE_LINES = 420  # about 400: a module longer than that holds more than one idea


def test_no_module_is_much_over_400_lines():
    long = {name: n for name, path in MODULES.items() if (n := len(path.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not long, long
