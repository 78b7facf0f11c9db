"""DfMResNet: the paper's widths/strides/dilations, shapes, alignment,
gradients, batch invariance, the blocks without final ReLU and pretrained
loading (local files and ``torchvision://`` through the torch.hub cache)."""
import urllib.error
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from mmdet.models.backbones import ResNet
from mmdet.models.backbones.resnet import BasicBlock, Bottleneck
from mmengine.model import BaseModule
from torch import nn

from dfm.models.backbones.dfm_resnet import DfMResNet
from dfm.models.backbones.pretrained import (CONFIG_KEY,
                                             load_shape_matched_state_dict,
                                             torchvision_url)
from dfm.models.backbones.residual_blocks import (BasicBlockWithoutFinalReLU,
                                                  BottleneckWithoutFinalReLU)

#: torchvision's ResNet-34 ImageNet file (torchvision >= 0.10; the authors'
#: config names the older upload resnet34-333f7ec4.pth)
RESNET34_URL = 'https://download.pytorch.org/models/resnet34-b627a593.pth'


def _randomize_norms(model: nn.Module) -> None:
    """Non-trivial affine parameters and statistics for every norm layer."""
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, (nn.BatchNorm2d, nn.GroupNorm)):
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 2.0)


def test_paper_architecture():
    model = MODELS.build(dict(type='DfMResNet'))
    assert isinstance(model, DfMResNet) and isinstance(model, ResNet)
    assert isinstance(model.maxpool, nn.Identity)
    assert model.out_channels == (64, 128, 128, 128)
    assert [len(getattr(model, f'layer{i}'))
            for i in range(1, 5)] == [3, 4, 6, 3]  # ResNet-34
    expected = dict(  # stage: (width, stride of block 0, dilation)
        layer1=(64, 1, 1),
        layer2=(128, 2, 1),
        layer3=(128, 1, 2),
        layer4=(128, 1, 4))
    for name, (width, stride, dilation) in expected.items():
        for i, block in enumerate(getattr(model, name)):
            assert block.conv1.out_channels == width
            assert block.conv2.out_channels == width
            assert block.conv1.stride == ((stride, stride) if i == 0 else
                                          (1, 1))
            assert block.conv1.dilation == (dilation, dilation)
            assert block.conv1.padding == (dilation, dilation)  # "same"
    # only layer2 changes width/stride, so only it has a (strided 1x1)
    # shortcut; layer3/4 keep 128 channels at stride 4
    assert model.layer1[0].downsample is None
    assert model.layer2[0].downsample[0].stride == (2, 2)
    assert model.layer2[0].downsample[0].kernel_size == (1, 1)
    assert model.layer3[0].downsample is None
    assert model.layer4[0].downsample is None
    assert model.norm_eval is False
    assert model.eval() is model and not model.training


def test_parameter_count_matches_widths():
    model = DfMResNet()

    def conv_bn(cin, cout, k):
        return cin * cout * k * k + 2 * cout

    expected = conv_bn(3, 64, 7)
    cin = 64
    for width, blocks in zip((64, 128, 128, 128), (3, 4, 6, 3)):
        for i in range(blocks):
            expected += conv_bn(cin, width, 3) + conv_bn(width, width, 3)
            if i == 0 and cin != width:
                expected += conv_bn(cin, width, 1)
            cin = width
    count = sum(p.numel() for p in model.parameters())
    resnet34 = sum(p.numel() for p in ResNet(depth=34).parameters())
    print(f'DfMResNet params: {count} (mmdet ResNet-34 without fc: '
          f'{resnet34})')
    assert count == expected == 4006720
    assert resnet34 == 21284672


@pytest.mark.parametrize('size', [(2, 32, 64), (1, 30, 61)])
def test_output_shapes(size):
    model = DfMResNet()
    batch, h, w = size
    with torch.no_grad():
        outs = model(torch.randn(batch, 3, h, w))
    h2, w2 = -(-h // 2), -(-w // 2)
    h4, w4 = -(-h // 4), -(-w // 4)
    assert [tuple(o.shape) for o in outs] == [(batch, 64, h2, w2),
                                              (batch, 128, h4, w4),
                                              (batch, 128, h4, w4),
                                              (batch, 128, h4, w4)]


@pytest.mark.numerics
def test_flip_equivariance_proves_centring():
    """With left-right symmetric kernels the network commutes with a flip
    ``u -> W - 1 - u`` exactly when stride-s pixel j sits on image pixel
    s * j: for W = 4m + 1 the flip maps 4j to 4(m - j). For W = 4m + 3 it
    maps 4j to 4(m - j) + 2, between feature pixels: no equivariance (the
    control that shows the check can fail)."""
    torch.manual_seed(0)
    model = DfMResNet()
    _randomize_norms(model)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.Conv2d):
                m.weight.copy_((m.weight + m.weight.flip(-1)) / 2)
    model.eval().double()
    # float64: the flipped image sums each conv's products in another
    # order, which differs by at most K * 2**-53 * sum|terms| ~ 1e-12 for
    # K <= 4608 (a float32 comparison would need ~1e-4)
    with torch.no_grad():
        x = torch.randn(1, 3, 12, 65, dtype=torch.float64)
        for out, out_flip in zip(model(x), model(x.flip(-1))):
            torch.testing.assert_close(
                out.flip(-1), out_flip, atol=1e-10, rtol=0)
        x = torch.randn(1, 3, 12, 67, dtype=torch.float64)
        out, out_flip = model(x)[-1], model(x.flip(-1))[-1]
        assert (out.flip(-1) - out_flip).abs().max() > 0.05


@pytest.mark.numerics
def test_batch_invariance_eval():
    torch.manual_seed(1)
    model = DfMResNet()
    _randomize_norms(model)
    model.eval().double()
    # float64: batch-of-1 and batch-of-3 kernels sum the K <= 4608 (512 x
    # 3 x 3) products of a conv in other orders, which differs by at most
    # K * 2**-53 * sum|terms| ~ 1e-12 here (float32's 2**-24 allows ~1e-4)
    x = torch.randn(3, 3, 16, 24, dtype=torch.float64)
    with torch.no_grad():
        batched = model(x)
        single = [model(x[i:i + 1]) for i in range(3)]
    for level, out in enumerate(batched):
        torch.testing.assert_close(
            out, torch.cat([s[level] for s in single]), atol=1e-10, rtol=0)


@pytest.mark.parametrize('norm_cfg', [
    dict(type='BN', requires_grad=True),
    dict(type='GN', num_groups=32, requires_grad=True)
])
def test_gradients_reach_every_parameter(norm_cfg):
    # PyTorch's default init (no zero-initialized residual norms), so every
    # parameter is on a path with a non-zero gradient
    model = DfMResNet(norm_cfg=norm_cfg)
    norm_type = nn.GroupNorm if norm_cfg['type'] == 'GN' else nn.BatchNorm2d
    assert isinstance(model.norm1, norm_type)
    model.train()
    outs = model(torch.randn(2, 3, 16, 24))
    sum(o.square().mean() for o in outs).backward()
    for name, param in model.named_parameters():
        assert param.grad is not None, name
        assert torch.isfinite(param.grad).all(), name
        assert param.grad.abs().sum() > 0, name


def test_bad_arguments():
    with pytest.raises(ValueError, match='num_stages'):
        DfMResNet(stage_channels=(64, 128, 128))
    with pytest.raises(ValueError, match='avg_down'):
        DfMResNet(avg_down=True)
    with pytest.raises(ValueError, match='Pretrained'):
        DfMResNet(init_cfg=dict(type='Pretrained'))


def _bn(x: torch.Tensor, bn: nn.BatchNorm2d) -> torch.Tensor:
    """Eval-mode batch norm by its formula."""
    shape = (1, -1, 1, 1)
    return ((x - bn.running_mean.view(shape)) /
            torch.sqrt(bn.running_var.view(shape) + bn.eps) *
            bn.weight.view(shape) + bn.bias.view(shape))


def _shortcut(block: nn.Module, x: torch.Tensor, stride: int):
    if block.downsample is None:
        return x
    conv, bn = block.downsample
    return _bn(F.conv2d(x, conv.weight, stride=stride), bn)


def _basic_sum(block, x, stride: int, dilation: int) -> torch.Tensor:
    """conv path + shortcut of a BasicBlock, before any final ReLU."""
    out = F.conv2d(
        x,
        block.conv1.weight,
        stride=stride,
        padding=dilation,
        dilation=dilation)
    out = _bn(out, block.bn1).clamp(min=0)
    out = _bn(F.conv2d(out, block.conv2.weight, padding=1), block.bn2)
    return out + _shortcut(block, x, stride)


def _bottleneck_sum(block, x, stride: int, dilation: int) -> torch.Tensor:
    """conv path + shortcut of a (pytorch-style) Bottleneck."""
    out = _bn(F.conv2d(x, block.conv1.weight), block.bn1).clamp(min=0)
    out = F.conv2d(
        out,
        block.conv2.weight,
        stride=stride,
        padding=dilation,
        dilation=dilation)
    out = _bn(out, block.bn2).clamp(min=0)
    out = _bn(F.conv2d(out, block.conv3.weight), block.bn3)
    return out + _shortcut(block, x, stride)


#: (stage, block, in channels, stride, dilation) of the paper's blocks
#: checked by hand: the strided one with a 1x1 shortcut, a dilated one,
#: the dilated first block of the last stage
PAPER_BLOCKS = [('layer2', 0, 64, 2, 1), ('layer3', 1, 128, 1, 2),
                ('layer4', 0, 128, 1, 4)]


@pytest.mark.parametrize('block_with_final_relu', [False, True])
def test_block_output_by_hand(block_with_final_relu):
    """Without the final ReLU a block outputs conv path + shortcut, which
    can be negative; with it, ReLU of that (mmdet's BasicBlock). float64:
    the hand convolutions sum in the kernels' order, so only rounding
    (~1e-15 relative) separates the two."""
    torch.manual_seed(3)
    model = DfMResNet(block_with_final_relu=block_with_final_relu)
    _randomize_norms(model)
    model.eval().double()
    expected_type = (
        BasicBlock if block_with_final_relu else BasicBlockWithoutFinalReLU)
    assert all(
        type(block) is expected_type for stage in model.res_layers
        for block in getattr(model, stage))
    for stage, index, channels, stride, dilation in PAPER_BLOCKS:
        block = getattr(model, stage)[index]
        x = torch.randn(2, channels, 9, 14, dtype=torch.float64)
        with torch.no_grad():
            out = block(x)
            expected = _basic_sum(block, x, stride, dilation)
        if block_with_final_relu:
            expected = expected.clamp(min=0)
        else:
            assert (out < -0.1).any(), stage
        torch.testing.assert_close(out, expected, rtol=1e-12, atol=1e-12)


def test_bottleneck_without_final_relu_by_hand():
    torch.manual_seed(4)
    model = DfMResNet(
        depth=50, stage_channels=(8, 8, 8, 8), block_with_final_relu=False)
    _randomize_norms(model)
    model.eval().double()
    assert all(
        type(block) is BottleneckWithoutFinalReLU for stage in model.res_layers
        for block in getattr(model, stage))
    assert model.out_channels == (32, 32, 32, 32)
    for stage, index, channels, stride, dilation in [('layer1', 0, 64, 1, 1),
                                                     ('layer2', 0, 32, 2, 1),
                                                     ('layer4', 1, 32, 1, 4)]:
        block = getattr(model, stage)[index]
        assert isinstance(block, Bottleneck)
        x = torch.randn(2, channels, 9, 14, dtype=torch.float64)
        with torch.no_grad():
            out = block(x)
            expected = _bottleneck_sum(block, x, stride, dilation)
        assert (out < -0.1).any(), stage
        torch.testing.assert_close(out, expected, rtol=1e-12, atol=1e-12)


def test_final_relu_option_keeps_parameters_and_default():
    """Same names and shapes either way (checkpoints load strictly into
    both); the default is mmdet's ResNet block for block, and the option
    changes the outputs."""
    torch.manual_seed(5)
    plain = DfMResNet()
    without = DfMResNet(block_with_final_relu=False)
    assert {
        k: v.shape
        for k, v in plain.state_dict().items()
    } == {
        k: v.shape
        for k, v in without.state_dict().items()
    }
    assert [n for n, _ in plain.named_modules()
            ] == [n for n, _ in without.named_modules()]
    _randomize_norms(plain)
    without.load_state_dict(plain.state_dict(), strict=True)
    plain.eval().double()
    without.eval().double()
    x = torch.randn(1, 3, 16, 24, dtype=torch.float64)
    with torch.no_grad():
        outs, outs_without = plain(x), without(x)
    assert all((o >= 0).all() for o in outs)
    assert all((o < 0).any() for o in outs_without)
    # the default DfMResNet with ResNet-34's widths, strides and max-pool
    # is mmdet's ResNet-34: same operations in the same order, so
    # bitwise-equal outputs
    mmdet_like = DfMResNet(
        stage_channels=(64, 128, 256, 512),
        strides=(1, 2, 2, 2),
        dilations=(1, 1, 1, 1),
        with_max_pool=True)
    reference = ResNet(depth=34)
    _randomize_norms(reference)
    mmdet_like.load_state_dict(reference.state_dict(), strict=True)
    mmdet_like.eval().double()
    reference.eval()  # mmdet's train() returns None
    reference.double()
    x = torch.randn(1, 3, 32, 48, dtype=torch.float64)
    with torch.no_grad():
        for out, ref in zip(mmdet_like(x), reference(x)):
            torch.testing.assert_close(out, ref, rtol=0, atol=0)


def test_without_final_relu_checkpointing_same_gradients():
    """``with_cp`` recomputes the blocks in the backward pass: same outputs
    and gradients (float64, the same kernels run twice)."""
    torch.manual_seed(6)
    kwargs = dict(
        depth=18, stage_channels=(8, 16, 16, 16), block_with_final_relu=False)
    plain = DfMResNet(**kwargs).double()
    checkpointed = DfMResNet(with_cp=True, **kwargs).double()
    checkpointed.load_state_dict(plain.state_dict())
    x = torch.randn(2, 3, 16, 24, dtype=torch.float64)
    grads = []
    for model in (plain, checkpointed):
        model.train()
        loss = sum(o.square().mean() for o in model(x))
        loss.backward()
        grads.append({n: p.grad for n, p in model.named_parameters()})
    for name, grad in grads[0].items():
        torch.testing.assert_close(
            grads[1][name], grad, rtol=1e-10, atol=1e-12, msg=name)


BN_TENSORS = ('weight', 'bias', 'running_mean', 'running_var',
              'num_batches_tracked')


def _block_names(stage: int, blocks: int) -> set:
    """Tensor names of the BasicBlocks of ``layer{stage}`` (no shortcut)."""
    return {
        f'layer{stage}.{b}.{name}'
        for b in range(blocks)
        for name in ('conv1.weight', 'conv2.weight', *(f'bn{i}.{t}'
                                                       for i in (1, 2)
                                                       for t in BN_TENSORS))
    }


def _shortcut_names(stage: int) -> set:
    return {f'layer{stage}.0.downsample.0.weight'
            } | {f'layer{stage}.0.downsample.1.{t}'
                 for t in BN_TENSORS}


#: ResNet-34 tensors that load into the paper's DfMResNet: the stem,
#: layer1 and layer2 (same widths and strides as torchvision's)
RESNET34_LOADED = ({'conv1.weight'} | {f'bn1.{t}'
                                       for t in BN_TENSORS}
                   | _block_names(1, 3) | _block_names(2, 4)
                   | _shortcut_names(2))
#: the paper's layer3/layer4 (128 wide instead of 256/512): every tensor
#: differs in shape and keeps its initialization
RESNET34_SKIPPED = _block_names(3, 6) | _block_names(4, 3)
#: only in the checkpoint: the classifier and the 256/512-wide shortcuts
#: (the paper's layer3/layer4 keep 128 channels at stride 4: no shortcut)
RESNET34_IGNORED = {'fc.weight', 'fc.bias'
                    } | _shortcut_names(3) | _shortcut_names(4)


@pytest.fixture(scope='module')
def resnet34_state_dict() -> dict:
    """A torchvision-style ResNet-34 state dict with random weights.

    torchvision itself is not installed here (the PyPI wheel needs CUDA
    libraries this CPU build of torch lacks); mmdet's ResNet-34 has the
    same tensor names and shapes as ``torchvision.models.resnet34()``, and
    the classifier is added. The count is torchvision's (218 entries).
    """
    torch.manual_seed(2)
    reference = ResNet(depth=34)
    _randomize_norms(reference)
    state_dict = dict(reference.state_dict())
    state_dict['fc.weight'] = torch.randn(1000, 512)
    state_dict['fc.bias'] = torch.randn(1000)
    assert len(state_dict) == 218
    assert set(state_dict) == (
        RESNET34_LOADED | RESNET34_SKIPPED
        | RESNET34_IGNORED)
    return state_dict


@pytest.fixture(scope='module')
def resnet34_file(resnet34_state_dict, tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp('pretrained') / 'resnet34.pth'
    torch.save(resnet34_state_dict, path)
    return str(path)


def _init_through_parent(checkpoint: str, **backbone) -> DfMResNet:
    """Build DfMResNet in a parent module and run mmengine's init_weights
    from the parent, as a detector does."""

    class Parent(BaseModule):

        def __init__(self):
            super().__init__()
            self.backbone = MODELS.build(
                dict(
                    type='DfMResNet',
                    init_cfg=dict(type='Pretrained', checkpoint=checkpoint),
                    **backbone))

    parent = Parent()
    parent.init_weights()
    return parent.backbone


def _assert_resnet34_loaded(model: DfMResNet, state_dict: dict) -> None:
    report = model.pretrained_load_report
    own = model.state_dict()
    assert set(report['loaded']) == RESNET34_LOADED
    assert set(report['mismatched']) == RESNET34_SKIPPED
    assert set(report['unexpected']) == RESNET34_IGNORED
    assert report['missing'] == []
    assert (len(RESNET34_LOADED), len(RESNET34_SKIPPED),
            len(RESNET34_IGNORED)) == (96, 108, 14)
    for k in RESNET34_LOADED:
        torch.testing.assert_close(own[k], state_dict[k], rtol=0, atol=0)
    # the layers that cannot load keep the from-scratch initialization
    # (zero-initialized last norm of each residual block)
    assert model.layer3[0].bn2.weight.abs().sum() == 0
    assert model.layer1[0].bn2.weight.abs().sum() > 0


@pytest.mark.parametrize('block_with_final_relu', [True, False])
def test_pretrained_local_resnet34(resnet34_state_dict, resnet34_file,
                                   block_with_final_relu):
    model = _init_through_parent(
        resnet34_file, block_with_final_relu=block_with_final_relu)
    _assert_resnet34_loaded(model, resnet34_state_dict)


def test_pretrained_without_bn_counters(resnet34_state_dict, tmp_path):
    """Files saved before BatchNorm had ``num_batches_tracked`` (such as the
    2017 resnet34-333f7ec4.pth) load the same tensors; the counters keep
    their initial value."""
    state_dict = {
        k: v
        for k, v in resnet34_state_dict.items()
        if not k.endswith('num_batches_tracked')
    }
    path = tmp_path / 'resnet34-legacy.pth'
    torch.save(state_dict, path)
    model = _init_through_parent(str(path))
    report = model.pretrained_load_report
    counters = {k for k in model.state_dict() if 'num_batches_tracked' in k}
    assert len(counters) == 34
    assert set(report['loaded']) == RESNET34_LOADED - counters
    assert set(report['missing']) == counters
    assert set(report['mismatched']) == RESNET34_SKIPPED - counters


@pytest.fixture
def torch_home(tmp_path, monkeypatch) -> Path:
    """An empty ``TORCH_HOME`` with downloads failing as without network
    (torch.hub's download function raises what urllib raises offline)."""
    home = tmp_path / 'torch_home'
    monkeypatch.setenv('TORCH_HOME', str(home))
    monkeypatch.setattr(torch.hub, '_hub_dir', None)

    def offline(url, dst, *args, **kwargs):
        raise urllib.error.URLError('[Errno 101] Network is unreachable')

    monkeypatch.setattr(torch.hub, 'download_url_to_file', offline)
    return home


def test_torchvision_url():
    assert torchvision_url('torchvision://resnet34') == RESNET34_URL


def test_pretrained_torchvision_from_hub_cache(resnet34_state_dict,
                                               torch_home):
    """``torchvision://resnet34`` goes through mmengine's CheckpointLoader
    and torch.hub, which reads its cache instead of downloading."""
    cache = torch_home / 'hub' / 'checkpoints'
    cache.mkdir(parents=True)
    torch.save(resnet34_state_dict, cache / 'resnet34-b627a593.pth')
    model = _init_through_parent('torchvision://resnet34')
    _assert_resnet34_loaded(model, resnet34_state_dict)


def test_pretrained_torchvision_offline_error(torch_home):
    model = DfMResNet(
        init_cfg=dict(type='Pretrained', checkpoint='torchvision://resnet34'))
    with pytest.raises(OSError) as info:
        model.init_weights()
    message = str(info.value)
    assert f'{CONFIG_KEY}=/path/to/resnet34-b627a593.pth' in message
    assert CONFIG_KEY == 'model.backbone.init_cfg.checkpoint'
    assert RESNET34_URL in message
    assert 'Network is unreachable' in message
    assert str(torch_home / 'hub' / 'checkpoints' /
               'resnet34-b627a593.pth') in message
    assert isinstance(info.value.__cause__, urllib.error.URLError)
    # nothing was loaded: the backbone keeps its initialization
    assert not hasattr(model, 'pretrained_load_report')


def test_pretrained_torchvision_bad_cached_file_not_wrapped(torch_home):
    """Only the download is wrapped: a broken file already in the cache
    raises torch's own error, without the advice to download it."""
    cache = torch_home / 'hub' / 'checkpoints'
    cache.mkdir(parents=True)
    (cache / 'resnet34-b627a593.pth').write_bytes(b'not a checkpoint')
    model = DfMResNet(
        init_cfg=dict(type='Pretrained', checkpoint='torchvision://resnet34'))
    with pytest.raises(Exception) as info:
        model.init_weights()
    assert CONFIG_KEY not in str(info.value)
    assert not isinstance(info.value.__cause__, urllib.error.URLError)


def test_pretrained_prefix_and_groupnorm(resnet34_state_dict, tmp_path):
    state_dict = resnet34_state_dict
    path = tmp_path / 'detector.pth'
    torch.save(
        dict(
            state_dict={
                f'backbone.{k}': v
                for k, v in state_dict.items()
            },
            meta=dict(epoch=1)), path)
    model = DfMResNet(
        norm_cfg=dict(type='GN', num_groups=32),
        init_cfg=dict(
            type='Pretrained', checkpoint=str(path), prefix='backbone.'))
    model.init_weights()
    report = model.pretrained_load_report
    assert 'conv1.weight' in report['loaded']
    assert 'layer2.3.conv2.weight' in report['loaded']
    assert 'gn1.weight' in report['missing']
    assert 'bn1.running_mean' in report['unexpected']
    # GroupNorm has no BN statistics: only the convolutions load (not the
    # BN affine parameters into the same-named GroupNorm of the shortcut)
    assert all('conv' in k or 'downsample.0' in k for k in report['loaded'])
    assert 'layer2.0.downsample.1.weight' in report['mismatched']
    torch.testing.assert_close(model.conv1.weight, state_dict['conv1.weight'])


def test_pretrained_bad_files(resnet34_file, tmp_path):
    for checkpoint in (str(tmp_path / 'absent.pth'), 'open-mmlab://resnet34'):
        model = DfMResNet(
            init_cfg=dict(type='Pretrained', checkpoint=checkpoint))
        with pytest.raises(FileNotFoundError, match='local file'):
            model.init_weights()
    model = DfMResNet(
        init_cfg=dict(type='Pretrained', checkpoint='torchvision://resnet35'))
    with pytest.raises(ValueError, match="'resnet35' is not a torchvision"):
        model.init_weights()
    model = DfMResNet(
        init_cfg=dict(
            type='Pretrained', checkpoint=resnet34_file, prefix='x.'))
    with pytest.raises(ValueError, match="prefix 'x.'"):
        model.init_weights()


def test_load_shape_matched_state_dict_rejects_non_tensors():
    with pytest.raises(ValueError, match="'conv1.weight'"):
        load_shape_matched_state_dict(DfMResNet(), {'conv1.weight': 1.0})
