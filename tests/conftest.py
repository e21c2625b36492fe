import os

os.environ.setdefault("MPLBACKEND", "Agg")
# The servo's precision "auto" without timing (fp32 by rule): a test's outcome must not
# hang on a measurement, nor write the user's cache (control/precision_choice.py, whose
# own tests switch it back on).
os.environ.setdefault("SEPN_DRAKE_PRECISION_TIMING", "0")

import torch  # noqa: E402

# Under pytest-xdist (addopts: -n auto) the workers share the cores: torch's threads in each
# would otherwise oversubscribe them.
if os.environ.get("PYTEST_XDIST_WORKER_COUNT"):
    torch.set_num_threads(max(1, (os.cpu_count() or 1)
                              // int(os.environ["PYTEST_XDIST_WORKER_COUNT"])))

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from sepn_drake.config import DIAGRAMS_DIR, load_station_config  # noqa: E402
from sepn_drake.sim.station import make_station  # noqa: E402


@pytest.fixture(scope="session")
def sim_config():
    return load_station_config(DIAGRAMS_DIR / "sim.yaml")


@pytest.fixture(scope="session")
def sim_config_240x320():
    return load_station_config(DIAGRAMS_DIR / "sim_240x320.yaml")


@pytest.fixture(scope="session")
def station(sim_config):
    return make_station(sim_config)


@pytest.fixture(scope="session")
def push_config():
    """The object scene (a table and a box beside the arm)."""
    return load_station_config(DIAGRAMS_DIR / "push.yaml")


@pytest.fixture(scope="session")
def push_station(push_config):
    return make_station(push_config)


@pytest.fixture(scope="session")
def station_240x320(sim_config_240x320):
    return make_station(sim_config_240x320)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def small_disk(tmp_path):
    """A 4 MiB tmpfs at ``tmp_path``/disk that fills for real (``tests/small_disk.py``);
    the test is skipped where no tmpfs can be mounted."""
    from small_disk import mount_small_disk, unmount

    disk = mount_small_disk(tmp_path / "disk")
    yield disk
    unmount(disk)


def pytest_report_header(config):
    """The CPU the suite runs on, in its header, so that a failure names the machine (float
    results may differ in the last bits between CPU kinds: docs/install.md)."""
    from sepn_drake.learning.precision import cpu_info

    model, flags = cpu_info()
    wanted = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
    return (f"cpu: {model or 'unknown'}, {os.cpu_count()} cores; has: "
            f"{' '.join(f for f in wanted if f in flags) or 'none'}; lacks: "
            f"{' '.join(f for f in wanted if f not in flags) or 'none'}")
