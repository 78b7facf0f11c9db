"""CPU stand-in for mmdet3d's numba-CUDA KITTI rotated overlaps."""
import importlib
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from dfm.evaluation import (cuda_rotate_iou_usable, install_cpu_rotate_iou,
                            rotate_iou_cpu_eval)
from dfm.evaluation.cpu_rotate_iou import KITTI_EVAL_MODULE, ROTATE_IOU_MODULE


def kernel_polygon(box):
    """Polygon of a box as mmdet3d's kernel builds it: local offset (a, b)
    maps to (cx + a cos + b sin, cy - a sin + b cos)."""
    cx, cy, dx, dy, angle = box
    c, s = math.cos(angle), math.sin(angle)
    local = [(-dx / 2, -dy / 2), (-dx / 2, dy / 2), (dx / 2, dy / 2),
             (dx / 2, -dy / 2)]
    return Polygon([(cx + a * c + b * s, cy - a * s + b * c)
                    for a, b in local])


def shapely_overlaps(boxes, query_boxes, criterion):
    out = np.zeros((len(boxes), len(query_boxes)))
    for n, box in enumerate(boxes):
        for k, query in enumerate(query_boxes):
            inter = kernel_polygon(box).intersection(
                kernel_polygon(query)).area
            area_b, area_q = box[2] * box[3], query[2] * query[3]
            out[n, k] = {
                -1: inter / (area_q + area_b - inter),
                0: inter / area_q,
                1: inter / area_b
            }.get(criterion, inter)
    return out


def random_boxes(rng, num):
    return np.concatenate([
        rng.uniform(-6, 6, (num, 2)),
        rng.uniform(0.3, 4, (num, 2)),
        rng.uniform(-np.pi, np.pi, (num, 1))
    ],
                          axis=1)


@pytest.fixture(autouse=True)
def cpu_rotate_iou_installed():
    assert install_cpu_rotate_iou(force=True)


def test_hand_computed_overlaps():
    box = np.array([[0., 0., 2., 1., 0.]])
    for criterion, expected in ((-1, 1.), (0, 1.), (1, 1.), (2, 2.)):
        np.testing.assert_allclose(
            rotate_iou_cpu_eval(box, box, criterion), [[expected]], rtol=1e-6)
    # 2x2 squares offset by 1: intersection 2, union 6
    a = np.array([[0., 0., 2., 2., 0.]])
    b = np.array([[1., 0., 2., 2., 0.]])
    np.testing.assert_allclose(rotate_iou_cpu_eval(a, b), [[1 / 3]], 1e-6)
    np.testing.assert_allclose(rotate_iou_cpu_eval(a, b, 2), [[2.]], 1e-6)
    # a 2x2 square and the same turned by 45 degrees: a regular octagon of
    # inradius 1, area 8 (sqrt(2) - 1)
    octagon = 8 * (math.sqrt(2) - 1)
    turned = np.array([[0., 0., 2., 2., math.pi / 4]])
    np.testing.assert_allclose(
        rotate_iou_cpu_eval(a, turned), [[octagon / (8 - octagon)]], 1e-6)
    # shared edge, shared corner, far apart: no overlap
    for other in ([2., 0., 2., 2., 0.], [2., 2., 2., 2.,
                                         0.], [30., -4., 2., 2., 0.3]):
        assert rotate_iou_cpu_eval(a, np.array([other]), -1)[0, 0] == 0


def test_criterion_refers_to_query_box_first():
    big = np.array([[0., 0., 4., 4., 0.3]])
    small = np.array([[0.5, 0.2, 1., 1., -0.2]])
    # the kernel evaluates (query_boxes[k], boxes[n]): criterion 0 divides
    # by the query box's area, 1 by the box's
    np.testing.assert_allclose(
        rotate_iou_cpu_eval(big, small, 0), [[1.]], 1e-6)
    np.testing.assert_allclose(
        rotate_iou_cpu_eval(big, small, 1), [[1 / 16]], 1e-6)
    np.testing.assert_allclose(
        rotate_iou_cpu_eval(big, small, -1), [[1 / 16]], 1e-6)
    np.testing.assert_allclose(
        rotate_iou_cpu_eval(small, big, 0), [[1 / 16]], 1e-6)


def test_angle_is_clockwise_positive():
    theta = math.pi / 6
    box = np.array([[0., 0., 4., 1., theta]])
    # the local +x axis of the box points to (cos, -sin)
    on_axis = [1.5 * math.cos(theta), -1.5 * math.sin(theta), 0.2, 0.2, 0.]
    mirrored = [1.5 * math.cos(theta), 1.5 * math.sin(theta), 0.2, 0.2, 0.]
    overlaps = rotate_iou_cpu_eval(box, np.array([on_axis, mirrored]), 2)
    np.testing.assert_allclose(overlaps, [[0.04, 0.]], atol=1e-6)


@pytest.mark.parametrize('criterion', [-1, 0, 1, 2])
def test_random_boxes_match_shapely(criterion):
    rng = np.random.default_rng(criterion + 10)
    boxes = random_boxes(rng, 24)
    query_boxes = np.concatenate([random_boxes(rng, 15), boxes[:3]])
    query_boxes[-1, :2] += 1e-3  # almost identical
    overlaps = rotate_iou_cpu_eval(boxes, query_boxes, criterion)
    assert overlaps.shape == (24, 18) and overlaps.dtype == np.float32
    expected = shapely_overlaps(boxes, query_boxes, criterion)
    scale = 1. if criterion in (-1, 0, 1) else 16.
    np.testing.assert_allclose(overlaps, expected, atol=2e-5 * scale)
    assert (overlaps > 0).any() and (overlaps == 0).any()


def test_far_from_origin_and_tiny_boxes():
    base = np.array([[55., -31., 3.9, 1.6, 1.2]])
    moved = base + np.array([[0.3, 0.1, 0., 0., 0.05]])
    expected = shapely_overlaps(base, moved, -1)
    np.testing.assert_allclose(
        rotate_iou_cpu_eval(base, moved), expected, atol=1e-5)
    tiny = np.array([[40., 10., 1e-3, 2e-3, 0.4]])
    np.testing.assert_allclose(
        rotate_iou_cpu_eval(tiny, tiny, -1), [[1.]], atol=1e-4)
    zero = np.array([[0., 0., 0., 0., 0.]])
    assert rotate_iou_cpu_eval(zero, zero, -1)[0, 0] == 0


def test_nearly_identical_boxes_overlap_fully():
    # a ground-truth box and its float32 round trip with the angle one step
    # off, as a prediction equal to the ground truth arrives here
    rng = np.random.default_rng(5)
    boxes = random_boxes(rng, 300) * np.array([6., 6., 1., 1., 1.])
    query_boxes = boxes.astype(np.float32)
    query_boxes[:, 4] = np.nextafter(query_boxes[:, 4], np.float32(4))
    diagonal = np.diag(rotate_iou_cpu_eval(boxes, query_boxes, -1))
    assert diagonal.min() > 1 - 1e-5


def test_empty_and_bad_inputs():
    boxes = np.zeros((3, 5))
    assert rotate_iou_cpu_eval(boxes[:0], boxes).shape == (0, 3)
    assert rotate_iou_cpu_eval(boxes, boxes[:0]).dtype == np.float32
    with pytest.raises(ValueError, match=r'query_boxes.*\(N, 5\)'):
        rotate_iou_cpu_eval(boxes, np.zeros((3, 4)))
    with pytest.raises(ValueError, match='boxes: contains non-finite'):
        rotate_iou_cpu_eval(np.full((1, 5), np.nan), boxes)
    with pytest.raises(ValueError, match='same sign'):
        rotate_iou_cpu_eval(np.array([[0., 0., -1., 1., 0.]]), boxes)


def test_dontcare_sizes_are_taken_as_absolute():
    """KITTI DontCare rows have dimensions -1 (location -1000): the CUDA
    kernel builds the same rectangle as for +1, so must the CPU version."""
    dontcare = np.array([[-1000., -1000., -1., -1., -10.]])
    same_positive = np.array([[-1000., -1000., 1., 1., -10.]])
    np.testing.assert_allclose(
        rotate_iou_cpu_eval(dontcare, same_positive, -1), [[1.0]], atol=1e-6)
    far = np.array([[5., 5., 2., 4., 0.3]])
    assert rotate_iou_cpu_eval(dontcare, far, -1)[0, 0] == 0


def test_kitti_eval_uses_it():
    kitti_eval = importlib.import_module(KITTI_EVAL_MODULE)
    # camera boxes (x, y, z, l, h, w, ry), y is the bottom (y points down):
    # same BEV box, vertical extents [-0.5, 1.0] and [0.25, 1.75]
    boxes = np.array([[1., 1., 10., 4., 1.5, 2., 0.4]])
    qboxes = np.array([[1., 1.75, 10., 4., 1.5, 2., 0.4]])
    np.testing.assert_allclose(
        kitti_eval.d3_box_overlap(boxes, qboxes), [[1 / 3]], rtol=1e-5)
    bev = boxes[:, [0, 2, 3, 5, 6]]
    np.testing.assert_allclose(
        kitti_eval.bev_box_overlap(bev, bev), [[1.]], rtol=1e-6)


def test_install_is_idempotent_and_patches_eval_name(monkeypatch):
    module = sys.modules[ROTATE_IOU_MODULE]
    assert install_cpu_rotate_iou() and install_cpu_rotate_iou(force=True)
    assert sys.modules[ROTATE_IOU_MODULE] is module
    assert module.rotate_iou_gpu_eval is rotate_iou_cpu_eval
    # an mmdet3d version importing the name at module level into eval
    kitti_eval = importlib.import_module(KITTI_EVAL_MODULE)
    monkeypatch.setattr(
        kitti_eval, 'rotate_iou_gpu_eval', object(), raising=False)
    monkeypatch.delitem(sys.modules, ROTATE_IOU_MODULE)
    assert install_cpu_rotate_iou(force=True)
    assert kitti_eval.rotate_iou_gpu_eval is rotate_iou_cpu_eval
    package = importlib.import_module(ROTATE_IOU_MODULE.rsplit('.', 1)[0])
    assert package.rotate_iou is sys.modules[ROTATE_IOU_MODULE]


@pytest.mark.skipif(
    cuda_rotate_iou_usable(), reason='needs a machine without CUDA')
def test_install_after_failed_real_import(monkeypatch):
    from numba.cuda.cudadrv.error import CudaSupportError
    assert install_cpu_rotate_iou() is True
    monkeypatch.delitem(sys.modules, ROTATE_IOU_MODULE)
    with pytest.raises(CudaSupportError):
        importlib.import_module(ROTATE_IOU_MODULE)
    assert ROTATE_IOU_MODULE not in sys.modules
    assert install_cpu_rotate_iou() is True
    real_name = importlib.import_module(ROTATE_IOU_MODULE)
    assert real_name.rotate_iou_gpu_eval is rotate_iou_cpu_eval


def run_python(code, env_update=None):
    env = dict(os.environ, **(env_update or {}))
    proc = subprocess.run(
        [sys.executable, '-c', textwrap.dedent(code)],
        env=env,
        capture_output=True,
        text=True,
        timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc.stdout


@pytest.mark.skipif(
    cuda_rotate_iou_usable(), reason='needs a machine without CUDA')
def test_install_before_mmdet3d_evaluation_import():
    out = run_python("""
        import sys
        from dfm.evaluation import install_cpu_rotate_iou
        assert 'mmdet3d.evaluation' not in sys.modules
        assert install_cpu_rotate_iou() is True
        assert install_cpu_rotate_iou() is True
        import numpy as np
        from mmdet3d.evaluation import KittiMetric  # noqa: F401
        from mmdet3d.evaluation.functional.kitti_utils.eval import (
            bev_box_overlap)
        a = np.array([[0., 0., 2., 2., 0.]])
        b = np.array([[1., 0., 2., 2., 0.]])
        print('IOU', float(bev_box_overlap(a, b)[0, 0]))
        """)
    assert abs(float(out.split('IOU')[-1]) - 1 / 3) < 1e-6


def test_matches_mmdet3d_kernel_under_numba_simulator():
    # numba's CUDA simulator runs mmdet3d's kernel code on CPU: it serves as
    # a reference for the conventions on generic boxes (it fails on
    # degenerate ones such as identical boxes), and shows that an
    # already-imported real module is replaced
    out = run_python(
        """
        import sys
        import numpy as np
        from mmdet3d.evaluation import KittiMetric  # noqa: F401
        from mmdet3d.evaluation.functional.kitti_utils import rotate_iou
        rng = np.random.default_rng(3)
        def boxes(n):
            return np.concatenate([rng.uniform(-3, 3, (n, 2)),
                                   rng.uniform(0.5, 4, (n, 2)),
                                   rng.uniform(-3, 3, (n, 1))], 1)
        b, q = boxes(9), boxes(7)
        refs = [rotate_iou.rotate_iou_gpu_eval(b, q, c)
                for c in (-1, 0, 1, 2)]
        from dfm.evaluation import (cuda_rotate_iou_usable,
                                    install_cpu_rotate_iou,
                                    rotate_iou_cpu_eval)
        assert not cuda_rotate_iou_usable()
        assert install_cpu_rotate_iou() is True
        from mmdet3d.evaluation.functional.kitti_utils import eval as ke
        name = 'mmdet3d.evaluation.functional.kitti_utils.rotate_iou'
        assert sys.modules[name].rotate_iou_gpu_eval is rotate_iou_cpu_eval
        assert ke.bev_box_overlap(b, q).dtype == np.float32
        err = max(np.abs(rotate_iou_cpu_eval(b, q, c) - r).max()
                  for c, r in zip((-1, 0, 1, 2), refs))
        print('NONZERO', int((refs[0] > 0).sum()), 'ERR', err)
        """,
        env_update={'NUMBA_ENABLE_CUDASIM': '1'})
    nonzero, err = out.split('NONZERO')[-1].split('ERR')
    assert int(nonzero) >= 10
    assert float(err) < 1e-5


def kernel_corners(boxes):
    """``(N, 4, 2)`` corners of boxes in the kernel's convention (see
    :func:`kernel_polygon`), vectorized."""
    cx, cy, dx, dy, angle = (boxes[:, i:i + 1] for i in range(5))
    c, s = np.cos(angle), np.sin(angle)
    a = np.array([-0.5, -0.5, 0.5, 0.5]) * dx
    b = np.array([-0.5, 0.5, 0.5, -0.5]) * dy
    return np.stack([cx + a * c + b * s, cy - a * s + b * c], axis=-1)


def paired_boxes(rng, num):
    """``num`` boxes and ``num`` partners, one case per fifth of them:
    identical, nested (a smaller box turned anywhere inside), touching
    along an edge (the partner shifted by exactly the two half sizes along
    the box's local x axis), near-parallel (angle 1e-6 rad off and shifted
    a little) and a random neighbour."""
    boxes = random_boxes(rng, num)
    partners = boxes.copy()
    case = np.arange(num) % 5
    c, s = np.cos(boxes[:, 4]), np.sin(boxes[:, 4])
    # nested: a box of at most 0.3 x the smaller side, anywhere inside
    nested = case == 1
    side = 0.3 * boxes[nested, 2:4].min(1)
    partners[nested, 2:4] = side[:, None] * rng.uniform(0.3, 1, (len(side), 2))
    partners[nested, 4] = rng.uniform(-np.pi, np.pi, len(side))
    local = rng.uniform(-0.2, 0.2, (len(side), 2)) * boxes[nested, 2:4]
    partners[nested, 0] += local[:, 0] * c[nested] + local[:, 1] * s[nested]
    partners[nested, 1] += -local[:, 0] * s[nested] + local[:, 1] * c[nested]
    # touching: local x offset (dx + dx') / 2, same angle and dy
    touching = case == 2
    partners[touching, 2] = rng.uniform(0.3, 4, touching.sum())
    shift = 0.5 * (boxes[touching, 2] + partners[touching, 2])
    partners[touching, 0] += shift * c[touching]
    partners[touching, 1] -= shift * s[touching]
    near = case == 3
    partners[near, 4] += 1e-6
    partners[near, :2] += rng.uniform(-0.3, 0.3, (near.sum(), 2))
    neighbour = case == 4
    partners[neighbour] = random_boxes(rng, neighbour.sum())
    partners[neighbour, :2] = boxes[neighbour, :2] + rng.uniform(
        -2, 2, (neighbour.sum(), 2))
    return boxes, partners, case


def test_ten_thousand_pairs_match_shapely():
    """Every criterion on 12,000 seeded box pairs (all pairs of 120 boxes
    and 100 query boxes: 100 special pairs on the diagonal -- identical,
    nested, touching, near-parallel, neighbours -- and 11,900 random
    relative positions) against shapely's polygon intersection.

    Catches any error of the polygon clipping or of the criterion
    denominators; verified: criterion 0 dividing by the box's area instead
    of the query box's, and the angle not negated before the clipping."""
    rng = np.random.default_rng(2024)
    boxes, partners, case = paired_boxes(rng, 100)
    boxes = np.concatenate([boxes, random_boxes(rng, 20)])
    # the kernel (and rotate_iou_cpu_eval) take float32 inputs: compare on
    # the float32-rounded boxes
    boxes = boxes.astype(np.float32).astype(np.float64)
    partners = partners.astype(np.float32).astype(np.float64)
    polys = shapely.polygons(kernel_corners(boxes))
    query_polys = shapely.polygons(kernel_corners(partners))
    inter = shapely.area(
        shapely.intersection(polys[:, None], query_polys[None, :]))
    area_b = (boxes[:, 2] * boxes[:, 3])[:, None]
    area_q = (partners[:, 2] * partners[:, 3])[None, :]
    expected = {
        -1: inter / (area_q + area_b - inter),
        0: inter / area_q,
        1: inter / area_b,
        2: inter
    }
    diagonal = np.arange(100)
    for criterion, reference in expected.items():
        overlaps = rotate_iou_cpu_eval(boxes, partners, criterion)
        assert overlaps.shape == (120, 100)
        # float32 output of float64 areas: 1e-6 relative rounding; the
        # clipping itself is float64, so 2e-6 of the largest value (an
        # area of up to 16 for criterion 2) bounds the difference
        scale = 1. if criterion != 2 else 16.
        np.testing.assert_allclose(
            overlaps, reference, rtol=0, atol=2e-6 * scale)
        special = overlaps[diagonal, diagonal]
        if criterion == -1:
            np.testing.assert_allclose(special[case == 0], 1, atol=2e-6)
            np.testing.assert_allclose(special[case == 2], 0, atol=2e-6)
        if criterion == 0:  # the nested query lies inside the box
            np.testing.assert_allclose(special[case == 1], 1, atol=2e-6)
    # the random part is a mix of overlapping and separate pairs
    iou = expected[-1]
    assert 0.05 < (iou > 0).mean() < 0.95
