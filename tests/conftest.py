import json
import os
import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import settings

from skelcast.node.client.separation import RobotStop
from skelcast.node.protocol import decode

REPO = Path(__file__).resolve().parents[1]
SHIPPED_CONFIG = REPO / "config.toml"

# Timing deadlines make property tests flaky on a loaded machine (CI shares it with training runs).
settings.register_profile("skelcast", deadline=None)
settings.load_profile("skelcast")


DATA_FIXTURES = {"data_root", "real_root", "h36m_root", "cmu_root", "camera_model", "small_mocap"}
TORCH_FIXTURES = {"camera_model", "straight_and_resumed"}
TORCH_FOLDERS = ("model/nets", "model/training")
SLOW_FIXTURES = {"camera_model", "bridged"}  # each takes 15-25 s to build, once


def pytest_collection_modifyitems(config, items):
    """The `data` and `torch` markers follow from what a test uses: a data fixture, a torch fixture, torch
    imported by its module or a test folder of the torch rooms. `slow` is written on each slow test, and follows
    from a fixture that is slow to build."""
    for item in items:
        if SLOW_FIXTURES & set(item.fixturenames):
            item.add_marker(pytest.mark.slow)
        folder = Path(item.fspath).parent.relative_to(Path(__file__).parent).as_posix()
        if DATA_FIXTURES & set(item.fixturenames):
            item.add_marker(pytest.mark.data)
        if (TORCH_FIXTURES & set(item.fixturenames) or folder.startswith(TORCH_FOLDERS)
                or "torch" in getattr(item.module, "__dict__", {})):
            item.add_marker(pytest.mark.torch)


@pytest.fixture(scope="session")
def data_root():
    """The shared mocap folder ($SKELCAST_DATA, else ../shared/data beside the repo).

    Skipped when absent, unless SKELCAST_REQUIRE_DATA=1 (as in CI), where absence is a failure.
    """
    root = Path(os.environ.get("SKELCAST_DATA") or Path(__file__).resolve().parents[2] / "shared" / "data")
    if not (root / "h3.6m" / "dataset").is_dir() or not (root / "cmu" / "train").is_dir():
        reason = f"mocap data not found at {root} (set SKELCAST_DATA)"
        if os.environ.get("SKELCAST_REQUIRE_DATA") == "1":
            pytest.fail(reason)
        pytest.skip(reason)
    return root


@pytest.fixture(scope="session")
def real_root():
    """The real depth-camera recordings ($SKELCAST_DATA/real, else ../shared/data/real), skipped or failed as
    `data_root` is."""
    root = Path(os.environ.get("SKELCAST_DATA") or Path(__file__).resolve().parents[2] / "shared" / "data") / "real"
    if not (root / "README.md").is_file():
        reason = f"real recordings not found at {root} (set SKELCAST_DATA)"
        if os.environ.get("SKELCAST_REQUIRE_DATA") == "1":
            pytest.fail(reason)
        pytest.skip(reason)
    return root


@pytest.fixture(scope="session")
def h36m_root(data_root):
    return data_root / "h3.6m" / "dataset"


@pytest.fixture(scope="session")
def cmu_root(data_root):
    return data_root / "cmu" / "train"


@pytest.fixture(scope="session")
def small_mocap(h36m_root, cmu_root, tmp_path_factory):
    """(h36m root, cmu root) with a few of the shared files each (links): for tests that run a whole-dataset
    measurement (export's figures, lean's) to check what it writes, not the figures themselves."""
    root = tmp_path_factory.mktemp("small_mocap")
    (root / "h36m" / "S11").mkdir(parents=True)
    for name in ("walking_1", "walking_2", "eating_1", "eating_2"):
        (root / "h36m" / "S11" / f"{name}.txt.gz").symlink_to(h36m_root / "S11" / f"{name}.txt.gz")
    (root / "cmu" / "walking").mkdir(parents=True)
    for name in ("walking_1", "walking_2"):
        (root / "cmu" / "walking" / f"{name}.txt.gz").symlink_to(cmu_root / "walking" / f"{name}.txt.gz")
    return root / "h36m", root / "cmu"


@pytest.fixture(scope="session")
def history_model(tmp_path_factory):
    """history_model(name, commit) -> the path of a model file that left model/weights (model/weights/manifest.toml
    names where each is), restored from the git history once per session; skipped outside a git checkout."""
    folder = tmp_path_factory.mktemp("history_models")

    def restore(name, commit):
        path = folder / name
        if not path.is_file():
            shown = subprocess.run(["git", "-C", str(REPO), "show", f"{commit}:model/weights/{name}"],
                                   check=False, capture_output=True)
            if shown.returncode != 0:
                pytest.skip(f"{name} of commit {commit} is not in this checkout's git history")
            path.write_bytes(shown.stdout)
        return path

    return restore


@pytest.fixture(scope="session")
def camera_model(h36m_root, tmp_path_factory):
    """A tiny camera-ready positions model (ONNX: takes NaN for missing joints, outputs the present pose too),
    trained for 5 steps on subject 1 and exported with a 0.25 m radius everywhere (about 15 s, once)."""
    import numpy as np

    from skelcast.model.training.export import export_positions_onnx
    from skelcast.model.training.train import PositionsTrainer
    from skelcast.model.training.train_config import load_train_config

    config = load_train_config(REPO / "model" / "configs" / "mhu_xyz_camera.toml")
    config["data"].update(h36m_root=h36m_root, train_subjects=[1])
    config["model"].update(embed_dim=32, hidden_dim=32, attention_dim=32)
    config["augment"].update(camera_prob=1.0, short_history_prob=0.5, min_history=8)
    config["train"].update(batch_size=16, validate_every=10_000, checkpoint_every=5, threads=1, init_from=None)
    folder = tmp_path_factory.mktemp("camera_model")
    trainer = PositionsTrainer(config, folder / "run")
    trainer.run(steps=5, log_every=5)
    out = folder / "camera.onnx"
    export_positions_onnx(trainer.checkpoint_path, out, np.full((10, 17), 0.25, np.float32), 1, {}, {})
    return out


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    """Send the loaders' parse cache to a fresh folder for one test."""
    monkeypatch.setenv("SKELCAST_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.fixture
def straight_and_resumed(tmp_path):
    """run(trainer_class, config, stop, total) -> (straight, resumed): one run to `total` steps, one stopped at
    `stop` and resumed from its checkpoint to `total`, logging every step."""
    import copy

    def run(trainer_class, config, stop, total):
        straight = trainer_class(copy.deepcopy(config), tmp_path / "straight")
        straight.run(steps=total, log_every=1)
        trainer_class(copy.deepcopy(config), tmp_path / "resumed").run(steps=stop, log_every=1)
        resumed = trainer_class(copy.deepcopy(config), tmp_path / "resumed")
        resumed.resume()
        assert resumed.step == stop
        resumed.run(steps=total, log_every=1)
        return straight, resumed

    return run


# --- shared by the node's tests -------------------------------------------------------------------------------

class Collect:
    """A publisher that keeps what the node sends, decoded: (kind, body) pairs."""

    def __init__(self):
        self.messages = []

    def send(self, message):
        self.messages.append(decode(message))

    def kind(self, kind):
        return [body for k, body in self.messages if k == kind]


# A robot's stop for the planner-side tests: 0.1 s to react, 0.3 s and 75 mm to stop at 0.5 m/s.
STOP = RobotStop(reaction_time_s=0.1, stopping_time_s=0.3, stopping_distance_m=0.075, robot_speed_m_s=0.5,
                 intrusion_distance_m=0.02, sensing_uncertainty_m=0.05, robot_uncertainty_m=0.01)


class FakeClock:
    """A host clock (epoch ns) that moves only when told: each reading advances it by `tick_ns`, and
    `sleep(seconds)` (a driver's pacing) by the time slept, which `slept` keeps."""

    def __init__(self, now=1_000_000_000_000, tick_ns=0):  # the default start is on the 40 ms grid
        self.now, self.tick_ns, self.slept = now, tick_ns, []

    def __call__(self):
        self.now += self.tick_ns
        return self.now

    def sleep(self, seconds):
        self.slept.append(seconds)
        self.now += int(seconds * 1e9)


@pytest.fixture
def fake_clock():
    """The FakeClock class: fake_clock(now, tick_ns=...) makes one."""
    return FakeClock


@pytest.fixture(scope="session")
def demo_frames():
    """The frames of the shipped demo clip (read once; do not change them)."""
    from skelcast.model.data.demo_clip import DEMO_CLIP
    from skelcast.model.data.recording import read_recording

    assert DEMO_CLIP.is_file(), f"demo clip missing: {DEMO_CLIP}"
    return list(read_recording(DEMO_CLIP))


def _toml(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return json.dumps(str(value))  # a str or Path: a TOML basic string


def edit_config(text, edits=None, add=None):
    """Config text with `edits` ({"section.key": value}, Python values) replacing those keys' lines, and
    `add` ({"section.key": value}) inserted as new lines. An edit of a key the text does not have, or a
    section it does not have, fails: an edit always changes what it says."""
    lines = text.splitlines()
    for where, value in (edits or {}).items():
        section, key = where.split(".")
        found, current = [], None
        for i, line in enumerate(lines):
            header = re.match(r"^\[(\w+)\]", line)
            current = header[1] if header else current
            if current == section and re.match(rf"^{re.escape(key)} = ", line):
                found.append(i)
        assert len(found) == 1, f"config.toml has {len(found)} [{section}] {key} lines, expected one"
        lines[found[0]] = f"{key} = {_toml(value)}"
    for where, value in (add or {}).items():
        section, key = where.split(".")
        assert f"[{section}]" in lines, f"config.toml has no [{section}] section"
        lines.insert(lines.index(f"[{section}]") + 1, f"{key} = {_toml(value)}")
    return "\n".join(lines) + "\n"


@pytest.fixture
def shipped_config(tmp_path):
    """write(edits=None, add=None, name="config.toml") -> the path of the shipped config.toml with
    edit_config's edits, written in tmp_path (its relative paths then resolve there)."""
    def write(edits=None, add=None, name="config.toml"):
        path = tmp_path / name
        path.write_text(edit_config(SHIPPED_CONFIG.read_text(), edits, add))
        return path
    return write


@pytest.fixture
def free_endpoint():
    """A loopback TCP endpoint nothing listens on (the port was free a moment ago)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{s.getsockname()[1]}"


class Processes:
    """`skelcast` commands in their own processes; whatever still runs at the end of the test is killed."""

    def __init__(self, folder):
        self.folder, self._running = folder, []

    def command(self, *args):
        return [sys.executable, "-m", "skelcast.node", *map(str, args)]

    def run(self, *args, cwd=None, timeout=120, check=False):
        """Run one command to its end: the CompletedProcess, output captured as text."""
        return subprocess.run(self.command(*args), cwd=cwd or self.folder, capture_output=True, text=True,
                              timeout=timeout, check=check)

    def start(self, *args, cwd=None):
        """Start one command; its stdout and stderr go to a log file (a pipe nobody reads could fill up)."""
        log = self.folder / f"process-{len(self._running)}.log"
        with open(log, "w") as out:
            process = subprocess.Popen(self.command(*args), cwd=cwd or self.folder, stdout=out,
                                       stderr=subprocess.STDOUT, text=True)
        process.log = log
        self._running.append(process)
        return process

    @staticmethod
    def output(process):
        return process.log.read_text()

    @staticmethod
    def stop(process, timeout=10):
        """SIGTERM, as a service manager stops the node; the exit code."""
        process.send_signal(signal.SIGTERM)
        return process.wait(timeout=timeout)

    def close(self):
        for process in self._running:
            if process.poll() is None:
                process.kill()
                process.wait()


@pytest.fixture
def skelcast(tmp_path):
    """Processes running `skelcast` commands in tmp_path, killed at the end of the test if still running."""
    processes = Processes(tmp_path)
    yield processes
    processes.close()
