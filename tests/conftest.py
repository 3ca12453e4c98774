"""Shared test helpers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stablepose.data import bop

REPO_ROOT = Path(__file__).resolve().parents[1]


def assert_close(actual, expected, rtol: float = 1e-9, atol: float = 0.0, what: str = "value"):
    """Assert two arrays agree, reporting the worst difference and where it is."""
    a = np.asarray(actual, dtype=np.float64)
    e = np.asarray(expected, dtype=np.float64)
    assert a.shape == e.shape, f"{what}: shape {a.shape} != expected {e.shape}"
    diff = np.abs(a - e)
    bound = atol + rtol * np.abs(e)
    if not np.all(diff <= bound):
        worst = np.unravel_index(np.argmax(diff - bound), diff.shape) if diff.ndim else ()
        raise AssertionError(
            f"{what}: worst difference {diff[worst]:.3e} at index {worst} "
            f"(actual {a[worst]:.10g}, expected {e[worst]:.10g}, allowed {bound[worst]:.3e})")


@pytest.fixture
def ycbv_root() -> Path:
    """The two real YCB-Video frames in BOP format the kit ships."""
    return bop.YCBV_REAL_FRAMES


@pytest.fixture(scope="module")
def torch_one_thread():
    """One intra-op torch thread for a test module, restored afterwards.

    The tensors in tests are small, and on a 2-core machine two threads spin against each
    other (3-25x slower, measured). Use with ``pytestmark = pytest.mark.usefixtures(...)``.
    """
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """The ``tiny`` synthetic BOP dataset (seed 0), generated once per test session."""
    from stablepose.data.generate import generate

    root = tmp_path_factory.mktemp("tiny_dataset")
    generate(root, preset="tiny", seed=0, progress=False)
    return root


@pytest.fixture(scope="session")
def tiny_run(tiny_dataset, tmp_path_factory) -> Path:
    """A run folder of the ``tiny`` profile trained on :func:`tiny_dataset` (a few seconds)."""
    from stablepose.train import default_config, train

    run = tmp_path_factory.mktemp("tiny_run") / "run"
    train(tiny_dataset, run, default_config("tiny", epochs=4), progress=False)
    return run
