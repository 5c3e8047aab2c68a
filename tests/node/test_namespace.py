import pytest

"""One import namespace: skelcast.model, skelcast.node, skelcast.drivers; nothing installed as `model` & co."""

import subprocess
import sys

JUNK = 'raise ImportError("the junk {name}.py beside the planner was imported instead of skelcast\'s")\n'

CLIENT = """
from skelcast.node.transport import Subscriber

subscriber = Subscriber("{endpoint}", "forecast", conflate=False)
message = subscriber.receive(timeout_s=20)
assert message is not None, "no forecast within 20 s"
kind, body = message
person = body["people"][0]
print(kind, person["forecast"].shape, person["radius"].shape)
"""


WITHOUT_EXTRAS = """
import sys

class NotInstalled:  # as if these packages were not installed: importing one raises ModuleNotFoundError
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in ("torch", "onnx", "matplotlib", "depthai", "foxglove"):
            raise ModuleNotFoundError(f"No module named {name!r}")

sys.meta_path.insert(0, NotInstalled())
import skelcast.node.cli
from skelcast.model.evaluation.evaluate_positions import evaluate_positions
from skelcast.node.assembly import build_node
from skelcast.node.config import load_config
from dataclasses import replace

config = load_config()
config = replace(config, publish=replace(config.publish, endpoint="tcp://127.0.0.1:*"))
node, publisher = build_node(config)
publisher.close()
print(node.forecaster.name, node.driver.name, "torch" in sys.modules)
"""


def test_the_node_builds_and_evaluation_imports_without_torch_onnx_matplotlib_depthai_or_foxglove(tmp_path):
    result = subprocess.run([sys.executable, "-c", WITHOUT_EXTRAS], cwd=tmp_path, capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["mhu_xyz_adaptive_real_lean", "replay", "False"]


def test_no_top_level_model_node_or_drivers_package_is_installed(tmp_path):
    for name in ("model", "node", "drivers"):
        result = subprocess.run([sys.executable, "-c", f"import {name}"], cwd=tmp_path, capture_output=True, text=True, check=False)
        assert result.returncode != 0 and f"No module named '{name}'" in result.stderr


@pytest.mark.slow
def test_node_and_client_run_beside_a_planners_own_model_node_and_drivers_modules(tmp_path, free_endpoint, skelcast):
    for name in ("model", "node", "drivers"):
        (tmp_path / f"{name}.py").write_text(JUNK.format(name=name))
    node = skelcast.start("run", "--endpoint", free_endpoint)
    client = subprocess.run([sys.executable, "-c", CLIENT.format(endpoint=free_endpoint)], cwd=tmp_path,
                            capture_output=True, text=True, timeout=60, check=False)
    assert client.returncode == 0, client.stderr + skelcast.output(node)
    assert client.stdout.split() == ["forecast", "(10,", "17,", "3)", "(10,", "17)"]
    assert skelcast.stop(node) == 0 and "junk" not in skelcast.output(node)
