"""Fixtures shared by the geometry tests."""
import numpy as np
import pytest

from dfm.geometry import rigid_inverse
from dfm.synthetic import SyntheticConfig, generate_sample


@pytest.fixture(scope='session')
def synthetic_pair():
    """A moving-camera synthetic val pair at the released data's scale with
    its exact depth and pose (seed 99, the farthest preceding frame: ~3.6
    deg / 2.2 m of motion)."""
    sample = generate_sample(
        99, 'val', 0, SyntheticConfig(image_scale=0.5, max_object_depth=25))
    assert not sample.scene.static_camera and sample.num_prev == 3
    return dict(
        img_cur=sample.renders[0].image,
        img_prev=sample.renders[3].image,
        depth=sample.renders[0].depth,
        cam2img=np.asarray(sample.scene.calib.cam2img, dtype=np.float64),
        cur2prev=rigid_inverse(sample.scene.frame_pose(3))
        @ sample.scene.frame_pose(0))
