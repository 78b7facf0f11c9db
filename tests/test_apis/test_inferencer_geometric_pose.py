"""``DfMInferencer(pose_source='geometric')`` with the released model: no
pose is needed, the pose estimated on a rendered synthetic pair is close to
the exact one, identical frames give the identity with a warning, and bad
pose sources are one-line errors."""
from pathlib import Path

import numpy as np
import pytest

from dfm.apis import DfMInferencer
from dfm.geometry import relative_pose, rigid_inverse, rotation_angle_deg
from dfm.synthetic import SyntheticConfig, generate_sample

REPO = Path(__file__).resolve().parents[2]
CHECKPOINT = REPO / 'checkpoints' / 'dfm_tiny_synthetic.pth'
CONFIG = REPO / 'configs' / 'dfm' / 'dfm_tiny_synthetic-release.py'
#: rendered as the released model's data (legacy world, half scale)
RENDER = SyntheticConfig(
    image_scale=0.5, max_object_depth=25, legacy_world=True)


def bgr(img: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(img[..., ::-1])


@pytest.fixture(scope='module')
def inferencer():
    return DfMInferencer(
        str(CONFIG), str(CHECKPOINT), device='cpu', pose_source='geometric')


@pytest.fixture(scope='module')
def moving_pair():
    """Val sample 1 of seed 77 (not a training seed), a moving camera
    (1.0 m, 1.5 deg to the preceding frame)."""
    sample = generate_sample(77, 'val', 1, RENDER)
    assert not sample.scene.static_camera
    cur = sample.current_frame
    return dict(
        item=dict(
            img=bgr(sample.renders[0].image),
            prev_imgs=[bgr(sample.renders[1].image)],
            cam2img=sample.scene.calib.cam2img),
        cur2prev=relative_pose(sample.cam2global[cur],
                               sample.cam2global[cur - 1]))


def test_no_pose_is_required(inferencer):
    assert inferencer.model.pose_source == 'geometric'
    assert not inferencer.pose_required


def test_geometric_pose_is_close_to_the_exact_one(inferencer, moving_pair):
    """The epipolar estimate on the model's confident depth (without motion
    evidence), then direct alignment; over the 30 moving val frames of the
    README's measurement the median is given there. The bounds leave room
    for float32 rounding across CPUs, far below the 1.5 deg / 100 % of the
    identity."""
    pred = inferencer(
        moving_pair['item'], return_datasamples=True)['predictions'][0]
    truth = moving_pair['cur2prev']
    pose = pred.pred_cur2prev[0].cpu().numpy()
    assert pred.pred_pose_source == ['epipolar']
    rot = float(rotation_angle_deg(rigid_inverse(truth) @ pose))
    trans = float(np.linalg.norm(pose[:3, 3] - truth[:3, 3]))
    assert rot < 0.5 and trans < 0.1 * np.linalg.norm(truth[:3, 3])
    assert len(pred.pred_instances_3d.scores_3d) > 0


def test_identical_frames_give_the_identity_with_a_warning(
        inferencer, moving_pair, warnings_logged):
    item = dict(moving_pair['item'], prev_imgs=[moving_pair['item']['img']])
    pred = inferencer(item, return_datasamples=True)['predictions'][0]
    np.testing.assert_array_equal(pred.pred_cur2prev[0].cpu().numpy(),
                                  np.eye(4))
    assert pred.pred_pose_source == ['static']
    assert any('identical' in m for m in warnings_logged())
    assert np.isfinite(pred.pred_depth_map.cpu().numpy()).all()
    assert np.isfinite(pred.pred_instances_3d.bboxes_3d.tensor.numpy()).all()


@pytest.mark.parametrize(
    'source, match', [('learned', "pose_source 'learned' needs a pose_head"),
                      ('from_gps', 'pose_source must be one of')])
def test_bad_pose_source_is_a_one_line_error(source, match):
    with pytest.raises(ValueError, match=match) as err:
        DfMInferencer(str(CONFIG), None, device='cpu', pose_source=source)
    assert '\n' not in str(err.value)
