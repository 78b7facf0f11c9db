"""Fixtures of the pose-head tests."""
import pytest
import torch


@pytest.fixture(autouse=True)
def single_thread():
    """One intra-op thread, restored afterwards: on the shared 2-core test
    machine OpenMP's spin-waiting threads make these small tensor ops ~50x
    slower (measured: 1.0 s vs 0.011 s for one 64x192 photometric loss)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
