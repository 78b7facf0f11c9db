"""Where ``DfMDetector`` takes the ego-motion from at test time
(``pose_source``), and the geometric source: ``cur2prev`` estimated from the
images by :func:`~dfm.geometry.estimate_cur2prev_geometric` on the model's
own depth.

The geometric source runs in two passes over one set of 2D features (the
backbone and neck run once, on every frame):

1. the static fallback (every preceding frame's features replaced by the
   current one's, the identity motion: what the model sees for a sample
   with no preceding frame) through the cost volume, the 3D aggregation and
   the depth head gives the current depth without motion evidence, and
   the spread of its distribution: pixels where the network is unsure
   (spread >= ``max_depth_rel_std`` of the depth) are left out;
2. per preceding frame, SIFT matches + the epipolar estimate (or PnP) +
   direct alignment on the two images (the data preprocessor's
   normalization undone, cropped to the un-padded image) with that depth
   gives ``cur2prev``; the detector then warps with it (every frame, as a
   pose-free model does) for the full network.

Pass 1 costs one more cost volume, aggregation and depth head (not the 2D
features, the voxels, the BEV network or the anchor head); the estimator
(OpenCV, seconds a pair on a CPU) dominates the time.
"""
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
from mmdet3d.structures.det3d_data_sample import SampleList
from torch import Tensor

from ...geometry import estimate_cur2prev_geometric
from ...geometry.geometric_pose import FEATURE_ESTIMATORS
from ...structures import BatchGeometry
from ..pose.photometric import denormalize_images

#: the ``pose_source`` choices of ``DfMDetector``
POSE_SOURCES = ('given', 'learned', 'geometric')
#: PnP on the network's dense depth: a keypoint's 5x5 depth window may
#: spread by 15 % (PnP's default 5 % drops LiDAR's occlusion boundaries,
#: but also most keypoints on a predicted depth's smooth slopes: on a
#: synthetic val pair of the released model 15 of 135 matches were kept,
#: 68 with 15 %)
PNP_CFG = dict(depth_max_rel_range=0.15)
_NAME = 'DfMDetector'


def default_features_cfg(features: str) -> dict:
    """The estimator keywords of ``features`` when none are given:
    :data:`PNP_CFG` for ``'pnp'``, none for ``'epipolar'``."""
    return dict(PNP_CFG) if features == 'pnp' else {}


def confident_depth(depth: Tensor, spread: Tensor,
                    max_rel_std: Optional[float]) -> Tensor:
    """``depth`` where its ``spread`` is below ``max_rel_std`` of it, else
    0 (no depth); every pixel with ``max_rel_std=None``."""
    if max_rel_std is None:
        return depth
    return torch.where(spread < max_rel_std * depth, depth,
                       torch.zeros_like(depth))


#: ``(frames, geometry) -> (B, H, W)`` depth map of the network and the
#: ``(B, H, W)`` spread (standard deviation) of its distribution
DepthFn = Callable[[Dict[str, Tensor], BatchGeometry], Tuple[Tensor, Tensor]]


def resolve_pose_source(pose_source: Optional[str], mode: str,
                        has_pose_head: bool) -> str:
    """The checked test-time pose source of a detector.

    Args:
        pose_source (str, optional): One of :data:`POSE_SOURCES`; None: the
            model's own (``'learned'`` with a pose head, else ``'given'``).
        mode (str): The fusion mode (``'mono_only'`` reads no pose).
        has_pose_head (bool): Whether the detector has a ``pose_head``.

    Returns:
        str: The pose source.

    Raises:
        ValueError: An unknown source, ``'learned'`` without a pose head,
            or ``'geometric'`` in ``'mono_only'`` mode.
    """
    if pose_source is None:
        return 'learned' if has_pose_head else 'given'
    if pose_source not in POSE_SOURCES:
        raise ValueError(f'{_NAME}: pose_source must be one of '
                         f'{POSE_SOURCES}, got {pose_source!r}')
    if pose_source == 'learned' and not has_pose_head:
        raise ValueError(f"{_NAME}: pose_source 'learned' needs a pose_head "
                         '(this model has none)')
    if pose_source == 'geometric' and mode == 'mono_only':
        raise ValueError(f"{_NAME}: mode 'mono_only' uses no ego-motion: "
                         "pose_source 'geometric' needs a stereo path")
    return pose_source


def build_pose_sources(
    pose_source: Optional[str], geometric_pose: Optional[dict], mode: str,
    pose_head: Optional[dict]
) -> Tuple[str, str, Optional['GeometricPoseSource']]:
    """A detector's pose sources: training's (the model's own), test
    time's (:func:`resolve_pose_source`) and its ``GeometricPoseSource``.

    Args:
        pose_source (str, optional): ``'given'`` (the metainfo
            ``cur2prev``), ``'learned'`` (the pose head's prediction) or
            ``'geometric'`` (the module docstring); None: the model's own.
        geometric_pose (dict, optional): :class:`GeometricPoseSource`
            arguments; only with ``pose_source='geometric'``.
        mode (str): The fusion mode.
        pose_head (dict, optional): The pose head's config.

    Returns:
        tuple: The training and test pose sources, and the
        :class:`GeometricPoseSource` (None unless ``'geometric'``).

    Raises:
        ValueError: :func:`resolve_pose_source`'s, or ``geometric_pose``
            with another source.
    """
    has_head = pose_head is not None
    source = resolve_pose_source(pose_source, mode, has_head)
    if geometric_pose is not None and source != 'geometric':
        raise ValueError(f'{_NAME}: geometric_pose is read only with '
                         f"pose_source='geometric', got {source!r}")
    return (resolve_pose_source(None, mode, has_head), source,
            GeometricPoseSource(
                **(geometric_pose or {})) if source == 'geometric' else None)


def static_fallback(frames: Dict[str, Tensor], match_key: str,
                    geometry: BatchGeometry) -> Tuple[Dict, BatchGeometry]:
    """The frames and geometry of the static fallback (pass 1).

    Args:
        frames (dict[str, Tensor]): :func:`frame_features`' output; its
            ``match_key`` entry is ``(B, N+1, C, h, w)``.
        match_key (str): The features the cost volume samples.
        geometry (BatchGeometry): The batch's geometry.

    Returns:
        tuple: the frames with every preceding ``match_key`` feature the
        current one's, and the geometry warping them with the identity (all
        frames valid, the current ``cam2img`` for every frame).
    """
    feats = frames[match_key]
    frames = dict(frames, **{match_key: feats[:, :1].expand_as(feats)})
    cam2img = geometry.cam2img[:, :1].expand_as(geometry.cam2img)
    identity = torch.eye(
        4, dtype=torch.float64,
        device=cam2img.device).expand(*geometry.pose_known.shape, 4, 4)
    static = BatchGeometry(
        cam2img=cam2img.contiguous(),
        img_shape=geometry.img_shape,
        static_camera=torch.ones_like(geometry.static_camera),
        pose_known=torch.ones_like(geometry.pose_known),
        given_cur2prev=None,
        cur2prev_exact=None,
        warp_cur2prev=identity.contiguous(),
        warp_valid=torch.ones_like(geometry.pose_known))
    return frames, static


def image_region(metainfo: dict, padded_hw: Sequence[int]) -> Tuple[int, ...]:
    """``(top, left, bottom, right)`` of the input image within the padded
    network input: the original ``ori_shape`` mapped by ``img_aug_mat[0]``
    (crop, resize), clipped to the input; the whole input when either key is
    absent."""
    height, width = int(padded_hw[0]), int(padded_hw[1])
    if 'ori_shape' not in metainfo or 'img_aug_mat' not in metainfo:
        return 0, 0, height, width
    ori_h, ori_w = metainfo['ori_shape'][:2]
    aug = np.asarray(metainfo['img_aug_mat'][0], dtype=np.float64)
    corners = aug @ np.array([[0, ori_w], [0, ori_h], [1, 1]], np.float64)
    xs, ys = corners[0] / corners[2], corners[1] / corners[2]
    top, bottom = (int(np.clip(np.round(v), 0, height)) for v in sorted(ys))
    left, right = (int(np.clip(np.round(v), 0, width)) for v in sorted(xs))
    return top, left, bottom, right


def _shifted(cam2img: np.ndarray, top: int, left: int) -> np.ndarray:
    """``cam2img`` of the image cropped at ``(top, left)``."""
    shift = np.eye(4)
    shift[0, 2], shift[1, 2] = -left, -top
    return shift @ cam2img


def _to_uint8(imgs: Tensor, normalization: Tuple[Tensor, Tensor]) -> Tensor:
    """``(..., H, W, 3)`` uint8 images of the preprocessor's normalized
    ``(..., 3, H, W)`` ones (in the preprocessor's channel order)."""
    mean, std = (v.flatten().tolist() for v in normalization)
    rgb = denormalize_images(imgs.float(), mean, std)
    return (rgb * 255).round().to(torch.uint8).movedim(-3, -1)


class GeometricPoseSource:
    """Per-sample ``cur2prev`` by :func:`estimate_cur2prev_geometric` (the
    module docstring gives the two passes).

    Args:
        refine_given (bool): Where a sample has a given (known) pose,
            refine it as a second start of the direct alignment (the
            estimator's ``init_cur2prev``; the lower photometric cost
            wins). Defaults to False: the pose from the images alone.
        features (str): The estimator's ``features``: ``'epipolar'`` (the
            rotation from every match, the length from the trusted depth)
            or ``'pnp'``. Defaults to ``'epipolar'``: on the released
            model's depth PnP's matches gather on far, textured surfaces
            whose depth the network gets wrong (README, "Geometric pose
            from the model's depth").
        features_cfg (dict, optional): Keyword arguments of that estimator.
            Defaults to :data:`PNP_CFG` for ``'pnp'``, none for
            ``'epipolar'``.
        max_depth_rel_std (float, optional): Only pixels whose depth
            distribution has a standard deviation below this fraction of
            its expected depth are used (the depth where the network is
            sure of it); None uses every pixel. Defaults to 0.2.
        refine_cfg (dict, optional): Keyword arguments of
            :func:`~dfm.geometry.refine_cur2prev_photometric`.
        refine_min_inlier_ratio (float): The estimator's check of a
            refined pose against the feature matches; 0 accepts every
            refinement. Defaults to 0.95.
    """

    def __init__(self,
                 refine_given: bool = False,
                 features: str = 'epipolar',
                 features_cfg: Optional[dict] = None,
                 max_depth_rel_std: Optional[float] = 0.2,
                 refine_cfg: Optional[dict] = None,
                 refine_min_inlier_ratio: float = 0.95) -> None:
        if features not in FEATURE_ESTIMATORS:
            raise ValueError(f'{_NAME}: geometric_pose.features must be one '
                             f'of {tuple(FEATURE_ESTIMATORS)}, got '
                             f'{features!r}')
        if max_depth_rel_std is not None and not max_depth_rel_std > 0:
            raise ValueError(f'{_NAME}: geometric_pose.max_depth_rel_std must '
                             f'be > 0 or None, got {max_depth_rel_std!r}')
        self.refine_given = bool(refine_given)
        self.features = features
        self.features_cfg = default_features_cfg(
            features) if features_cfg is None else features_cfg
        self.max_depth_rel_std = max_depth_rel_std
        self.refine_cfg = refine_cfg
        self.refine_min_inlier_ratio = float(refine_min_inlier_ratio)

    def predict(self, frames: Dict[str, Tensor], match_key: str,
                geometry: BatchGeometry, imgs: Tensor, static_depth: DepthFn,
                normalization: Tuple[Tensor, Tensor],
                samples: SampleList) -> Tuple[Dict, BatchGeometry]:
        """The batch's geometric pose and the geometry warping with it.

        Args:
            frames (dict[str, Tensor]): The batch's 2D features.
            match_key (str): The features the cost volume samples.
            geometry (BatchGeometry): The batch's geometry.
            imgs (Tensor): ``(B, N+1, 3, H, W)`` normalized input images.
            static_depth (Callable): ``(frames, geometry) -> (B, H, W)``
                depth map of the network and its spread (pass 1).
            normalization (tuple[Tensor, Tensor]): The data preprocessor's
                ``(mean, std)``.
            samples (list[Det3DDataSample]): The batch's samples (their
                metainfo ``ori_shape`` and ``img_aug_mat`` locate the
                un-padded image); each gets ``pred_pose_source``, the
                estimator's ``info['source']`` per preceding frame.

        Returns:
            tuple: ``dict(cur2prev_pred=(B, N, 4, 4) float64)`` and the
            geometry of :meth:`BatchGeometry.with_predicted_pose` (every
            frame warped).
        """
        with torch.no_grad():
            depth, spread = static_depth(
                *static_fallback(frames, match_key, geometry))
        depth = confident_depth(depth, spread, self.max_depth_rel_std)
        uint8 = _to_uint8(imgs[:, :geometry.num_prev + 1], normalization)
        cur2prev, sources = self._estimate(uint8.cpu().numpy(),
                                           depth.double().cpu().numpy(),
                                           geometry, samples)
        for sample, source in zip(samples, sources):
            sample.pred_pose_source = source
        cur2prev = torch.as_tensor(cur2prev, device=geometry.cam2img.device)
        return dict(cur2prev_pred=cur2prev), geometry.with_predicted_pose(
            cur2prev, warp_all_frames=True)

    def _estimate(self, imgs: np.ndarray, depth: np.ndarray,
                  geometry: BatchGeometry,
                  samples: SampleList) -> Tuple[np.ndarray, List[List[str]]]:
        """``(B, N, 4, 4)`` poses and their sources of uint8 ``(B, N+1, H,
        W, 3)`` images and ``(B, H, W)`` depth maps.

        A Python loop over the pairs: OpenCV's SIFT and RANSAC take one
        image pair at a time. Samples of a static camera (the current frame
        standing in for the preceding ones) get the identity, source
        ``'static'``, with no estimate; a failed estimate is the identity,
        source ``'fallback'``, with the estimator's warning.
        """
        cam2img = geometry.cam2img.cpu().numpy()
        static = geometry.static_camera.cpu().numpy()
        known = geometry.pose_known.cpu().numpy()
        given = None if geometry.given_cur2prev is None else \
            geometry.given_cur2prev.cpu().numpy()
        out = np.tile(np.eye(4), (*known.shape, 1, 1))
        sources = []
        for i, sample in enumerate(samples):
            if static[i]:
                sources.append(['static'] * known.shape[1])
                continue
            top, left, bottom, right = image_region(sample.metainfo,
                                                    depth.shape[1:])
            crop = (slice(top, bottom), slice(left, right))
            sources.append([])
            for j in range(known.shape[1]):
                init = given[i, j] if (self.refine_given and given is not None
                                       and known[i, j]) else None
                out[i, j], info = estimate_cur2prev_geometric(
                    np.ascontiguousarray(imgs[i, 0][crop]),
                    np.ascontiguousarray(imgs[i, j + 1][crop]),
                    depth[i][crop],
                    _shifted(cam2img[i, 0], top, left),
                    _shifted(cam2img[i, j + 1], top, left),
                    init_cur2prev=init,
                    on_failure='identity',
                    features=self.features,
                    features_cfg=self.features_cfg,
                    refine_cfg=self.refine_cfg,
                    refine_min_inlier_ratio=self.refine_min_inlier_ratio)
                sources[-1].append(info['source'])
        return out, sources
