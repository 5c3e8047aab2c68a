"""node/config.py (load_config: the settings dataclasses built from a checked file), the loader's rules
(model/runtime/tomlconfig.py, model/runtime/settings.py) and the shipped config.toml."""

import re
import shutil
from dataclasses import replace
from pathlib import Path

import pytest

import skelcast.node.config as node_config
from skelcast.drivers.base import DriverError
from skelcast.drivers.settings import DRIVER_KINDS
from skelcast.model.runtime.settings import fields_with_rules
from skelcast.model.runtime.tomlconfig import load_toml
from skelcast.node.config import ConfigError, Key, load_config, node_settings

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "config.toml"
DATA = '[data]\nh36m_root = "h36m"\ncmu_root = "cmu"\nreal_root = "real"\n'


@pytest.fixture
def write_config(tmp_path):
    """Write TOML text to tmp_path/config.toml and return the path."""
    def write(text):
        path = tmp_path / "config.toml"
        path.write_text(text)
        return path
    return write


DATA_ONLY = {"data": node_config.SCHEMA["data"]}  # the loader's rules on the [data] table alone


def test_shipped_config_loads_with_absolute_resolved_paths():
    data = vars(load_config(SHIPPED).data)
    assert set(data) == {"h36m_root", "cmu_root", "real_root"}
    assert data["h36m_root"] == (REPO / "../shared/data/h3.6m/dataset").resolve()
    assert data["cmu_root"] == (REPO / "../shared/data/cmu/train").resolve()
    assert data["real_root"] == (REPO / "../shared/data/real").resolve()
    assert all(isinstance(p, Path) and p.is_absolute() and ".." not in p.parts for p in data.values())


def test_paths_resolve_against_the_config_folder_not_the_working_directory(tmp_path, monkeypatch):
    copy = shutil.copy(SHIPPED, tmp_path / "config.toml")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    expected = {"h36m_root": tmp_path.resolve().parent / "shared/data/h3.6m/dataset",
                "cmu_root": tmp_path.resolve().parent / "shared/data/cmu/train",
                "real_root": tmp_path.resolve().parent / "shared/data/real"}
    assert vars(load_config(copy).data) == expected
    assert vars(load_config("../config.toml").data) == expected


@pytest.mark.parametrize("text, fragment", [
    (DATA + "[model]\nsize = 3\n", "unknown section [model] (known: data)"),
    ("[data]\ncmu_root = 'cmu'\n[h36m]\nroot = 'x'\n", "unknown section [h36m]"),
    (DATA + 'colour = "red"\n', "unknown key [data] colour (known: h36m_root, cmu_root, real_root)"),
    ("", "missing section [data]"),
    ("# only a comment\n", "missing section [data]"),
    ('[data]\nh36m_root = "h36m"\n', "missing key [data] cmu_root"),
    ("[data]\n", "missing key [data] h36m_root"),
    ('[data]\nh36m_root = "h36m"\ncmu_root = 3\nreal_root = "r"\n', "[data] cmu_root must be a path string, got int 3"),
    ('[data]\nh36m_root = true\ncmu_root = "cmu"\nreal_root = "r"\n', "[data] h36m_root must be a path string, got bool"),
    ('[data]\nh36m_root = ["a"]\ncmu_root = "cmu"\nreal_root = "r"\n', "[data] h36m_root must be a path string, got list"),
    ('[data]\nh36m_root = "h36m"\ncmu_root = "cmu"\n', "missing key [data] real_root"),
    ('data = "shared/data"\n', "data must be a [section] table"),
    ("data = [1, 2]\n", "data must be a [section] table"),
    ("[data\nh36m_root = 'x'\n", "not valid TOML: Expected ']' at the end of a table declaration (at line 1"),
    ('[data]\nh36m_root = "unterminated\n', "not valid TOML: Illegal character '\\n' (at line 2"),
    ('[data]\nh36m_root = "a"\nh36m_root = "b"\n', "not valid TOML: Cannot overwrite a value (at line 3"),
])
def test_bad_config_names_the_file_and_the_key(write_config, text, fragment):
    path = write_config(text)
    with pytest.raises(ConfigError) as caught:
        load_toml(path, DATA_ONLY)
    assert str(caught.value).startswith(f"{path}: ")
    assert fragment in str(caught.value)


def test_missing_config_file_names_the_file(tmp_path):
    path = tmp_path / "absent.toml"
    with pytest.raises(ConfigError, match="config file not found") as caught:
        load_config(path)
    assert str(path) in str(caught.value)


@pytest.mark.parametrize("kind", ["a-directory", "not-utf-8"])
def test_unreadable_config_is_a_config_error(tmp_path, kind):
    path = tmp_path / "config.toml"
    if kind == "a-directory":
        path.mkdir()
    else:
        path.write_bytes(b'[data]\nh36m_root = "\xe9"\ncmu_root = "cmu"\n')  # Latin-1 e-acute
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    assert str(path) in str(caught.value)


# --- type rules, through a temporary [node] section -------------------------------------------------------

NODE = {"count": "3", "rate": "2.5", "enabled": "true", "mode": '"fast"'}  # TOML values


NODE_SCHEMA = {"data": node_config.SCHEMA["data"], "node": {  # [data] and a made-up [node], a key of each type
    "count": Key(int),
    "rate": Key(float),
    "enabled": Key(bool),
    "mode": Key(str, choices=("fast", "slow")),
}}


def with_node(**values):
    """Config text with the [data] section and a [node] section, some values replaced."""
    return DATA + "[node]\n" + "".join(f"{k} = {v}\n" for k, v in {**NODE, **values}.items())


def test_typed_keys_load_with_their_types(write_config):
    values = load_toml(write_config(with_node()), NODE_SCHEMA)["node"]
    assert values == {"count": 3, "rate": 2.5, "enabled": True, "mode": "fast"}
    assert [type(v) for v in values.values()] == [int, float, bool, str]


def test_int_is_accepted_for_float(write_config):
    rate = load_toml(write_config(with_node(rate="2")), NODE_SCHEMA)["node"]["rate"]
    assert rate == 2.0 and type(rate) is float


@pytest.mark.parametrize("key, value, fragment", [
    ("count", "true", "[node] count must be int, got bool True"),
    ("count", "2.5", "[node] count must be int, got float 2.5"),
    ("count", '"3"', "[node] count must be int, got str '3'"),
    ("rate", "false", "[node] rate must be float, got bool False"),
    ("rate", '"2.5"', "[node] rate must be float, got str"),
    ("enabled", "1", "[node] enabled must be bool, got int 1"),
    ("enabled", '"yes"', "[node] enabled must be bool, got str"),
    ("mode", '"medium"', "[node] mode must be one of ['fast', 'slow'], got 'medium'"),
    ("mode", '"FAST"', "[node] mode must be one of ['fast', 'slow']"),
    ("mode", "3", "[node] mode must be str, got int 3"),
])
def test_mistyped_key_is_rejected(write_config, key, value, fragment):
    path = write_config(with_node(**{key: value}))
    with pytest.raises(ConfigError) as caught:
        load_toml(path, NODE_SCHEMA)
    assert str(caught.value).startswith(f"{path}: ")
    assert fragment in str(caught.value)


@pytest.mark.parametrize("old, new, fragment", [
    ("rate = 1.0", 'rate = "fast"', "[driver] rate must be float, got str 'fast'"),
    ("sensor_rpy_deg = [0.0, 0.0, 0.0]", 'sensor_rpy_deg = [0.0, "x", 0.0]', "[driver] sensor_rpy_deg[1] must be float"),
    ("loop = true", "loop = 1", "[driver] loop must be bool, got int 1"),
    ('level = "INFO"', 'level = "LOUD"', "[logging] level must be one of"),
    ("threads = 1", "threads = 1\nthread = 2", "unknown key [model] thread (known: path, threads)"),
    ('path = "package:model/weights/mhu_xyz_adaptive_real_lean.onnx"', 'path = ""', "[model] path must not be empty"),
    ('kind = "replay"', 'kind = "oak"', "[driver] kind must be one of ['replay', 'serial', 'depthai']"),
    ("depthai_fps = 10.0", 'depthai_fps = "25"', "[driver] depthai_fps must be float"),
    ("min_history = 8", "min_history = 8.5", "[node] min_history must be int, got float 8.5"),
    ("min_history = 8", "min_history = 1", "[node] min_history must be 2 to 30, got 1"),
    ("max_gap_s = 0.4", "max_gap_s = 2", "[node] max_gap_s must be 0.1 to 1.2, got 2.0"),
    ("radius_target_coverage = 0.95", "radius_target_coverage = 95", "[node] radius_target_coverage must be 0.5 to"),
    ("radius_learning_rate = 0.03", "radius_learning_rate = -0.1", "[node] radius_learning_rate must be 0.0 to 0.5"),
])
def test_node_sections_name_the_bad_key(write_config, old, new, fragment):
    text = SHIPPED.read_text()
    assert old in text
    with pytest.raises(ConfigError, match=re.escape(fragment)):
        load_config(write_config(text.replace(old, new, 1)))


def test_the_node_settings_reach_the_node(shipped_config, free_endpoint):
    from skelcast.node.assembly import build_node

    config = load_config(shipped_config({"node.max_gap_s": 0.3, "node.min_history": 5,
                                         "node.radius_target_coverage": 0.9, "node.radius_learning_rate": 0.05,
                                         "node.workspace_xy_m": 20.0, "node.workspace_z_min_m": -1.0,
                                         "node.workspace_z_max_m": 3.0, "node.max_joint_speed_m_s": 30.0,
                                         "safety.miss_rate": 0.01, "publish.endpoint": free_endpoint}))
    node, publisher = build_node(config)
    try:
        assert (node.max_gap_ns, node.min_history) == (300_000_000, 5)
        plausibility = node.plausibility
        assert (plausibility.workspace_xy_m, plausibility.workspace_z_m, plausibility.max_joint_speed_m_s) == (
            20.0, (-1.0, 3.0), 30.0)
        assert (node.calibration.target_coverage, node.calibration.learning_rate) == (0.9, 0.05)
        assert node.body.miss_rate == 0.01 and node.meta().miss_rate == 0.01
    finally:
        publisher.close()


def test_an_optional_path_may_be_empty_and_is_otherwise_resolved(write_config):
    text = SHIPPED.read_text()
    assert load_config(write_config(text)).driver.depthai.archive is None
    path = write_config(text.replace('depthai_archive = ""', 'depthai_archive = "models/pose.tar.xz"'))
    assert load_config(path).driver.depthai.archive == path.parent / "models/pose.tar.xz"


def test_the_shipped_config_fixture_edits_what_is_there_and_fails_on_what_is_not(shipped_config):
    config = load_config(shipped_config({"node.max_age_s": 0.25, "record.path": "x.mcap"}))
    assert config.node.max_age_s == 0.25 and config.record.path == "x.mcap"  # not [model] path
    with pytest.raises(ConfigError, match=r"unknown key \[node\] speed"):
        load_config(shipped_config(add={"node.speed": 2}))
    with pytest.raises(AssertionError, match=r"config.toml has 0 \[driver\] recordings lines, expected one"):
        shipped_config({"driver.recordings": "typo.mcap"})
    with pytest.raises(AssertionError, match=r"config.toml has 0 \[node\] path lines"):  # [model] and [record] have one
        shipped_config({"node.path": "x"})


# --- ranges, finite floats, list lengths and key order: every bad value named with what is allowed ------------

@pytest.mark.parametrize("edits, message", [
    ({"driver.rate": -1.0}, "[driver] rate must be 0.0 to 100.0, got -1.0"),
    ({"driver.rate": float("nan")}, "[driver] rate must be a finite number, got nan"),
    ({"driver.rate": float("inf")}, "[driver] rate must be a finite number, got inf"),
    ({"node.max_gap_s": float("-inf")}, "[node] max_gap_s must be a finite number, got -inf"),
    ({"driver.sensor_rpy_deg": [0.0, float("nan"), 0.0]},
     "[driver] sensor_rpy_deg[1] must be a finite number, got nan"),
    ({"driver.sensor_rpy_deg": [0.0, 0.0]}, "[driver] sensor_rpy_deg must have 3 items, got 2: [0.0, 0.0]"),
    ({"driver.sensor_xyz_m": [0.0, 0.0, 0.0, 1.0]}, "[driver] sensor_xyz_m must have 3 items, got 4"),
    ({"driver.sensor_rpy_deg": [0.0, 400.0, 0.0]}, "[driver] sensor_rpy_deg[1] must be -360.0 to 360.0, got 400.0"),
    ({"driver.depthai_stereo_resolution": [640]}, "[driver] depthai_stereo_resolution must have 2 items, got 1"),
    ({"driver.serial_joint_map": list(range(16))}, "[driver] serial_joint_map must have 17 items, got 16"),
    ({"driver.serial_joint_map": [0] * 16 + [64]}, "[driver] serial_joint_map[16] must be 0 to 63, got 64"),
    ({"driver.serial_baud": 0}, "[driver] serial_baud must be 1200 to 12000000, got 0"),
    ({"node.max_age_s": 0.0}, "[node] max_age_s must be 0.04 to 60.0, got 0.0"),
    ({"node.status_every_s": 0.0}, "[node] status_every_s must be 0.1 to 3600.0, got 0.0"),
    ({"node.coast_after_s": -1.0}, "[node] coast_after_s must be 0.04 to 10.0, got -1.0"),
    ({"node.lost_after_s": 0.1}, "[node] lost_after_s (0.1) must be above [node] coast_after_s (0.2)"),
    ({"model.threads": -2}, "[model] threads must be 1 to 256, got -2"),
    ({"node.workspace_z_max_m": -4.0}, "[node] workspace_z_max_m (-4.0) must be above [node] workspace_z_min_m (-3.0)"),
    ({"node.max_joint_speed_m_s": 1.0}, "[node] max_joint_speed_m_s must be 10.0 to 1000.0, got 1.0"),
    ({"safety.miss_rate": 0.0}, "[safety] miss_rate must be 0.0001 to 0.5, got 0.0"),
    ({"safety.miss_rate": 0.9}, "[safety] miss_rate must be 0.0001 to 0.5, got 0.9"),
    ({"safety.miss_rate": float("nan")}, "[safety] miss_rate must be a finite number, got nan"),
    ({"safety.miss_rate": "0.001"}, "[safety] miss_rate must be float"),
])
def test_impossible_values_are_refused_naming_the_key_the_value_and_what_is_allowed(shipped_config, edits, message):
    path = shipped_config(edits)
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    assert str(caught.value).startswith(f"{path}: {message}")


def test_every_number_of_the_node_config_has_a_range():
    """A new numeric key must come with its range: every int and float field of the settings classes has one."""
    def unranged(settings):
        for name, kind, rules in fields_with_rules(settings):
            if hasattr(kind, "__dataclass_fields__"):
                yield from unranged(kind)
            elif (kind in (int, float) or kind in (tuple[int, ...], tuple[float, ...])) and rules.low is None:
                yield f"{settings.__name__}.{name}"
    assert [name for settings in node_config.TABLES.values() for name in unranged(settings)] == []


def test_load_config_builds_one_typed_settings_object_per_table():
    config = load_config(SHIPPED)
    assert list(config.tables()) == list(node_config.SCHEMA)
    assert {table: list(keys) for table, keys in config.tables().items()} == {
        table: list(keys) for table, keys in node_config.SCHEMA.items()}
    assert type(config.driver.serial.baud) is int and config.driver.serial.joint_map == tuple(range(17))
    assert config.node.state_path is None and config.publish.udp_targets == ()
    with pytest.raises(AttributeError):  # built once: nothing changes it afterwards
        config.node.max_age_s = 1.0


def test_node_settings_change_fields_by_name_and_refuse_an_unknown_one():
    node, safety = node_settings(max_age_s=1e9, miss_rate=0.01)  # beyond a file's range: a check may
    shipped = load_config(SHIPPED)
    assert node == replace(shipped.node, max_age_s=1e9) and safety == replace(shipped.safety, miss_rate=0.01)
    with pytest.raises(TypeError, match="no such node setting: max_age"):
        node_settings(max_age=1.0)


def test_the_driver_factory_knows_each_kind_once_and_refuses_another():
    config = load_config(SHIPPED)
    assert DRIVER_KINDS == ("replay", "serial", "depthai")
    assert [config.driver.device(kind).kind for kind in DRIVER_KINDS] == list(DRIVER_KINDS)
    with pytest.raises(DriverError, match=r"^unknown driver 'oak': this build has replay, serial, depthai$"):
        config.driver.make_driver("oak")
