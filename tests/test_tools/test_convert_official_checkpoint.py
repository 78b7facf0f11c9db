"""tools/convert_official_checkpoint.py on a synthesized mmcv 1.x checkpoint
with the authors' layout: the written checkpoint passes tools/test.py's
file check and loads strictly into the official-weights config's model
with its meta; wrong inputs exit with 2 and one line naming the file or
the key."""
import hashlib
from pathlib import Path

import pytest
import torch
from mmengine.config import Config

from dfm.apis.checkpoint import load_fitting_checkpoint
from dfm.compat import synthesize_official_state_dict
from dfm.compat.official_checkpoint import build_official_model
from dfm.utils.cli_checks import check_checkpoint_file

CONFIGS = Path(__file__).resolve().parents[2] / 'configs' / 'dfm'
OFFICIAL_CONFIG = CONFIGS / 'dfm_r34_8xb1-60e_kitti-3class-official-weights.py'


@pytest.fixture(scope='module')
def official_file(tmp_path_factory) -> Path:
    """What mmcv 1.x's save_checkpoint writes for a DDP-wrapped model."""
    state = synthesize_official_state_dict(seed=0)
    path = tmp_path_factory.mktemp('official') / 'epoch_53.pth'
    torch.save(
        dict(
            meta=dict(
                epoch=53,
                iter=24592,
                mmcv_version='1.4.0',
                time='Thu Jan  1 00:00:00 2022',
                CLASSES=('Car', 'Pedestrian', 'Cyclist')),
            state_dict={
                f'module.{k}': v
                for k, v in state.items()
            },
            optimizer=dict(
                state={0: dict(step=1, exp_avg=torch.zeros(3))},
                param_groups=[dict(lr=1e-4, params=[0])])), path)
    return path


def test_converts_into_a_loadable_checkpoint(tool_main, official_file,
                                             tmp_path):
    dst = tmp_path / 'out' / 'dfm_official.pth'
    assert tool_main('convert_official_checkpoint')(
        [str(official_file), str(dst)]) == 0
    check_checkpoint_file(str(dst))
    model = build_official_model(Config.fromfile(str(OFFICIAL_CONFIG)))
    checkpoint = load_fitting_checkpoint(model, str(dst))
    meta = checkpoint['meta']
    assert meta['dataset_meta'] == dict(
        classes=['Pedestrian', 'Cyclist', 'Car'])
    assert meta['converted_from'] == str(official_file)
    assert meta['converted_from_sha256'] == hashlib.sha256(
        official_file.read_bytes()).hexdigest()
    assert (meta['official_epoch'], meta['official_iter']) == (53, 24592)
    assert list(checkpoint['state_dict']) == list(model.state_dict())
    source = torch.load(official_file, weights_only=True)['state_dict']
    assert torch.equal(model.backbone.conv1.weight,
                       source['module.backbone.conv1.weight'])
    assert not list(tmp_path.glob('out/.*.tmp*'))


def test_bad_inputs_exit_with_one_line(tool_main, official_file, tmp_path,
                                       capsys):
    convert = tool_main('convert_official_checkpoint')
    text = tmp_path / 'notes.pth'
    text.write_text('not a checkpoint')
    dst = tmp_path / 'out.pth'
    assert convert([str(text), str(dst)]) == 2
    err = capsys.readouterr().err
    assert f'{text} is not a torch checkpoint' in err
    assert len(err.strip().splitlines()) == 1
    assert convert([str(tmp_path / 'missing.pth'), str(dst)]) == 2
    assert 'official checkpoint not found' in capsys.readouterr().err
    assert convert([str(official_file), str(official_file)]) == 2
    assert 'dst must differ from src' in capsys.readouterr().err
    # a model without one of the release's layouts cannot host the weights
    other = tmp_path / 'with_depth_embedding.py'
    other.write_text(f'_base_ = [{str(OFFICIAL_CONFIG)!r}]\n'
                     'model = dict(aggregation=dict(mono_path=dict('
                     'depth_embedding=True)))\n')
    assert convert([str(official_file), str(dst), '--config', str(other)]) == 2
    assert 'that no official tensor feeds' in capsys.readouterr().err
    assert not dst.exists()
