"""The depth pictures of a DfM prediction, in the original image
geometry: the depth map (inverse-depth colours and a colour bar in
metres), its error against the LiDAR depth and the fusion weight map (the
paper's Fig. 5)."""
from typing import Dict, Tuple

import cv2
import numpy as np

from .colors import depth_to_rgb, dilate_sparse, error_to_rgb, weight_to_rgb
from .image_geometry import map_to_original_image
from .inputs import current_aug_mat
from .legends import (add_depth_colorbar, add_error_colorbar, put_text,
                      text_scale)

#: Default depth range of the depth colours (metres): the paper's KITTI
#: depth bins.
DEFAULT_DEPTH_RANGE = (2.0, 59.6)
#: Absolute depth errors are clipped here in the error picture (metres).
DEFAULT_MAX_DEPTH_ERROR = 5.0


def original_depth(data_sample,
                   ori_hw: Tuple[int, int]) -> Tuple[np.ndarray, np.ndarray]:
    """The predicted depth on the original current image.

    Args:
        data_sample (Det3DDataSample): with ``pred_depth_map`` ``(h, w)``
            (on the augmented image) and the pipeline's ``img_aug_mat``.
        ori_hw: ``(H, W)`` of the original image.

    Returns:
        tuple: ``(H, W)`` float32 depth (metres) and ``(H, W)`` bool mask
        of the pixels with a prediction (:func:`map_to_original_image`).
    """
    return map_to_original_image(data_sample.pred_depth_map.cpu().numpy(),
                                 current_aug_mat(data_sample.metainfo), ori_hw)


def depth_picture(depth: np.ndarray, valid: np.ndarray,
                  depth_range: Tuple[float, float]) -> np.ndarray:
    """The depth picture: inverse-depth colours (:func:`depth_to_rgb`,
    near = bright, grey where ``~valid``) with their labelled colour bar.

    Args:
        depth: ``(H, W)`` metres.
        valid: ``(H, W)`` bool.
        depth_range: ``(min, max)`` metres of the colours.

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    return add_depth_colorbar(
        depth_to_rgb(depth, valid, depth_range), depth_range)[0]


def depth_error_picture(image: np.ndarray, depth_error: Dict,
                        max_depth_error: float) -> np.ndarray:
    """The depth-error picture: ``|depth - LiDAR depth|`` of
    :func:`depth_abs_error` on its LiDAR pixels (each spread to its 3x3
    or larger neighbourhood, the largest error winning, so they stay
    visible when shrunk), clipped at ``max_depth_error``, over the
    dimmed grey image, with a colour bar and the frame's median error.

    Args:
        image: ``(H, W, 3)`` uint8 RGB original current image.
        depth_error: :func:`depth_abs_error` on that image (``error``,
            ``valid``, ``median_m``, ``num_pixels``).
        max_depth_error: clip of the error colours (metres).

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    height, width = image.shape[:2]
    gray = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    background = np.repeat(
        np.round(gray * 0.35).astype(np.uint8)[..., None], 3, axis=2)
    error, valid = dilate_sparse(depth_error['error'], depth_error['valid'],
                                 max(1, int(round(width / 800))))
    picture = error_to_rgb(error, valid, max_depth_error, background)
    picture = add_error_colorbar(picture, max_depth_error)[0]
    scale = text_scale(height) * 1.2
    if depth_error['num_pixels']:
        text = (f'median {depth_error["median_m"]:.2f} m '
                f'({depth_error["num_pixels"]} LiDAR px)')
    else:
        text = 'no LiDAR point on a predicted pixel'
    (text_w, text_h), baseline = cv2.getTextSize(text,
                                                 cv2.FONT_HERSHEY_SIMPLEX,
                                                 scale, 1)
    picture[:text_h + baseline + 12, :text_w + 16] = (24, 24, 24)
    put_text(picture, text, (8, text_h + 6), scale, (255, 255, 255))
    return picture


def fusion_picture(image: np.ndarray, data_sample,
                   fusion_stride: int) -> np.ndarray:
    """The fusion-weight picture: the stereo weight (white = 1, matching;
    black = 0, monocular; dark red = not predicted) above the image, as in
    the paper's Fig. 5.

    Args:
        image: ``(H, W, 3)`` uint8 RGB original current image.
        data_sample (Det3DDataSample): with ``pred_fusion_weight`` (on
            the stride-``fusion_stride`` grid of the augmented image),
            ``pred_depth_map`` and the pipeline's ``img_aug_mat``.
        fusion_stride: stride of ``pred_fusion_weight`` on the input image.

    Returns:
        ``(2H, W, 3)`` uint8 RGB.
    """
    weight, valid = map_to_original_image(
        data_sample.pred_fusion_weight.cpu().numpy(),
        current_aug_mat(data_sample.metainfo),
        image.shape[:2],
        stride=fusion_stride,
        valid_hw=tuple(data_sample.pred_depth_map.shape))
    return np.concatenate([weight_to_rgb(weight, valid), image], axis=0)
