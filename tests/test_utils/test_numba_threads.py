"""numba's parallel KITTI-evaluation kernel leaves torch's thread count
alone once ``dfm`` is imported (fresh interpreters: numba's threading layer
is process-wide and starts once)."""
import os
import subprocess
import sys

import pytest

#: KittiMetric's 3D overlaps: the CPU rotated overlaps (installed by dfm),
#: then mmdet3d's parallel numba kernel
SCRIPT = """
import numpy as np
import torch
torch.set_num_threads(1)
import dfm
from mmdet3d.evaluation.functional.kitti_utils.eval import d3_box_overlap
boxes = np.random.default_rng(0).random((40, 7))
boxes[:, 3:6] += 1.0
d3_box_overlap(boxes, boxes)
import numba
print(numba.threading_layer(), torch.get_num_threads())
"""


def _run(env: dict) -> list:
    out = subprocess.run([sys.executable, '-c', SCRIPT],
                         env=env,
                         capture_output=True,
                         text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.split()[-2:]


@pytest.fixture
def env():
    env = {k: v for k, v in os.environ.items() if k != 'NUMBA_THREADING_LAYER'}
    # a training process's: one torch thread, numba's default pool size
    # (tests/conftest.py limits numba to one thread for the suite)
    env['OMP_NUM_THREADS'] = '1'
    env['NUMBA_NUM_THREADS'] = str(os.cpu_count() or 1)
    return env


def test_kitti_overlaps_keep_one_torch_thread(env):
    assert _run(env) == ['workqueue', '1']


@pytest.mark.skipif(
    (os.cpu_count() or 1) < 2, reason='one core: no OpenMP team to grow')
def test_a_users_layer_is_kept_and_omp_raises_torch_threads(env):
    # the user's choice wins, and numba's default (OpenMP) layer shows the
    # behaviour the import guards against: torch runs on more threads
    env['NUMBA_THREADING_LAYER'] = 'omp'
    layer, threads = _run(env)
    assert layer == 'omp' and int(threads) > 1, (layer, threads)
