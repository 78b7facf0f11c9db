"""tools/demo.py's pictures (tiny config, random weights): a folder of
frames gives one panel per frame and a video with one frame per input, and
its time per frame with the feature cache on (default) or off, and a video
file runs as the folder of its frames; the
real shared KITTI pair with its labels and LiDAR gives the depth-error
picture and the matching in the JSON."""
import json
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest

from dfm.datasets.converters.kitti_io import format_calib, format_label

REPO = Path(__file__).resolve().parents[2]
TINY_CONFIG = REPO / 'configs' / '_base_' / 'models' / 'dfm_tiny_synthetic.py'
POSE_TXT = 'raw/2011_09_26_drive_0064_sync/pose.txt'
#: random heads score ~0.01: keep a few boxes, so there is something to draw
SOME_BOXES = [
    '--score-thr', '0', '--cfg-options', 'model.test_cfg.score_thr=0',
    'model.test_cfg.max_num=4'
]
#: KITTI P2 at 1/5 scale, for 75x248 frames
SMALL_P2 = [[144.30754, 0.0, 121.81186, 8.971456],
            [0.0, 144.30754, 34.4708, 0.04327582],
            [0.0, 0.0, 1.0, 0.002745884]]


def _count_frames(path: Path) -> int:
    capture = cv2.VideoCapture(str(path))
    count = 0
    while capture.read()[0]:
        count += 1
    capture.release()
    return count


def _write_sequence(tmp_path: Path, num_frames: int) -> list:
    """A folder of ``num_frames`` moving-texture frames, its calibration and
    pose files: the demo's arguments before ``--config``."""
    frames = tmp_path / 'drive_frames'
    frames.mkdir()
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(
        rng.random((75, 256, 3)).astype(np.float32), (0, 0), 2.0)
    texture = np.round(texture / texture.max() * 255).astype(np.uint8)
    for i in range(num_frames):
        cv2.imwrite(
            str(frames / f'{i:06d}.png'), texture[:, 2 * i:2 * i + 248])
    calib = tmp_path / 'calib.json'
    calib.write_text(json.dumps(dict(P2=SMALL_P2)))
    poses = tmp_path / 'pose.txt'
    poses.write_text('\n'.join(f'1 0 0 0 0 1 0 0 0 0 1 {float(z)}'
                               for z in range(num_frames)))
    return [str(frames), '--cam2img', str(calib), '--pose', str(poses)]


def test_sequence_gives_a_panel_per_frame_and_a_video(demo_main, tmp_path,
                                                      capsys):
    """Catches: a folder run that loses frames (panels, video, JSON) or
    does not report its time per frame with the cache on."""
    num_frames = 3
    out = tmp_path / 'out'
    assert demo_main(
        _write_sequence(tmp_path, num_frames) + [
            '--config',
            str(TINY_CONFIG), '--out-dir',
            str(out), '--fps', '5', '--panel-width', '256'
        ] + SOME_BOXES) == 0
    captured = capsys.readouterr()
    assert ('time per frame (mean over frames 2-3, feature cache on): '
            in captured.out)
    video = out / 'drive_frames.mp4'
    assert f'video: {video} ({num_frames} frames)' in captured.out
    assert 'DfM' in captured.err  # the progress bar
    assert _count_frames(video) == num_frames
    panels = sorted((out / 'vis').glob('*_panel.jpg'))
    assert [p.name for p in panels
            ] == [f'{i:06d}_panel.jpg' for i in range(num_frames)]
    capture = cv2.VideoCapture(str(video))
    size = (int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)))
    capture.release()
    assert cv2.imread(str(panels[0])).shape[:2] == size
    # two 256-wide image tiles and the bird's-eye view
    assert size[1] > 2 * 256
    assert len(list((out / 'preds').glob('*.json'))) == num_frames


def test_sequence_without_the_feature_cache(demo_main, tmp_path, capsys):
    """``--no-feature-cache``: every frame still gets its results, and the
    time per frame says the cache was off.

    Catches: the switch ignored (the message would say ``on``) or the
    uncached folder path broken.
    """
    out = tmp_path / 'out'
    assert demo_main(
        _write_sequence(tmp_path, 2) + [
            '--config',
            str(TINY_CONFIG), '--out-dir',
            str(out), '--panel-width', '128', '--no-feature-cache'
        ] + SOME_BOXES) == 0
    captured = capsys.readouterr()
    assert ('time per frame (mean over frames 2-2, feature cache off): '
            in captured.out)
    assert len(list((out / 'preds').glob('*.json'))) == 2


def test_video_file_is_a_sequence(demo_main, tmp_path, capsys):
    """A video file runs as the folder of its frames (OpenCV).

    Catches: frames lost or reordered between the video and the panels (one
    panel and one output video frame per input frame), and a video that
    cannot give a sequence (one frame) passing without a one-line error.
    """
    args = _write_sequence(tmp_path, 3)
    frames = sorted(Path(args[0]).glob('*.png'))
    video = tmp_path / 'drive.avi'
    writer = cv2.VideoWriter(
        str(video), cv2.VideoWriter_fourcc(*'MJPG'), 5, (248, 75))
    for frame in frames:
        writer.write(cv2.imread(str(frame)))
    writer.release()
    out = tmp_path / 'out'
    assert demo_main([str(video)] + args[1:] + [
        '--config',
        str(TINY_CONFIG), '--out-dir',
        str(out), '--panel-width', '128'
    ] + SOME_BOXES) == 0
    captured = capsys.readouterr()
    extracted = sorted((out / 'frames' / 'drive').glob('*.png'))
    assert [p.name for p in extracted] == [f'{i:06d}.png' for i in range(3)]
    assert _count_frames(out / 'drive.mp4') == 3
    assert f'video: {out / "drive.mp4"} (3 frames)' in captured.out
    assert len(list((out / 'vis').glob('*_panel.jpg'))) == 3

    short = tmp_path / 'short.avi'
    writer = cv2.VideoWriter(
        str(short), cv2.VideoWriter_fourcc(*'MJPG'), 5, (248, 75))
    writer.write(cv2.imread(str(frames[0])))
    writer.release()
    assert demo_main([str(short)] + args[1:] + [
        '--config',
        str(TINY_CONFIG), '--out-dir',
        str(tmp_path / 'out_short')
    ]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert error == [
        f'demo.py: error: {short}: a sequence needs at least 2 frames, '
        'OpenCV read 1'
    ]


@pytest.fixture(scope='module')
def kitti_files(shared_sample_dir, tmp_path_factory) -> dict:
    """KITTI calibration and label files of the shared sample 000008,
    written from its info file."""
    with open(shared_sample_dir / 'kitti_000008_infos.pkl', 'rb') as f:
        info = pickle.load(f)[0]
    root = tmp_path_factory.mktemp('kitti_000008_seq')
    (root / 'calib.txt').write_text(format_calib(info['calib']))
    annos = info['annos']
    (root / 'label.txt').write_text(format_label(annos))
    return dict(
        calib=root / 'calib.txt',
        label=root / 'label.txt',
        num_gt=int(sum(n != 'DontCare' for n in annos['name'])))


def test_real_pair_with_labels_and_lidar(demo_main, shared_sample_dir,
                                         kitti_files, tmp_path):
    out = tmp_path / 'out'
    assert demo_main([
        str(shared_sample_dir / '000008.png'),
        str(shared_sample_dir / '000008_03.png'), '--cam2img',
        str(kitti_files['calib']), '--pose',
        str(shared_sample_dir /
            POSE_TXT), '--frame', '20', '--frame-offsets', '3', '--gt-label',
        str(kitti_files['label']), '--lidar',
        str(shared_sample_dir / 'kitti_000008.bin'), '--config',
        str(TINY_CONFIG), '--out-dir',
        str(out), '--device', 'cpu'
    ] + SOME_BOXES) == 0
    evaluation = json.loads(
        (out / 'preds' / '000008.json').read_text())['evaluation']
    assert evaluation['num_gt'] == kitti_files['num_gt'] > 0
    assert len(evaluation['gt_matches']) == 4
    # ~19k of the scan's points project into the image
    assert evaluation['depth_error_lidar_pixels'] > 10000
    assert 0 < evaluation['depth_abs_error_median_m'] < 60
    error = cv2.imread(str(out / 'vis' / '000008_error.png'))
    assert error.shape == (375, 1242, 3)
    panel = cv2.imread(str(out / 'vis' / '000008_panel.jpg'))
    assert panel is not None and panel.shape[1] > 2 * 640
    with pytest.raises(SystemExit):
        demo_main(['--lidar'])  # argparse: the option needs a file
