"""Keep numba's parallel kernels from changing torch's thread count.

mmdet3d's KITTI evaluation runs a ``numba.jit(parallel=True)`` kernel
(``d3_box_overlap_kernel``). With numba's default OpenMP threading layer
that first parallel call starts an OpenMP team of one thread per core and
leaves the process-wide OpenMP thread count at that size, which torch (built
on the same GNU OpenMP runtime) then uses: ``torch.get_num_threads()`` goes
from 1 to 2 on this 2-core machine after the first validation of a training
run started with ``OMP_NUM_THREADS=1``, and every later training step runs
on two threads. Beside another job that oversubscribes the cores; measured
here, a training step went from 2.2 s to 5.3 s after the validation at
iteration 500 of the released model's run.

numba's ``workqueue`` layer runs the same kernels on its own threads and
leaves OpenMP alone, so it is selected when the user has not chosen a
layer (``NUMBA_THREADING_LAYER``) and numba has not started one yet.
"""
import os


def use_workqueue_threading_layer() -> bool:
    """Select numba's ``workqueue`` threading layer.

    Returns:
        bool: Whether it was selected: False when ``NUMBA_THREADING_LAYER``
        is set, numba is not installed, or its threading layer is already
        running (then nothing is changed).
    """
    if os.environ.get('NUMBA_THREADING_LAYER'):
        return False
    try:
        import numba
        from numba.np.ufunc import parallel
    except ImportError:
        return False
    if getattr(parallel, '_is_initialized', False):
        return False
    numba.config.THREADING_LAYER = 'workqueue'
    return True
