"""Ground truth read from a batch of DfM data samples."""
from typing import List, Sequence, Tuple

from mmdet3d.structures import CameraInstance3DBoxes
from torch import Tensor


def camera_gt_instances(
    batch_data_samples: Sequence
) -> Tuple[List[CameraInstance3DBoxes], List[Tensor]]:
    """Per-sample camera boxes and labels, without ignored labels (< 0,
    e.g. DontCare).

    Args:
        batch_data_samples (Sequence[Det3DDataSample]): Samples with
            ``gt_instances_3d`` (``bboxes_3d``, ``labels_3d``).

    Returns:
        tuple: the boxes (list of ``CameraInstance3DBoxes``) and labels
        (list of ``(M_i,)`` long tensors).

    Raises:
        ValueError: A sample's boxes are not camera boxes.
    """
    boxes, labels = [], []
    for i, sample in enumerate(batch_data_samples):
        gt = sample.gt_instances_3d
        if not isinstance(gt.bboxes_3d, CameraInstance3DBoxes):
            raise ValueError(
                f'gt_instances_3d.bboxes_3d of data sample {i} is '
                f'{type(gt.bboxes_3d).__name__}; DfM needs '
                'CameraInstance3DBoxes (dataset box_type_3d="Camera")')
        keep = gt.labels_3d >= 0
        boxes.append(gt.bboxes_3d[keep])
        labels.append(gt.labels_3d[keep])
    return boxes, labels


def stack_pixel_maps(batch_data_samples: Sequence, key: str,
                     img_hw: Tuple[int, int]) -> Tensor:
    """``(B, H, W)`` stack of a per-sample ``(h_i, w_i)`` map (e.g.
    ``gt_depth_map``), padded with zeros at the bottom/right to the batch
    input size, as the data preprocessor pads the images.

    Args:
        batch_data_samples (Sequence[Det3DDataSample]): The samples.
        key (str): The data sample field.
        img_hw (tuple[int, int]): ``(H, W)`` of the batch input.

    Returns:
        Tensor: ``(B, H, W)`` of the maps' dtype.
    """
    maps = []
    for i, sample in enumerate(batch_data_samples):
        if key not in sample:
            raise ValueError(f'data sample {i} has no {key!r} (PackDfMInputs '
                             'keys must include depth_map and fg_mask for '
                             'training)')
        value = sample.get(key)
        if value.dim() != 2 or value.shape[0] > img_hw[0] or (value.shape[1]
                                                              > img_hw[1]):
            raise ValueError(
                f'{key} of data sample {i} has shape {tuple(value.shape)}, '
                f'expected (H, W) within the batch input {tuple(img_hw)}')
        maps.append(value)
    out = maps[0].new_zeros((len(maps), *img_hw))
    for i, value in enumerate(maps):
        out[i, :value.shape[0], :value.shape[1]] = value
    return out
