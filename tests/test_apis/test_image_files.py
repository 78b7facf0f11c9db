"""DfMInferencer on image files that are not images: one-line errors
naming the file (mmcv.imread raised a bare cv2.error on an empty file)."""
import numpy as np
import pytest

from dfm.apis import DfMInferencer


@pytest.mark.parametrize('which', ['img', 'prev_imgs'])
@pytest.mark.parametrize('content, message', [
    (b'', 'is empty (0 bytes); expected a PNG or JPEG file'),
    (b'\x89PNG\r\n\x1a\n garbage', 'could not be decoded; expected a PNG or '
     'JPEG file'),
])
def test_empty_or_undecodable_image_file(tiny_cfg, tiny_checkpoint,
                                         frame_files, small_p2, tmp_path,
                                         which, content, message):
    """An empty or corrupt current/preceding frame must raise a ValueError
    naming the frame and the file, not OpenCV's ``!buf.empty()``."""
    inferencer = DfMInferencer(tiny_cfg, str(tiny_checkpoint), device='cpu')
    bad = tmp_path / 'bad.png'
    bad.write_bytes(content)
    item = dict(
        img=str(frame_files['cur']),
        prev_imgs=[str(frame_files['prev'])],
        cam2img=small_p2,
        cur2prev=np.eye(4))
    item[which] = str(bad) if which == 'img' else [str(bad)]
    what = 'current' if which == 'img' else 'preceding frame 0'
    with pytest.raises(ValueError) as err:
        inferencer(item)
    assert str(err.value) == f'{what} image {bad} {message}'
