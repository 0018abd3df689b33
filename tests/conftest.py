"""Shared fixtures."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def device():
    """The default OpenCL device (PoCL CPU unless PPM_CL_DEVICE says otherwise), opened once."""
    from ppm_cl.device import open_device

    return open_device()
