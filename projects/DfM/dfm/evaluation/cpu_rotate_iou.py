"""CPU replacement for the rotated BEV overlap of mmdet3d's KITTI evaluation.

mmdet3d's ``kitti_utils/rotate_iou.py`` implements ``rotate_iou_gpu_eval``
as a numba CUDA kernel that is compiled when the module is imported, so on a
machine without a usable CUDA driver the import raises ``CudaSupportError``
and ``KittiMetric`` cannot compute its BEV and 3D APs (numba's CUDA simulator
imports but returns wrong overlaps, e.g. for identical boxes).
``kitti_utils.eval`` imports that function lazily, inside
``bev_box_overlap`` and ``d3_box_overlap``
(``from .rotate_iou import rotate_iou_gpu_eval``), so placing a module object
under the name ``mmdet3d.evaluation.functional.kitti_utils.rotate_iou`` in
``sys.modules`` makes the unchanged evaluation code use it.

:func:`install_cpu_rotate_iou` does that when mmdet3d's kernel cannot run
(no CUDA device for torch, numba's CUDA unavailable, or numba's simulator
enabled). ``import dfm`` calls it, so a config with
``custom_imports = dict(imports=['dfm'])`` makes ``KittiMetric`` and
mmdet3d's own ``tools/test.py`` work on CPU.

Box convention of ``rotate_iou_gpu_eval`` (read off its kernel, and checked
against that kernel run by numba's simulator on generic boxes): a row is
``(cx, cy, dx, dy, angle)`` and the corner at local offset ``(a, b)`` is
``(cx + a cos + b sin, cy - a sin + b cos)``, i.e. the box is rotated by
``-angle`` in the usual counter-clockwise sense ("clockwise when positive").
``mmcv.ops.box_iou_rotated`` (``clockwise=True``) and
:func:`dfm.geometry.rotated_boxes.rotated_intersection_2d` rotate by
``+angle``, so the angle is negated before calling the latter.
``mmcv.ops.box_iou_rotated`` itself is not used: its CPU version returns
wrong overlaps for some nearly identical boxes (e.g. 1/3 instead of 1 for a
box and its float32 round trip), which would make ground truth fed back as
predictions score below 100 AP.
"""
import sys
import types
from typing import Optional, Union

import numpy as np
import torch
from mmengine.logging import print_log

from ..geometry import rotated_intersection_2d

ROTATE_IOU_MODULE = 'mmdet3d.evaluation.functional.kitti_utils.rotate_iou'
KITTI_UTILS_PACKAGE = 'mmdet3d.evaluation.functional.kitti_utils'
KITTI_EVAL_MODULE = 'mmdet3d.evaluation.functional.kitti_utils.eval'
CPU_MODULE_MARKER = '__dfm_cpu_rotate_iou__'

# Upper bound on the number of (box, query box) candidates tested at once,
# which bounds the memory of the circumcircle prefilter.
_PAIRS_PER_CHUNK = 1 << 22


def _as_boxes(boxes: Union[np.ndarray, torch.Tensor], name: str) -> np.ndarray:
    """Validate rotated boxes and return them as a float64 ``(N, 5)`` array
    of float32-rounded values (the CUDA kernel's inputs are float32)."""
    if isinstance(boxes, torch.Tensor):
        boxes = boxes.detach().cpu().numpy()
    arr = np.asarray(boxes, dtype=np.float32).astype(np.float64)
    if arr.ndim != 2 or arr.shape[1] != 5:
        raise ValueError(f'{name}: expected rotated boxes of shape (N, 5) '
                         '(cx, cy, dx, dy, angle), got shape '
                         f'{tuple(arr.shape)}')
    if not np.isfinite(arr).all():
        raise ValueError(f'{name}: contains non-finite values')
    # KITTI's DontCare labels carry dimensions -1: with both sizes negative
    # the CUDA kernel's corners (+-dx/2, +-dy/2) are the same rectangle as
    # with their absolute values, so those boxes are taken as such.
    negative = arr[:, 2:4] < 0
    if (negative[:, 0] != negative[:, 1]).any():
        raise ValueError(f'{name}: box sizes (columns 2, 3) must have the '
                         'same sign (both negative only for DontCare)')
    arr[:, 2:4] = np.abs(arr[:, 2:4])
    return arr


def _candidate_pairs(boxes: np.ndarray, query_boxes: np.ndarray) -> np.ndarray:
    """Indices ``(P, 2)`` of the pairs whose circumcircles touch; every other
    pair has no intersection."""
    radius = 0.5 * np.hypot(boxes[:, 2], boxes[:, 3])
    q_radius = 0.5 * np.hypot(query_boxes[:, 2], query_boxes[:, 3])
    rows_per_chunk = max(1, _PAIRS_PER_CHUNK // len(query_boxes))
    pairs = []
    for start in range(0, len(boxes), rows_per_chunk):
        stop = start + rows_per_chunk
        dist = np.hypot(boxes[start:stop, None, 0] - query_boxes[None, :, 0],
                        boxes[start:stop, None, 1] - query_boxes[None, :, 1])
        reach = radius[start:stop, None] + q_radius[None, :]
        # the margin keeps touching boxes (and rounding) on the safe side
        rows, cols = np.nonzero(dist <= reach * (1 + 1e-6) + 1e-6)
        pairs.append(np.stack([rows + start, cols], axis=1))
    return np.concatenate(pairs, axis=0)


#: Why the CPU overlaps are installed (logged at their first use), or None
#: while mmdet3d's own module is in place.
_install_reason: Optional[str] = None
_first_use_logged = False


def _log_first_use() -> None:
    """Log, once per process, that mmdet3d's KITTI evaluation computes its
    rotated overlaps here (only when it was installed in mmdet3d's place,
    not for direct calls)."""
    global _first_use_logged
    if _install_reason is None or _first_use_logged:
        return
    _first_use_logged = True
    print_log(
        'mmdet3d KITTI evaluation: rotated BEV overlaps use '
        f'dfm.evaluation.rotate_iou_cpu_eval ({_install_reason})',
        logger='current')


def rotate_iou_cpu_eval(boxes: Union[np.ndarray, torch.Tensor],
                        query_boxes: Union[np.ndarray, torch.Tensor],
                        criterion: int = -1,
                        device_id: int = 0) -> np.ndarray:
    """Overlaps of rotated BEV boxes on CPU, a drop-in replacement for
    mmdet3d's ``kitti_utils.rotate_iou.rotate_iou_gpu_eval``.

    Same inputs, outputs and criteria as the CUDA kernel. The intersection
    areas are exact polygon clipping in float64
    (:func:`dfm.geometry.rotated_boxes.rotated_intersection_2d`),
    evaluated only for the pairs whose circumcircles touch.

    Args:
        boxes: ``(N, 5)`` boxes ``(cx, cy, dx, dy, angle)``, the angle
            clockwise when positive (see the module docstring).
        query_boxes: ``(K, 5)`` boxes, same format.
        criterion: ``-1``: IoU ``inter / (area_q + area_b - inter)``;
            ``0``: ``inter / area_q``; ``1``: ``inter / area_b``; any other
            value: the intersection area itself. ``area_q`` is the area
            ``dx * dy`` of the query box, ``area_b`` that of the box (the
            kernel evaluates ``(query_boxes[k], boxes[n])``). A zero
            denominator (degenerate boxes) gives 0 instead of the kernel's
            NaN.
        device_id: accepted for signature compatibility with the CUDA
            version; there is no device to select on CPU.

    Returns:
        ``(N, K)`` float32 array; entry ``[n, k]`` relates ``boxes[n]`` and
        ``query_boxes[k]``.
    """
    _log_first_use()
    boxes = _as_boxes(boxes, 'boxes')
    query_boxes = _as_boxes(query_boxes, 'query_boxes')
    overlaps = np.zeros((len(boxes), len(query_boxes)), dtype=np.float64)
    if len(boxes) == 0 or len(query_boxes) == 0:
        return overlaps.astype(np.float32)
    pairs = _candidate_pairs(boxes, query_boxes)
    if len(pairs) == 0:
        return overlaps.astype(np.float32)
    box = torch.from_numpy(boxes[pairs[:, 0]])
    query = torch.from_numpy(query_boxes[pairs[:, 1]])
    # rotated_intersection_2d rotates by +angle, the kernel by -angle
    flip = box.new_tensor([1., 1., 1., 1., -1.])
    with torch.no_grad():
        inter = rotated_intersection_2d(query * flip, box * flip).numpy()
    box, query = box.numpy(), query.numpy()
    area_q = query[:, 2] * query[:, 3]
    area_b = box[:, 2] * box[:, 3]
    if criterion == -1:
        denominator = area_q + area_b - inter
    elif criterion == 0:
        denominator = area_q
    elif criterion == 1:
        denominator = area_b
    else:
        denominator = np.ones_like(inter)
    value = np.divide(
        inter, denominator, out=np.zeros_like(inter), where=denominator > 0)
    overlaps[pairs[:, 0], pairs[:, 1]] = value
    return overlaps.astype(np.float32)


def cuda_rotate_iou_usable() -> bool:
    """Whether mmdet3d's numba CUDA ``rotate_iou_gpu_eval`` can run here:
    torch sees a CUDA device, numba's CUDA driver is available and numba's
    CUDA simulator (which gives wrong overlaps) is off."""
    if not torch.cuda.is_available():
        return False
    from numba import config, cuda
    if config.ENABLE_CUDASIM:
        return False
    return bool(cuda.is_available())


def _is_cpu_module(module: Optional[types.ModuleType]) -> bool:
    return getattr(module, CPU_MODULE_MARKER, False) is True


def _build_cpu_module() -> types.ModuleType:
    module = types.ModuleType(
        ROTATE_IOU_MODULE,
        'CPU stand-in for mmdet3d\'s numba CUDA rotate_iou module, '
        'installed by dfm.evaluation.install_cpu_rotate_iou.')
    module.__package__ = KITTI_UTILS_PACKAGE
    module.rotate_iou_gpu_eval = rotate_iou_cpu_eval
    module.rotate_iou_cpu_eval = rotate_iou_cpu_eval
    setattr(module, CPU_MODULE_MARKER, True)
    return module


def install_cpu_rotate_iou(force: bool = False) -> bool:
    """Make mmdet3d's KITTI evaluation use :func:`rotate_iou_cpu_eval` when
    its numba CUDA kernel cannot run.

    Puts a module exposing ``rotate_iou_gpu_eval = rotate_iou_cpu_eval`` in
    ``sys.modules`` under ``mmdet3d.evaluation.functional.kitti_utils.
    rotate_iou`` (replacing the real module if it was already imported, e.g.
    under numba's CUDA simulator), sets it as the ``rotate_iou`` attribute of
    the ``kitti_utils`` package if that is imported, and rebinds
    ``rotate_iou_gpu_eval`` in ``kitti_utils.eval`` if that module holds the
    name at module level. Works before or after mmdet3d's evaluation modules
    are imported, imports nothing of mmdet3d itself, and is idempotent. It
    logs nothing: an INFO line says so once, when the evaluation first
    computes overlaps with it (so ``import dfm`` stays silent).

    Args:
        force: install even where the CUDA kernel is usable.

    Returns:
        True if the CPU implementation is in place after the call, False if
        mmdet3d's CUDA kernel is kept.
    """
    current = sys.modules.get(ROTATE_IOU_MODULE)
    if _is_cpu_module(current):
        return True
    if not force and cuda_rotate_iou_usable():
        return False
    module = _build_cpu_module()
    sys.modules[ROTATE_IOU_MODULE] = module
    package = sys.modules.get(KITTI_UTILS_PACKAGE)
    if package is not None:
        package.rotate_iou = module
    eval_module = sys.modules.get(KITTI_EVAL_MODULE)
    if eval_module is not None and hasattr(eval_module, 'rotate_iou_gpu_eval'):
        eval_module.rotate_iou_gpu_eval = rotate_iou_cpu_eval
    global _install_reason
    _install_reason = ('on request'
                       if force else 'numba CUDA kernel unusable here')
    return True
