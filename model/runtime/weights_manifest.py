"""The model files of model/weights and their manifest, model/weights/manifest.toml.

The manifest has one table per file, named by the file's role: what the file is for, the commands that use
it by default, whether the wheel installs it, what made it (configs, commands, source files), what it was
trained on, its sha256 and size. The wheel installs only files a command uses by default, within
WHEEL_BUDGET_BYTES; a default the budget leaves out stays in the repository, and `repository_model` names
where to get it. tests/model/runtime/test_weights_manifest.py checks the manifest against the files and
against pyproject.toml's package-data.

Adding a file is one table: `python -m skelcast.model.runtime.weights_manifest model/weights/FILE.onnx ROLE`
prints it, filled from the file and its metadata, to complete and paste into the manifest.
"""

import argparse
import hashlib
import json
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

from skelcast.model.runtime.contract import ModelFileError
from skelcast.model.runtime.onnx_forecaster import OnnxForecaster
from skelcast.model.runtime.tomlconfig import PACKAGE_ROOT

WEIGHTS = PACKAGE_ROOT / "model" / "weights"
MANIFEST = WEIGHTS / "manifest.toml"
WHEEL_BUDGET_BYTES = 30_000_000  # the whole wheel's limit: its code, configs and demo clip take about 1 MB of it


@dataclass(frozen=True)
class ModelFile:
    """One table of the manifest: a model file and what it is for."""

    role: str  # the table's name
    file: str  # the file's name in model/weights
    purpose: str
    used_by: tuple[str, ...]  # the commands that use the file by default (none: a reference kept for its figures)
    wheel: bool  # installed by the wheel
    made_from: str  # configs, commands and source files, and the files it was built from
    training_data: str
    sha256: str
    size: int  # bytes


FIELDS = ("file", "purpose", "used_by", "wheel", "made_from", "training_data", "sha256", "size")


def read_manifest(path: Path = MANIFEST) -> dict[str, ModelFile]:
    """{role: ModelFile} of the manifest at `path`; ModelFileError names a table with missing or unknown keys."""
    with open(path, "rb") as f:
        tables = tomllib.load(f)
    files = {}
    for role, table in tables.items():
        if not isinstance(table, dict) or set(table) != set(FIELDS):
            keys = sorted(table) if isinstance(table, dict) else table
            raise ModelFileError(f"{path}: [{role}] must have exactly the keys {list(FIELDS)}, got {keys}")
        files[role] = ModelFile(role, **{**table, "used_by": tuple(table["used_by"])})
    return files


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def repository_model(name: str) -> Path:
    """The path of model file `name` in model/weights; ModelFileError, saying where to get it, when this
    installation lacks it (the wheel installs only the defaults that fit its size budget)."""
    path = WEIGHTS / name
    if not path.is_file():
        raise ModelFileError(f"{path} is not installed: the wheel leaves {name} out for its size. It is "
                             f"model/weights/{name} in the skelcast repository: pass that file's path with --model, "
                             "or install skelcast from a checkout (pip install -e .)")
    return path


def made_from(metadata: dict[str, str]) -> str:
    """What a model file's metadata says it was built from: its lean or combined parts, its training config's
    presence, and the commit that wrote it."""
    parts = []
    graph = json.loads(metadata.get("graph", "{}"))
    if "lean_of" in graph:
        parts.append(f"skelcast lean of {graph['lean_of']} (sha256 {graph.get('sha256', '?')})")
    for part, source in json.loads(metadata.get("combines", "{}")).items():
        parts.append(f"{part} part {source['file']} (sha256 {source['sha256']})")
    if "training_config" in metadata:
        parts.append("skelcast train and skelcast export (its training config is in the file's metadata)")
    if "git_commit" in metadata:
        parts.append(f"written at commit {metadata['git_commit'][:7]}")
    return "; ".join(parts) or "(say which config, command and source files made it)"


def manifest_entry(path: Path, role: str) -> str:
    """The manifest table of model file `path` under `role`, filled from the file and its metadata; purpose,
    used_by and wheel are the author's to complete."""
    path = Path(path)
    metadata = OnnxForecaster(path).metadata
    values = {"file": path.name, "purpose": "(what the file is for)", "used_by": [], "wheel": False,
              "made_from": made_from(metadata),
              "training_data": metadata.get("trained_on", "(what it was trained on)"),
              "sha256": file_sha256(path), "size": path.stat().st_size}
    return "\n".join([f"[{role}]", *(f"{key} = {json.dumps(values[key])}" for key in FIELDS)]) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m skelcast.model.runtime.weights_manifest",
                                     description="print the manifest table of a model file, to complete and paste "
                                                 "into model/weights/manifest.toml")
    parser.add_argument("file", type=Path, help="the .onnx file")
    parser.add_argument("role", help="the table's name: what the file is for, in a word (e.g. node, transfer)")
    args = parser.parse_args(argv)
    try:
        print(manifest_entry(args.file, args.role), end="")
    except ModelFileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
