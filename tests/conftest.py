from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO_ROOT.parent / 'shared' / 'data' / 'kitti_temporal_sample'


@pytest.fixture(scope='session')
def shared_sample_dir() -> Path:
    """The real KITTI temporal sample in ``../shared/data`` (never copied into
    the repository); tests that need it skip when it is absent."""
    if not (SHARED_DATA / '000008.png').is_file():
        pytest.skip(f'real KITTI sample not found at {SHARED_DATA} '
                    '(expected ../shared/data beside the repository)')
    return SHARED_DATA
