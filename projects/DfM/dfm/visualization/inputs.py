"""The inputs of the DfM pictures, validated: camera-frame points and
boxes, the boxes a prediction keeps, and a DfM sample's metainfo (its
per-frame projections and the augmentation of its current image)."""
from typing import Optional, Sequence

import numpy as np
import torch
from mmdet3d.structures import CameraInstance3DBoxes
from mmengine.structures import InstanceData

from ..geometry import lift_pixel_matrix


def as_points(points: Optional[np.ndarray], name: str) -> Optional[np.ndarray]:
    """``(P, 3)`` float64 camera-frame points of ``(P, 3+)`` ``points``
    (extra columns dropped), or None.

    Raises:
        ValueError: ``points`` is not ``(P, 3+)``.
    """
    if points is None:
        return None
    array = np.asarray(points, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] < 3:
        raise ValueError(f'{name}: expected (P, 3+) points in the camera '
                         f'frame, got shape {array.shape}')
    return array[:, :3]


def as_camera_boxes(boxes, name: str) -> CameraInstance3DBoxes:
    """``boxes`` (``CameraInstance3DBoxes`` or an ``(M, 7)`` array: x, y, z
    bottom centre, l, h, w, yaw in the camera frame) as camera boxes.

    Raises:
        ValueError: an array that is not ``(M, 7)``.
    """
    if isinstance(boxes, CameraInstance3DBoxes):
        return boxes
    array = np.asarray(boxes, dtype=np.float32)
    if array.ndim != 2 or array.shape[1] != 7:
        raise ValueError(f'{name}: expected CameraInstance3DBoxes or an '
                         '(M, 7) array (x, y, z bottom centre, l, h, w, yaw '
                         f'in the camera frame), got shape {array.shape}')
    return CameraInstance3DBoxes(array.reshape(-1, 7))


def camera_boxes_of(
        instances: InstanceData,
        keep: Optional[np.ndarray] = None) -> CameraInstance3DBoxes:
    """The ``bboxes_3d`` of ``instances`` on the CPU, detached, as camera
    boxes.

    Args:
        instances: with ``bboxes_3d`` ``(M, 7)``.
        keep: ``(M,)`` bool: only these boxes (None: all).

    Returns:
        ``(M', 7)`` camera boxes.
    """
    tensor = instances.bboxes_3d.tensor.detach().cpu()
    if keep is not None:
        tensor = tensor[torch.from_numpy(keep)]
    return CameraInstance3DBoxes(tensor)


def check_tags(tags: Optional[Sequence[str]], num_boxes: int) -> None:
    """Raise ``ValueError`` unless ``tags`` is None or has one text per
    box."""
    if tags is not None and len(tags) != num_boxes:
        raise ValueError(f'tags: {len(tags)} for {num_boxes} boxes')


def is_multi_frame_sample(metainfo: dict) -> bool:
    """Whether ``metainfo`` is a DfM multi-frame sample's: ``cam2img`` is
    the per-frame ``(N+1, 4, 4)`` list rather than one matrix."""
    cam2img = metainfo.get('cam2img')
    return cam2img is not None and np.asarray(cam2img).ndim == 3


def current_aug_mat(metainfo: dict) -> np.ndarray:
    """``(3, 3)`` float64 ``img_aug_mat`` of the current frame (original
    pixel -> augmented pixel) of a DfM sample's metainfo."""
    return np.asarray(metainfo['img_aug_mat'][0], dtype=np.float64)


def original_image_projection(metainfo: dict) -> np.ndarray:
    """Projection of the sample's camera frame onto the current frame's
    original image (before the pipeline's flip / resize / crop / pad).

    The pipeline's ``cam2img[0] = A @ cam2img_ori (@ M with a flip)``, with
    ``A`` the lift of ``img_aug_mat[0]`` (conventions, "Augmentation");
    boxes are in the sample's (mirrored when flipped) camera frame, so
    ``inv(A) @ cam2img[0]`` maps them to the original image's pixels.

    Args:
        metainfo: metainfo of a DfM data sample with ``cam2img`` (N+1 of
            ``(4, 4)``) and ``img_aug_mat`` (N+1 of ``(3, 3)``).

    Returns:
        ``(4, 4)`` float64 matrix.
    """
    for key, shape in (('cam2img', (4, 4)), ('img_aug_mat', (3, 3))):
        value = metainfo.get(key)
        array = None if value is None else np.asarray(value, np.float64)
        if array is None or array.ndim != 3 or array.shape[1:] != shape:
            raise ValueError(
                f'metainfo {key}: expected the per-frame list of {shape} '
                'matrices (current frame first) of the DfM pipeline, got '
                f'{None if array is None else array.shape}')
    cam2img = np.asarray(metainfo['cam2img'][0], dtype=np.float64)
    return np.linalg.solve(
        lift_pixel_matrix(current_aug_mat(metainfo)), cam2img)
