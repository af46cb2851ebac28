import pytest
import torch as th


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread() -> None:
    # Tiny networks: one thread is faster and keeps parallel test workers from competing
    th.set_num_threads(1)
