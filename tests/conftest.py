"""Import anyview before anything imports mujoco, so the headless GL backend is chosen."""

import pytest
import torch

import anyview  # noqa: F401


@pytest.fixture(scope="module")
def one_thread():
    """One torch thread for a test module (``pytestmark = pytest.mark.usefixtures("one_thread")``):
    fixed arithmetic, and no oversubscription beside the 2-worker tests."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)
