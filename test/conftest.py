"""Shared test setup: DDS on loopback in a domain of its own, and the real-data folder."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

# Before anything imports rclpy: discovery on loopback only, one domain per test run.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))

REPO_ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"
os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(REPO_ROOT / "config" / "fastdds_shm.xml"))


def shared_data_dir(*parts: str) -> Path:
    """A folder of ../shared/data, or skip the test with the reason."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real-data folder {path} is absent (only the project's own machines have "
                    "../shared/data; its license keeps it out of the repository)")
    return path


@pytest.fixture
def repo_root() -> Path:
    return REPO_ROOT


@pytest.fixture
def shared_data():
    """``shared_data("kitti_mini", "00")``: a real-data folder, or skip with the reason."""
    return shared_data_dir


@pytest.fixture(scope="session")
def tiny_bag(tmp_path_factory: pytest.TempPathFactory):
    """The 6 s synthetic bag (park world: 2 s at rest, then a ~60 deg/s turn), made once per
    session (a few seconds)."""
    from adaptive_lio_sam.sim import make_bag

    return make_bag(tmp_path_factory.mktemp("sim"), "tiny", seed=0)
