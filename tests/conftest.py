import os
from pathlib import Path

import pytest
import torch

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO_ROOT.parent / 'shared' / 'data' / 'kitti_temporal_sample'

# One intra-op thread for the suite and the tools it starts: the suite runs
# on 2-core machines, its distributed tests start two processes at once, and
# OpenMP's spin-waiting threads made single training steps of the tiny model
# ~20x slower (30 s vs 1.3 s) whenever the cores were shared.
os.environ.setdefault('OMP_NUM_THREADS', '1')
torch.set_num_threads(1)


@pytest.fixture(scope='session')
def shared_sample_dir() -> Path:
    """The real KITTI temporal sample in ``../shared/data`` (never copied into
    the repository); tests that need it skip when it is absent."""
    if not (SHARED_DATA / '000008.png').is_file():
        pytest.skip(f'real KITTI sample not found at {SHARED_DATA} '
                    '(expected ../shared/data beside the repository)')
    return SHARED_DATA
