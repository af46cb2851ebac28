"""Fixtures shared by the research tests."""

import contextlib
from collections.abc import Callable, Iterator

import pytest
import torch as th


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread() -> None:
    # Tiny networks: one thread is faster and keeps parallel test workers from competing
    th.set_num_threads(1)


@contextlib.contextmanager
def _smoke_publishing() -> Iterator[None]:
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr("research.harness.registry.PUBLISHED_PROFILES", ("smoke", "full"))
        yield


@pytest.fixture(scope="session")
def smoke_publishes() -> Callable[[], contextlib.AbstractContextManager[None]]:
    """
    ``with smoke_publishes(): ...``: the smoke profile publishes like the full one (the command refuses it otherwise),
    so that the tests publish seconds-long runs into their own folders.
    """
    return _smoke_publishing
