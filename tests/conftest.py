"""Import anyview before anything imports mujoco, so the headless GL backend is chosen."""

import pytest
import torch

import anyview  # noqa: F401


@pytest.fixture(scope="module")
def one_thread():
    """One torch thread for a test module (``pytestmark = pytest.mark.usefixtures("one_thread")``).
    The test nets are tiny: with a second busy process on a 2-core box, torch's intra-op threads
    spin against each other (test_unet1d took ~40 s instead of ~3 s)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)
