from __future__ import annotations

import os

import numpy as np
import pytest

from touchdownd.config import SYSTEM_CONFIG_ENV, Config, load_config

# the suite never reads this machine's /etc/touchdownd/touchdownd.yaml (an installed vehicle's
# settings would change every figure); subprocesses inherit it. Tests of that layer set their own.
os.environ[SYSTEM_CONFIG_ENV] = ""


@pytest.fixture(scope="session")
def cfg() -> Config:
    return load_config()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
