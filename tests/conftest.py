import os
from pathlib import Path

import pytest
from hypothesis import settings

# Timing deadlines make property tests flaky on a loaded machine (CI shares it with training runs).
settings.register_profile("skelcast", deadline=None)
settings.load_profile("skelcast")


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
def h36m_root(data_root):
    return data_root / "h3.6m" / "dataset"


@pytest.fixture(scope="session")
def cmu_root(data_root):
    return data_root / "cmu" / "train"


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
