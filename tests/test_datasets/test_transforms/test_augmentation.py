"""Multi-frame augmentation transforms: every pixel matrix against the real
pixel operation, the canonical-space identity (property-based), boxes and
points following the images, the photometric distortion (per frame or one
draw per sample), bad input."""
import copy
import os
import pickle

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from mmdet3d.registry import TRANSFORMS
from mmdet3d.structures import CameraInstance3DBoxes, LiDARInstance3DBoxes
from scipy.spatial.transform import Rotation

from dfm.datasets.transforms.augmentation import (MultiFrameBottomCrop,
                                                  MultiFramePad,
                                                  MultiFrameRandomFlip,
                                                  MultiFrameRandomResize)
from dfm.datasets.transforms.photometric_distortion import \
    MultiFramePhotoMetricDistortion
from dfm.geometry import (crop_matrix, flip_matrix, pixel_transform,
                          project_points, relative_pose, resize_matrix,
                          unproject_pixels)

HEIGHT, WIDTH = 375, 1242
#: KITTI P2 (with its baseline term), padded to 4x4.
P2 = np.array([[721.5377, 0., 609.5593, 44.85728],
               [0., 721.5377, 172.854, 0.2163791], [0., 0., 1., 0.002745884],
               [0., 0., 0., 1.]])
#: A second camera for frame 2, so that frames cannot be mixed up silently.
P2_OTHER = np.array([[728.0, 0., 601.2, 30.0], [0., 726.5, 180.3, -0.4],
                     [0., 0., 1., 0.004], [0., 0., 0., 1.]])
#: KITTI (2011_09_26) R0_rect @ Tr_velo_to_cam.
_R0 = np.array([[0.9999239, 0.00983776, -0.007445048],
                [-0.009869795, 0.9999421, -0.004278459],
                [0.007402527, 0.004351614, 0.9999631]])
_TR = np.array([[7.533745e-03, -9.999714e-01, -6.166020e-04, -4.069766e-03],
                [1.480249e-02, 7.280733e-04, -9.998902e-01, -7.631618e-02],
                [9.998621e-01, 7.523790e-03, 1.480755e-02, -2.717806e-01]])
LIDAR2CAM = np.eye(4)
LIDAR2CAM[:3, :] = _R0 @ _TR


def coordinate_image(height: int = HEIGHT, width: int = WIDTH) -> np.ndarray:
    """``(H, W, 3)`` float32 image whose pixel ``(u, v)`` holds
    ``(u, v, 1)``: after a geometric transform each pixel holds the
    original coordinates it came from (exact for bilinear interpolation of a
    linear function), and the third channel marks the padding."""
    vs, us = np.mgrid[0:height, 0:width].astype(np.float32)
    return np.stack([us, vs, np.ones_like(us)], axis=-1)


def fit_pixel_matrix(img: np.ndarray, step: int = 4):
    """Least-squares pixel matrix (original -> augmented) of an augmented
    coordinate image, from its interior (2 px away from the border, where
    cv2 replicates), independent of any transform metadata.

    Returns:
        tuple: ``(3, 3)`` matrix and the max residual in pixels.
    """
    valid = img[..., 2] > 0.5
    height, width = int(valid[:, 0].sum()), int(valid[0].sum())
    vs, us = np.mgrid[2:height - 2:step, 2:width - 2:step]
    aug = np.stack([us.ravel(), vs.ravel(), np.ones(us.size)], axis=1)
    orig = img[2:height - 2:step, 2:width - 2:step, :2].reshape(-1, 2)
    aug2orig, *_ = np.linalg.lstsq(aug, orig.astype(np.float64), rcond=None)
    residual = np.abs(aug @ aug2orig - orig).max()
    inv = np.eye(3)
    inv[:2] = aug2orig.T
    return np.linalg.inv(inv), residual


def apply_pixel_matrix(mat: np.ndarray, uv: np.ndarray) -> np.ndarray:
    return uv @ mat[:2, :2].T + mat[:2, 2]


def random_rigid(rng: np.random.Generator,
                 max_angle: float = 0.2,
                 max_shift: float = 1.0) -> np.ndarray:
    mat = np.eye(4)
    mat[:3, :3] = Rotation.from_rotvec(rng.uniform(-max_angle, max_angle,
                                                   3)).as_matrix()
    mat[:3, 3] = rng.uniform(-max_shift, max_shift, 3)
    return mat


def make_results(imgs, rng=None, cam2img=None):
    """A results dict as the multi-frame loader fills it."""
    rng = np.random.default_rng(0) if rng is None else rng
    num = len(imgs)
    if cam2img is None:
        cam2img = [P2, P2, P2_OTHER, P2][:num]
    return dict(
        img=[img.copy() for img in imgs],
        cam2img=[c.copy() for c in cam2img],
        lidar2cam=LIDAR2CAM.copy(),
        lidar2img=cam2img[0] @ LIDAR2CAM,
        cur2prev=np.stack([random_rigid(rng)
                           for _ in range(num - 1)] + [np.eye(4)])[:num - 1],
        img_aug_mat=[np.eye(3) for _ in range(num)],
        flip=False,
        img_shape=imgs[0].shape[:2],
        ori_shape=imgs[0].shape[:2])


def build(name: str, **kwargs):
    return TRANSFORMS.build(dict(type=name, **kwargs))


# --------------------------------------------------------------------------
# (1) each matrix against the pixel operation


def test_registered():
    for name in ('MultiFrameRandomFlip', 'MultiFrameRandomResize',
                 'MultiFrameBottomCrop', 'MultiFramePad',
                 'MultiFramePhotoMetricDistortion'):
        assert name in TRANSFORMS.module_dict


def test_flip_matrix_matches_pixels():
    rng = np.random.default_rng(1)
    imgs = [rng.integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8)] * 2
    results = build(
        'MultiFrameRandomFlip', prob=1.).transform(make_results(imgs))
    expected = np.array([[-1., 0., WIDTH - 1.], [0., 1., 0.], [0., 0., 1.]])
    for img, out, aug in zip(imgs, results['img'], results['img_aug_mat']):
        # the value of pixel u lands at W - 1 - u
        np.testing.assert_array_equal(out, img[:, ::-1])
        np.testing.assert_allclose(aug, expected)
    np.testing.assert_allclose(flip_matrix(WIDTH), expected)
    coord = make_results([coordinate_image()])
    assert coord['cur2prev'].shape == (0, 4, 4)
    coord = MultiFrameRandomFlip(prob=1.).transform(coord)
    fitted, residual = fit_pixel_matrix(coord['img'][0])
    assert residual < 1e-4
    np.testing.assert_allclose(fitted, expected, atol=1e-6)
    assert results['flip'] and results['flip_direction'] == 'horizontal'

    kept = MultiFrameRandomFlip(prob=0.).transform(make_results(imgs))
    np.testing.assert_array_equal(kept['img'][0], imgs[0])
    np.testing.assert_allclose(kept['cam2img'][0], P2)
    assert not kept['flip']
    # flipping twice restores the sample
    twice = MultiFrameRandomFlip(prob=1.).transform(results)
    np.testing.assert_array_equal(twice['img'][0], imgs[0])
    np.testing.assert_allclose(twice['cam2img'][0], P2, atol=1e-9)
    assert not twice['flip']


@pytest.mark.parametrize('scale', [2.0, 0.5, 1.05])
def test_resize_matrix_matches_cv2(scale):
    results = make_results([coordinate_image()] * 2)
    results = MultiFrameRandomResize((scale, scale)).transform(results)
    new_hw = (int(HEIGHT * scale + 0.5), int(WIDTH * scale + 0.5))
    assert results['img'][0].shape[:2] == new_hw == results['img_shape']
    expected = resize_matrix((HEIGHT, WIDTH), new_hw)
    np.testing.assert_allclose(
        expected[0], [new_hw[1] / WIDTH, 0, 0.5 * new_hw[1] / WIDTH - 0.5])
    for img, aug in zip(results['img'], results['img_aug_mat']):
        fitted, residual = fit_pixel_matrix(img, step=3)
        assert residual < 1e-3
        np.testing.assert_allclose(aug, expected)
        np.testing.assert_allclose(fitted, expected, atol=1e-4)
    # a bright smooth dot lands at A @ p (and not at the naive s * p)
    centre = np.array([401.3, 187.7])
    vs, us = np.mgrid[0:HEIGHT, 0:WIDTH]
    dot = np.exp(-((us - centre[0])**2 + (vs - centre[1])**2) / (2 * 3.**2))
    dot = np.repeat(dot[..., None], 3, axis=2).astype(np.float32)
    results = MultiFrameRandomResize(
        (scale, scale)).transform(make_results([dot] * 2))
    out = results['img'][0][..., 0].astype(np.float64)
    vs, us = np.mgrid[0:out.shape[0], 0:out.shape[1]]
    landed = np.array([(out * us).sum(), (out * vs).sum()]) / out.sum()
    target = apply_pixel_matrix(results['img_aug_mat'][0], centre)
    assert np.abs(landed - target).max() < 0.01
    if scale != 1.05:  # the half-pixel term is only 0.025 px at 1.05
        naive = centre * np.array(new_hw[::-1]) / (WIDTH, HEIGHT)
        assert np.abs(landed - naive).max() > 0.2


def test_bottom_crop_matrix_matches_pixels():
    imgs = [coordinate_image(), coordinate_image() * 2]
    results = MultiFrameBottomCrop(crop_height=320).transform(
        make_results(imgs))
    y0 = HEIGHT - 320
    np.testing.assert_array_equal(results['img'][1], imgs[1][y0:])
    assert results['img_shape'] == (320, WIDTH)
    np.testing.assert_allclose(results['img_aug_mat'][0], crop_matrix(0, y0))
    fitted, _ = fit_pixel_matrix(results['img'][0])
    np.testing.assert_allclose(fitted, crop_matrix(0, y0), atol=1e-6)
    np.testing.assert_allclose(results['cam2img'][0][1, 2], P2[1, 2] - y0)

    offsets = set()
    for seed in range(6):
        np.random.seed(seed)
        results = MultiFrameBottomCrop(
            320, crop_width=1000).transform(make_results(imgs))
        x0 = -int(results['img_aug_mat'][0][0, 2])
        offsets.add(x0)
        for img, out, aug in zip(imgs, results['img'], results['img_aug_mat']):
            np.testing.assert_array_equal(out, img[y0:, x0:x0 + 1000])
            np.testing.assert_allclose(aug, crop_matrix(x0, y0))
    assert len(offsets) > 1  # a random horizontal offset, shared by frames

    short = MultiFrameBottomCrop(400).transform(make_results(imgs))
    np.testing.assert_array_equal(short['img'][0], imgs[0])


def test_pad_keeps_coordinates():
    rng = np.random.default_rng(2)
    imgs = [rng.integers(1, 255, (320, WIDTH, 3), dtype=np.uint8)] * 2
    results = make_results(imgs)
    results = MultiFramePad(size_divisor=32).transform(results)
    assert results['img_shape'] == results['pad_shape'] == (320, 1248)
    for img, out in zip(imgs, results['img']):
        assert out.shape == (320, 1248, 3)
        np.testing.assert_array_equal(out[:, :WIDTH], img)
        assert not out[:, WIDTH:].any()
    np.testing.assert_allclose(results['img_aug_mat'][0], np.eye(3))
    np.testing.assert_allclose(results['cam2img'][0], P2)


#: the data preprocessor's lists of the KITTI configs (ImageNet RGB means and
#: stds; the DfM release applies them to the B, G, R channels in that order)
IMG_MEAN = [123.675, 116.28, 103.53]
IMG_STD = [58.395, 57.12, 57.375]


def test_pad_with_the_means_normalizes_to_zero():
    """Padding with per-channel float values (the DfM release pads after
    ``Normalize`` with 0): the uint8 frames become float32 with their pixels
    unchanged, the padded pixels hold the values exactly, and mmdet3d's
    ``Det3DDataPreprocessor`` (``bgr_to_rgb=False``, the same ``mean``)
    normalizes them to exactly 0 while the image pixels normalize as
    unpadded ones.

    Catches the values rounded into the uint8 image (124, 116, 104: 0.006,
    -0.005, 0.008 after normalization) and a padding that changes the image
    pixels or the geometry."""
    from mmdet3d.registry import MODELS
    from mmdet3d.structures import Det3DDataSample
    rng = np.random.default_rng(3)
    imgs = [
        rng.integers(0, 256, (320, WIDTH, 3), dtype=np.uint8) for _ in range(2)
    ]
    results = MultiFramePad(
        size_divisor=32, pad_val=IMG_MEAN).transform(make_results(imgs))
    assert results['img_shape'] == results['pad_shape'] == (320, 1248)
    np.testing.assert_allclose(results['cam2img'][0], P2)
    for img, out in zip(imgs, results['img']):
        assert out.dtype == np.float32 and out.shape == (320, 1248, 3)
        np.testing.assert_array_equal(out[:, :WIDTH], img)
        np.testing.assert_array_equal(
            out[:, WIDTH:],
            np.broadcast_to(np.float32(IMG_MEAN), (320, 1248 - WIDTH, 3)))
    preprocessor = MODELS.build(
        dict(
            type='Det3DDataPreprocessor',
            mean=IMG_MEAN,
            std=IMG_STD,
            bgr_to_rgb=False,
            pad_size_divisor=32))
    frames = torch.from_numpy(np.stack(results['img'])).permute(0, 3, 1, 2)
    normalized = preprocessor(
        dict(inputs=dict(img=[frames]),
             data_samples=[Det3DDataSample()]))['inputs']['imgs'][0]
    assert normalized.shape == (2, 3, 320, 1248)
    assert (normalized[..., WIDTH:] == 0).all()
    expected = (torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).double() -
                torch.tensor(IMG_MEAN, dtype=torch.float64)[:, None, None]
                ) / torch.tensor(
                    IMG_STD, dtype=torch.float64)[:, None, None]
    # float32 normalization of values below 256: < 1e-5 of 4.4
    torch.testing.assert_close(
        normalized[..., :WIDTH].double(), expected, atol=1e-5, rtol=0)


def test_pad_keeps_the_dtype_when_it_holds_the_values():
    """Integer pad values (one or per channel) keep uint8 frames uint8 (the
    default ``pad_val=0`` as before); a float image keeps its dtype.

    Catches (verified) a single number filled into the first channel only
    (cv2's ``copyMakeBorder`` reads it as ``(v, 0, 0, 0)``)."""
    img = np.full((30, 50, 3), 7, np.uint8)
    for pad_val in (0, 5, (1, 2, 3), [0, 0, 0]):
        out = MultiFramePad(
            32, pad_val=pad_val).transform(make_results([img, img]))['img'][0]
        assert out.dtype == np.uint8 and out.shape == (32, 64, 3)
        np.testing.assert_array_equal(
            out[:, 50:], np.broadcast_to(np.asarray(pad_val), (32, 14, 3)))
    out = MultiFramePad(
        32, pad_val=IMG_MEAN).transform(
            make_results([img.astype(np.float64)] * 2))['img'][0]
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out[31, 63], IMG_MEAN)
    # a value a uint8 cannot hold (out of range) is not wrapped around
    out = MultiFramePad(32, pad_val=300).transform(make_results([img]))['img']
    assert out[0].dtype == np.float32 and (out[0][:, 50:] == 300).all()


@pytest.mark.parametrize('pad_val', [
    'mean', [], (1.0, float('nan'), 2.0), [1, 'a', 2], True,
    float('inf'), None
])
def test_pad_rejects_bad_values(pad_val):
    with pytest.raises(ValueError, match='pad_val'):
        TRANSFORMS.build(dict(type='MultiFramePad', pad_val=pad_val))


def test_pad_values_must_match_the_channels():
    img = np.zeros((30, 50, 3), np.uint8)
    with pytest.raises(ValueError, match='pad_val has 2 values'):
        MultiFramePad(32, pad_val=(1., 2.)).transform(make_results([img]))


# --------------------------------------------------------------------------
# (2) canonical space: augment then warp == warp then augment


def test_hypothesis_runs_derandomized_without_database():
    """The Hypothesis test below runs under tests/conftest.py's profile:
    derandomized (the same examples on every run, as CI needs) unless
    ``HYPOTHESIS_PROFILE=random`` asks for random exploration, and without
    an example database (no ``.hypothesis/`` folder in the tree).

    Catches (verified) the profile not loaded (Hypothesis' default: random
    examples and a ``.hypothesis/`` database)."""
    active = settings()
    assert active.database is None
    if os.environ.get('HYPOTHESIS_PROFILE', 'derandomized') == 'derandomized':
        assert active.derandomize
    assert not settings.get_profile('random').derandomize
    assert settings.get_profile('random').database is None
    # settings given to a test (as below) keep the profile's other values
    own = settings(max_examples=30, deadline=None)
    assert own.database is None and own.derandomize == active.derandomize


@settings(max_examples=30, deadline=None)
@given(
    flip=st.booleans(),
    scale=st.floats(0.9, 1.1),
    crop_height=st.integers(200, 400),
    crop_width=st.one_of(st.none(), st.integers(700, 1300)),
    order=st.permutations(['flip', 'resize', 'crop']),
    seed=st.integers(0, 2**31 - 1))
def test_canonical_space_identity(flip, scale, crop_height, crop_width, order,
                                  seed):
    rng = np.random.default_rng(seed)
    np.random.seed(seed % 2**32)
    results = make_results([coordinate_image()] * 3, rng)
    orig_cam2img = [c.copy() for c in results['cam2img']]
    orig_cur2prev = results['cur2prev'].copy()
    steps = dict(
        flip=MultiFrameRandomFlip(prob=float(flip)),
        resize=MultiFrameRandomResize((scale, scale)),
        crop=MultiFrameBottomCrop(crop_height, crop_width))
    for name in order:
        results = steps[name].transform(results)
    results = MultiFramePad(32).transform(results)
    assert results['flip'] == flip

    # the image-space augmentation, measured on the pixels of every frame
    fitted = []
    for img, aug in zip(results['img'], results['img_aug_mat']):
        mat, residual = fit_pixel_matrix(img, step=6)
        assert residual < 1e-3
        corners = np.array([[0., 0.], [WIDTH - 1., HEIGHT - 1.]])
        assert np.abs(
            apply_pixel_matrix(mat, corners) -
            apply_pixel_matrix(aug, corners)).max() < 1e-3
        fitted.append(mat)
    for mat in fitted[1:]:  # the same augmentation on all frames
        np.testing.assert_allclose(mat, fitted[0], atol=1e-4)

    height, width = results['img_shape']
    uv_aug = rng.uniform([0, 0], [width - 1, height - 1], (16, 2))
    depth = rng.uniform(3., 60., 16)
    cam2img = results['cam2img']
    uv_orig = apply_pixel_matrix(np.linalg.inv(fitted[0]), uv_aug)
    points_orig = unproject_pixels(
        torch.from_numpy(uv_orig), torch.from_numpy(depth),
        torch.from_numpy(orig_cam2img[0]))
    points_aug = unproject_pixels(
        torch.from_numpy(uv_aug), torch.from_numpy(depth),
        torch.from_numpy(cam2img[0]))
    hom_aug = np.concatenate(
        [uv_aug * depth[:, None], depth[:, None],
         np.ones((16, 1))], axis=1)
    for i in (1, 2):
        # warp in the original images, then replay frame i's augmentation
        prev_orig, _ = project_points(
            points_orig,
            torch.from_numpy(orig_cam2img[i] @ orig_cur2prev[i - 1]))
        expected = apply_pixel_matrix(fitted[i], prev_orig.numpy())
        # warp in the augmented images with the transforms' geometry
        cur2prev_img = pixel_transform(
            torch.from_numpy(cam2img[0]), torch.from_numpy(cam2img[i]),
            torch.from_numpy(results['cur2prev'][i - 1])).numpy()
        warped = hom_aug @ cur2prev_img.T
        warped = warped[:, :2] / warped[:, 2:3]
        assert np.abs(warped - expected).max() < 0.05
        prev_aug, _ = project_points(
            points_aug,
            torch.from_numpy(cam2img[i] @ results['cur2prev'][i - 1]))
        assert np.abs(prev_aug.numpy() - expected).max() < 0.05


# --------------------------------------------------------------------------
# (3) boxes, points and images stay consistent


def _project(mat: np.ndarray, points: np.ndarray):
    hom = points @ mat[:3, :3].T + mat[:3, 3]
    return hom[:, :2] / hom[:, 2:3], hom[:, 2]


def _box_annotations():
    boxes = CameraInstance3DBoxes(
        torch.tensor([[1.5, 1.6, 12.0, 3.9, 1.5, 1.6, 0.4],
                      [-4.0, 1.7, 20.0, 4.2, 1.6, 1.7, -1.2],
                      [6.0, 1.5, 8.0, 0.8, 1.7, 0.6, 2.5],
                      [-1.0, -6.5, 30.0, 3.5, 1.5, 1.6, 0.1]],
                     dtype=torch.float32))
    corners = boxes.corners.numpy().reshape(-1, 3)
    uv = _project(P2, corners)[0].reshape(-1, 8, 2)
    bboxes = np.concatenate([uv.min(1), uv.max(1)], axis=1)
    bboxes[:, 0::2] = bboxes[:, 0::2].clip(0, WIDTH - 1)
    bboxes[:, 1::2] = bboxes[:, 1::2].clip(0, HEIGHT - 1)
    centers, depths = _project(P2, boxes.gravity_center.numpy())
    return dict(
        gt_bboxes_3d=boxes,
        gt_labels_3d=np.array([0, 1, 2, 3]),
        gt_bboxes=bboxes.astype(np.float32),
        gt_bboxes_labels=np.array([0, 1, 2, 3]),
        centers_2d=centers.astype(np.float32),
        depths=depths.astype(np.float32))


def _match_sets(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance from a point of either set to the other set."""
    dist = np.linalg.norm(a[:, None] - b[None], axis=-1)
    return max(dist.min(0).max(), dist.min(1).max())


@pytest.mark.parametrize('flip', [True, False])
def test_boxes_and_points_follow_the_images(flip):
    np.random.seed(3)
    ann = _box_annotations()
    results = make_results([np.zeros((HEIGHT, WIDTH, 3), np.uint8)] * 2)
    results.update({
        k: (v.clone() if hasattr(v, 'clone') else v.copy())
        for k, v in ann.items()
    })
    pipeline = [
        MultiFrameRandomFlip(prob=float(flip)),
        MultiFrameRandomResize((1.03, 1.03)),
        MultiFrameBottomCrop(320, crop_width=1200),
        MultiFramePad(32)
    ]
    for step in pipeline:
        results = step.transform(results)
    aug = results['img_aug_mat'][0]
    cam2img = results['cam2img'][0]

    # the box high up in the sky leaves the image with the bottom crop;
    # all per-instance keys drop it together
    keep = [0, 1, 2]
    assert len(results['gt_bboxes_3d']) == 3
    np.testing.assert_array_equal(results['gt_labels_3d'], keep)
    np.testing.assert_array_equal(results['gt_bboxes_labels'], keep)
    np.testing.assert_allclose(results['depths'], ann['depths'][keep])

    # 3D box corners project where the original projections were augmented
    # to (the flip permutes the corners)
    boxes = results['gt_bboxes_3d']
    if flip:
        orig = ann['gt_bboxes_3d'].tensor[keep].numpy()
        np.testing.assert_allclose(boxes.tensor[:, 0], -orig[:, 0])
        np.testing.assert_allclose(boxes.tensor[:, 6], np.pi - orig[:, 6])
    for k, j in enumerate(keep):
        orig_uv = _project(P2, ann['gt_bboxes_3d'].corners[j].numpy())[0]
        new_uv = _project(cam2img, boxes.corners[k].numpy())[0]
        assert _match_sets(new_uv, apply_pixel_matrix(aug, orig_uv)) < 1e-3

    # 2D annotations are mapped by the same matrix (flip swaps x1 and x2),
    # clipped to the pixel-centre range of the cropped image
    height, width = 320, int(WIDTH * 1.03 + 0.5)
    assert results['img_shape'] == (320, 1216)
    lo = apply_pixel_matrix(aug, ann['gt_bboxes'][keep, :2])
    hi = apply_pixel_matrix(aug, ann['gt_bboxes'][keep, 2:])
    expected = np.concatenate([np.minimum(lo, hi), np.maximum(lo, hi)], 1)
    expected[:, 0::2] = expected[:, 0::2].clip(0, 1200 - 1)
    expected[:, 1::2] = expected[:, 1::2].clip(0, height - 1)
    np.testing.assert_allclose(results['gt_bboxes'], expected, atol=1e-3)
    assert width > 1200
    centers = apply_pixel_matrix(aug, ann['centers_2d'][keep])
    np.testing.assert_allclose(results['centers_2d'], centers, atol=1e-3)
    new_centers, new_depths = _project(cam2img, boxes.gravity_center.numpy())
    np.testing.assert_allclose(new_centers, centers, atol=1e-3)
    np.testing.assert_allclose(new_depths, results['depths'], rtol=1e-6)

    # LiDAR points are unchanged; lidar2img carries the augmentation
    rng = np.random.default_rng(4)
    points = np.stack([
        rng.uniform(5, 50, 50),
        rng.uniform(-10, 10, 50),
        rng.uniform(-1.5, 1, 50)
    ], 1)
    np.testing.assert_allclose(results['lidar2img'],
                               cam2img @ results['lidar2cam'])
    orig_uv, orig_d = _project(P2 @ LIDAR2CAM, points)
    new_uv, new_d = _project(results['lidar2img'], points)
    np.testing.assert_allclose(
        new_uv, apply_pixel_matrix(aug, orig_uv), atol=1e-6)
    np.testing.assert_allclose(new_d, orig_d)
    # LiDAR boxes stay as they are: lidar2cam carries the mirror
    lidar_boxes = ann['gt_bboxes_3d'].convert_to(0, np.linalg.inv(LIDAR2CAM))
    assert isinstance(lidar_boxes, LiDARInstance3DBoxes)
    lidar_results = make_results([np.zeros((HEIGHT, WIDTH, 3), np.uint8)] * 2)
    lidar_results['gt_bboxes_3d'] = lidar_boxes.clone()
    lidar_results = pipeline[0].transform(lidar_results)
    np.testing.assert_array_equal(lidar_results['gt_bboxes_3d'].tensor,
                                  lidar_boxes.tensor)
    lidar_aug = lidar_results['img_aug_mat'][0]
    for j in range(4):
        orig_uv = _project(P2 @ LIDAR2CAM, lidar_boxes.corners[j].numpy())[0]
        new_uv = _project(lidar_results['lidar2img'],
                          lidar_boxes.corners[j].numpy())[0]
        np.testing.assert_allclose(
            new_uv, apply_pixel_matrix(lidar_aug, orig_uv), atol=1e-4)


def _bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    return cv2.remap(gray, uv[:, 0:1].astype(np.float32),
                     uv[:, 1:2].astype(np.float32), cv2.INTER_LINEAR)[:, 0]


def test_real_kitti_lidar_stays_on_its_pixels(shared_sample_dir):
    """On the real sample, the intensity under every LiDAR point is the same
    before and after augmentation (through the augmented lidar2img), for the
    current and the preceding frame's geometry."""
    with open(shared_sample_dir / 'kitti_000008_infos.pkl', 'rb') as f:
        info = pickle.load(f)[0]
    calib = info['calib']
    cur = cv2.imread(str(shared_sample_dir / '000008.png'))
    prev = cv2.imread(str(shared_sample_dir / '000008_03.png'))
    lidar2cam = calib['R0_rect'] @ calib['Tr_velo_to_cam']
    sweep = [s for s in info['image']['sweeps'] if '_03' in s['data_path']]
    cur2prev = relative_pose(info['image']['cam2global'],
                             sweep[0]['cam2global'])
    points = np.fromfile(
        shared_sample_dir / 'kitti_000008.bin',
        dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
    results = dict(
        img=[cur, prev],
        cam2img=[calib['P2'].astype(np.float64)] * 2,
        lidar2cam=lidar2cam,
        cur2prev=cur2prev[None],
        img_aug_mat=[np.eye(3)] * 2)
    orig_uv, orig_d = _project(calib['P2'] @ lidar2cam, points)
    pipeline = [
        MultiFrameRandomFlip(1.),
        MultiFrameRandomResize((1.05, 1.05)),
        MultiFrameBottomCrop(320),
        MultiFramePad(32)
    ]
    for step in pipeline:
        results = step.transform(results)
    new_uv, new_d = _project(results['lidar2img'], points)
    height, width = 320, int(1242 * 1.05 + 0.5)
    inside = (orig_d > 2) & (new_uv[:, 0] > 1) & (new_uv[:, 0] < width - 2) \
        & (new_uv[:, 1] > 1) & (new_uv[:, 1] < height - 2)
    assert inside.sum() > 5000
    before = _bilinear(cur, orig_uv[inside])
    after = _bilinear(results['img'][0], new_uv[inside])
    error = np.abs(after - before)
    # a one-pixel error of the flip (W - u instead of W - 1 - u)
    shifted = _bilinear(results['img'][0], new_uv[inside] + [1., 0.])
    assert np.median(error) < 1.5
    assert np.median(np.abs(shifted - before)) > 2 * np.median(error)
    # the preceding frame's geometry is augmented the same way
    cam_points = points[inside] @ lidar2cam[:3, :3].T + lidar2cam[:3, 3]
    prev_orig = _project(calib['P2'] @ cur2prev, cam_points)[0]
    prev_new = _project(
        results['cam2img'][1] @ results['cur2prev'][0] @ results['lidar2cam'],
        points[inside])[0]
    np.testing.assert_allclose(
        prev_new,
        apply_pixel_matrix(results['img_aug_mat'][1], prev_orig),
        atol=1e-6)


# --------------------------------------------------------------------------
# (4) photometric distortion: per frame or once per sample, geometry untouched


def _photometric_input(seed: int = 5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(30, 220, (40, 60, 3), dtype=np.uint8)


def _non_image_items(results: dict) -> dict:
    return {k: copy.deepcopy(v) for k, v in results.items() if k != 'img'}


def _assert_same_items(before: dict, after: dict) -> None:
    assert set(before) == set(after) - {'img'}
    for key, value in before.items():
        if isinstance(value, list):
            for a, b in zip(value, after[key]):
                np.testing.assert_array_equal(a, b)
        else:
            np.testing.assert_array_equal(value, after[key])


def test_photometric_distortion_is_per_frame():
    img = _photometric_input()
    differing = 0
    for seed in range(10):
        np.random.seed(seed)
        results = make_results([img, img, img])
        before = _non_image_items(results)
        results = build('MultiFramePhotoMetricDistortion').transform(results)
        out = results['img']
        assert all(o.dtype == np.float32 and o.shape == img.shape for o in out)
        differing += not np.allclose(out[0], out[1])
        _assert_same_items(before, results)
    assert differing >= 5

    # brightness only: every frame gets its own constant offset
    offsets = set()
    only_brightness = MultiFramePhotoMetricDistortion(
        brightness_delta=32,
        contrast_range=(1., 1.),
        saturation_range=(1., 1.),
        hue_delta=0)
    for seed in range(12):
        np.random.seed(seed)
        out = only_brightness.transform(make_results([img, img]))['img']
        for frame in out:
            delta = frame - img.astype(np.float32)
            np.testing.assert_allclose(delta, delta.flat[0], atol=1e-3)
            assert abs(delta.flat[0]) <= 32
            offsets.add(round(float(delta.flat[0]), 3))
    assert len(offsets) > 6


def test_photometric_distortion_shared_across_frames():
    """One draw per sample: identical frames stay identical (the swap
    included), every sample gets a new draw, the geometry is untouched."""
    img = _photometric_input()
    shared = MultiFramePhotoMetricDistortion(
        channel_swap_prob=0.5, share_across_frames=True)
    outputs = []
    for seed in range(20):
        np.random.seed(seed)
        results = make_results([img, img, img])
        before = _non_image_items(results)
        out = shared.transform(results)['img']
        assert all(o.dtype == np.float32 and o.shape == img.shape for o in out)
        np.testing.assert_array_equal(out[0], out[1])
        np.testing.assert_array_equal(out[0], out[2])
        _assert_same_items(before, results)
        outputs.append(out[0])
    distinct = {o.tobytes() for o in outputs}
    assert len(distinct) >= 15

    # brightness + contrast: a frame and a copy 10 grey levels brighter
    # keep a difference of exactly 10 * alpha (one alpha for both frames)
    affine = MultiFramePhotoMetricDistortion(
        saturation_range=(1., 1.), hue_delta=0, share_across_frames=True)
    brighter = img.astype(np.float32) + 10.
    alphas = set()
    for seed in range(20):
        np.random.seed(seed)
        out = affine.transform(
            make_results([img.astype(np.float32), brighter]))['img']
        diff = out[1].astype(np.float64) - out[0]
        alpha = diff.mean() / 10.
        # float32 outputs below 512 (ulp 3.1e-5), rounded by the add, the
        # multiply and cv2's float32 HSV round trip of the drawn no-op
        # saturation (1.0) and hue (0) steps (measured <= 1.1e-4 on these
        # values): a few ulps per output
        np.testing.assert_allclose(diff, 10. * alpha, atol=1e-3)
        assert 0.5 - 1e-6 <= alpha <= 1.5 + 1e-6
        alphas.add(round(alpha, 4))
    assert len(alphas) >= 5  # contrast drawn in about half of the samples


def test_photometric_channel_swap():
    """With ``channel_swap_prob=1`` and the other steps off, the output is a
    permutation of the input channels; all 6 occur, per frame when not
    shared."""
    img = _photometric_input()
    swap_only = dict(
        brightness_delta=0,
        contrast_range=(1., 1.),
        saturation_range=(1., 1.),
        hue_delta=0,
        channel_swap_prob=1.)
    orders = set()
    frames_differ = 0
    for seed in range(40):
        np.random.seed(seed)
        out = MultiFramePhotoMetricDistortion(**swap_only).transform(
            make_results([img, img]))['img']
        frame_orders = []
        for frame in out:
            # up to cv2's float32 HSV round trip of the no-op colour steps
            # (<= 1.1e-4 here)
            order = [
                next(
                    c for c in range(3)
                    if np.allclose(frame[..., i], img[..., c], atol=1e-3))
                for i in range(3)
            ]
            assert sorted(order) == [0, 1, 2]
            frame_orders.append(tuple(order))
        orders.update(frame_orders)
        frames_differ += frame_orders[0] != frame_orders[1]
    assert len(orders) == 6
    assert frames_differ >= 15  # 5/6 of the pairs in expectation
    never = MultiFramePhotoMetricDistortion(
        **dict(swap_only, channel_swap_prob=0.))
    for seed in range(10):
        np.random.seed(seed)
        out = never.transform(make_results([img]))['img'][0]
        np.testing.assert_allclose(out, img, atol=1e-3)


# --------------------------------------------------------------------------
# (5) bad input


@pytest.mark.parametrize('transform', [
    MultiFrameRandomFlip(1.),
    MultiFrameRandomResize(),
    MultiFrameBottomCrop(),
    MultiFramePad()
])
def test_bad_frames(transform):
    img = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    results = make_results([img, np.zeros((HEIGHT, WIDTH - 2, 3), np.uint8)])
    with pytest.raises(ValueError, match='img:.*same size'):
        transform.transform(results)
    with pytest.raises(ValueError, match='img:'):
        transform.transform(dict(img=img, cam2img=[P2]))
    results = make_results([img, img])
    results['cam2img'] = results['cam2img'][:1]
    with pytest.raises(ValueError, match='cam2img:'):
        transform.transform(results)
    results = make_results([img, img])
    results['cam2img'][1] = P2[:3]
    with pytest.raises(ValueError, match='cam2img:'):
        transform.transform(results)
    results = make_results([img, img, img])
    results['cur2prev'] = results['cur2prev'][:1]
    with pytest.raises(ValueError, match='cur2prev:'):
        transform.transform(results)
    results = make_results([img, img])
    results['depth_map'] = np.zeros((HEIGHT, WIDTH), np.float32)
    with pytest.raises(ValueError, match='depth_map:'):
        transform.transform(results)
    results = make_results([img, img])
    del results['lidar2cam']
    with pytest.raises(ValueError, match='lidar2img:'):
        transform.transform(results)


def test_bad_annotations_and_missing_motion():
    img = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    results = make_results([img, img])
    del results['cur2prev']
    with pytest.raises(ValueError, match='cur2prev:'):
        MultiFrameRandomFlip(0.).transform(results)
    results = make_results([img, img])
    results.update(_box_annotations())
    results['gt_labels_3d'] = results['gt_labels_3d'][:2]
    with pytest.raises(ValueError, match='gt_labels_3d:'):
        MultiFrameBottomCrop(320).transform(results)
    results = make_results([img, img])
    results['gt_bboxes'] = np.zeros((3, 5), np.float32)
    with pytest.raises(ValueError, match='gt_bboxes:'):
        MultiFrameRandomResize().transform(results)
    with pytest.raises(ValueError, match='img:.*BGR'):
        MultiFramePhotoMetricDistortion().transform(
            dict(img=[np.zeros((4, 4), np.uint8)]))


@pytest.mark.parametrize('cfg', [
    dict(type='MultiFrameRandomResize', scale_range=(1.05, 0.95)),
    dict(type='MultiFrameRandomResize', scale_range=(0., 1.)),
    dict(type='MultiFrameBottomCrop', crop_height=0),
    dict(type='MultiFrameBottomCrop', crop_height=-320),
    dict(type='MultiFrameBottomCrop', crop_width=0),
    dict(type='MultiFramePad', size_divisor=0),
    dict(type='MultiFrameRandomFlip', prob=1.5),
    dict(type='MultiFramePhotoMetricDistortion', contrast_range=(1.5, 0.5)),
    dict(type='MultiFramePhotoMetricDistortion', hue_delta=-1),
    dict(type='MultiFramePhotoMetricDistortion', channel_swap_prob=1.5),
    dict(type='MultiFramePhotoMetricDistortion', share_across_frames='yes'),
])
def test_invalid_config(cfg):
    with pytest.raises(ValueError):
        TRANSFORMS.build(cfg)
