"""Session-wide test settings: single-threaded torch per xdist worker (CUDA tests skip themselves without a GPU)."""
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402

try:
    import torch  # noqa: E402

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover - torch is a hard dependency, but keep collection robust
    torch = None

SHARED = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", "shared"))


@pytest.fixture(scope="session")
def shared_dir():
    """Path of the read-only ``shared/`` folder next to the repository (reference data, docs)."""
    if not os.path.isdir(SHARED):
        pytest.skip(f"shared/ folder not found at {SHARED}")
    return SHARED
