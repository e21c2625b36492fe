import os

os.environ.setdefault("MPLBACKEND", "Agg")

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
def station_240x320(sim_config_240x320):
    return make_station(sim_config_240x320)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
