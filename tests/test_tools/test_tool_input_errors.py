"""Bad files given to tools/train.py, tools/test.py and tools/demo.py: one
stderr line naming the file and what was expected, before any model,
runner or config dump (the tools' ``main`` run in-process)."""
from pathlib import Path

import pytest
import torch

from dfm.utils.cli_checks import check_checkpoint_file

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / 'configs' / 'dfm' / 'dfm_tiny_1xb1-2iter_synthetic-quick.py'
#: KITTI P2 at 1/5 scale
SMALL_P2 = ('144.30754 0.0 121.81186 8.971456\n'
            '0.0 144.30754 34.4708 0.04327582\n'
            '0.0 0.0 1.0 0.002745884\n')


@pytest.fixture
def checkpoints(tmp_path) -> dict:
    """A small training-style checkpoint (``meta`` + ``state_dict``), its
    first half (an interrupted copy), a text file and a bare tensor."""
    good = tmp_path / 'iter_2.pth'
    torch.save(
        dict(
            meta=dict(iter=2, epoch=0),
            state_dict=dict(weight=torch.arange(4096.)),
            optimizer=dict(state={})), good)
    data = good.read_bytes()
    truncated = tmp_path / 'truncated.pth'
    truncated.write_bytes(data[:len(data) // 2])
    text = tmp_path / 'notes.pth'
    text.write_text('not a checkpoint\n')
    tensor = tmp_path / 'tensor.pth'
    torch.save(torch.zeros(3), tensor)
    return dict(good=good, truncated=truncated, text=text, tensor=tensor)


def _one_error_line(capsys, tool: str) -> str:
    out, err = capsys.readouterr()
    assert out == ''
    assert err.count('\n') == 1 and err.startswith(f'{tool}.py: error: '), err
    return err[len(f'{tool}.py: error: '):].rstrip('\n')


@pytest.mark.parametrize('tool', ['train', 'test'])
def test_config_not_found(tool, tmp_path, capsys, monkeypatch, tool_main):
    """A config path typo gave a 13-line traceback ending in
    FileNotFoundError; it must be one line naming the path."""
    monkeypatch.setenv('LOCAL_RANK', '0')
    missing = tmp_path / 'dfm_tiny_typo.py'
    args = [str(missing)] + ([] if tool == 'train' else ['ckpt.pth'])
    assert tool_main(tool)(args) == 2
    assert _one_error_line(capsys, tool) == (
        f'config file not found: {missing} (expected a Python config such '
        'as configs/dfm/dfm_tiny_1xb2-24e_synthetic.py)')


@pytest.mark.parametrize('case, message', [
    ('truncated', ' is truncated (a zip archive without its central '
     'directory); expected a complete checkpoint written by mmengine or '
     'torch.save'),
    ('text', ' could not be read (unpickler: Unsupported operand 110); '
     'expected a checkpoint written by mmengine or torch.save'),
    ('tensor', ': expected a dict (a checkpoint or a state dict), got '
     'Tensor'),
])
@pytest.mark.parametrize('tool', ['train', 'test'])
def test_unreadable_checkpoint(tool, case, message, checkpoints, capsys,
                               tool_main, monkeypatch):
    """``--resume`` from a truncated checkpoint dumped the 860-line config,
    then a 31-line traceback: train --resume and test CHECKPOINT must say
    in one line, before building the runner, which file is broken."""
    monkeypatch.setenv('LOCAL_RANK', '0')
    path = checkpoints[case]
    args = [str(CONFIG)]
    args += ['--resume', str(path)] if tool == 'train' else [str(path)]
    assert tool_main(tool)(args) == 2
    line = _one_error_line(capsys, tool)
    what = '--resume checkpoint' if tool == 'train' else 'checkpoint'
    assert line == f'{what} {path}{message}'


def test_checkpoint_check_accepts_real_checkpoints(checkpoints, tmp_path):
    """The check must not reject what mmengine loads: a training
    checkpoint (also for resuming) and a bare state dict (for testing);
    resuming from a bare state dict is refused by name."""
    check_checkpoint_file(str(checkpoints['good']), resume=True)
    state = tmp_path / 'state.pth'
    torch.save(dict(weight=torch.ones(2)), state)
    check_checkpoint_file(str(state))
    with pytest.raises(ValueError, match='no meta and state_dict; expected'):
        check_checkpoint_file(str(state), resume=True)
    with pytest.raises(FileNotFoundError, match='checkpoint not found: '):
        check_checkpoint_file(str(tmp_path / 'none.pth'))
    check_checkpoint_file('https://example.org/model.pth')


@pytest.mark.parametrize('which', [0, 1])
def test_demo_empty_image(which, tmp_path, capsys, tool_main):
    """A 0-byte PNG (current or preceding) gave a deep ``cv2.error ...
    !buf.empty()`` traceback; the demo must say which image is empty."""
    images = [tmp_path / 'cur.png', tmp_path / 'prev.png']
    import cv2
    import numpy as np
    for path in images:
        cv2.imwrite(str(path), np.zeros((8, 8, 3), np.uint8))
    images[which].write_bytes(b'')
    calib = tmp_path / 'p2.txt'
    calib.write_text(SMALL_P2)
    code = tool_main('demo')([
        *map(str, images), '--cam2img',
        str(calib), '--config',
        str(CONFIG), '--checkpoint',
        str(tmp_path / 'unused.pth'), '--out-dir',
        str(tmp_path / 'out')
    ])
    assert code == 2
    what = 'current' if which == 0 else 'preceding'
    assert _one_error_line(capsys, 'demo') == (
        f'{what} image {images[which]} is empty (0 bytes); expected a PNG '
        'or JPEG file')
