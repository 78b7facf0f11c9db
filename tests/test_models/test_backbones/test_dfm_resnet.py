"""DfMResNet: the paper's widths/strides/dilations, shapes, alignment,
gradients, batch invariance and pretrained loading from a local file."""
import pytest
import torch
from mmdet3d.registry import MODELS
from mmdet.models.backbones import ResNet
from mmengine.model import BaseModule
from torch import nn

from dfm.models.backbones.dfm_resnet import (DfMResNet,
                                             load_shape_matched_state_dict)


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


@pytest.fixture(scope='module')
def resnet34_state_dict() -> dict:
    """A torchvision-style ResNet-34 state dict (random weights; the
    parameter names of torchvision's and mmdet's ResNet are the same)."""
    torch.manual_seed(2)
    reference = ResNet(depth=34)
    _randomize_norms(reference)
    state_dict = dict(reference.state_dict())
    state_dict['fc.weight'] = torch.randn(1000, 512)
    state_dict['fc.bias'] = torch.randn(1000)
    return state_dict


@pytest.fixture(scope='module')
def resnet34_file(resnet34_state_dict, tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp('pretrained') / 'resnet34.pth'
    torch.save(resnet34_state_dict, path)
    return str(path)


def test_pretrained_local_resnet34(resnet34_state_dict, resnet34_file):
    state_dict = resnet34_state_dict

    class Parent(BaseModule):  # init through a parent, as in a detector

        def __init__(self):
            super().__init__()
            self.backbone = MODELS.build(
                dict(
                    type='DfMResNet',
                    init_cfg=dict(type='Pretrained',
                                  checkpoint=resnet34_file)))

    parent = Parent()
    parent.init_weights()
    model = parent.backbone
    report = model.pretrained_load_report
    own = model.state_dict()
    loaded = {
        k
        for k in own if k.split('.')[0] in ('conv1', 'bn1', 'layer1', 'layer2')
    }
    assert set(report['loaded']) == loaded
    assert set(report['mismatched']) == {
        k
        for k in own if k.startswith(('layer3.', 'layer4.'))
    }
    assert set(report['unexpected']) == {
        'fc.weight', 'fc.bias',
        *(k for k in state_dict
          if k.startswith(('layer3.0.downsample', 'layer4.0.downsample')))
    }
    assert report['missing'] == []
    for k in loaded:
        torch.testing.assert_close(own[k], state_dict[k], rtol=0, atol=0)
    # the layers that cannot load keep the from-scratch initialization
    # (zero-initialized last norm of each residual block)
    assert model.layer3[0].bn2.weight.abs().sum() == 0
    assert model.layer1[0].bn2.weight.abs().sum() > 0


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
    for checkpoint in (str(tmp_path / 'absent.pth'), 'torchvision://resnet34'):
        model = DfMResNet(
            init_cfg=dict(type='Pretrained', checkpoint=checkpoint))
        with pytest.raises(FileNotFoundError, match='local file'):
            model.init_weights()
    model = DfMResNet(
        init_cfg=dict(
            type='Pretrained', checkpoint=resnet34_file, prefix='x.'))
    with pytest.raises(ValueError, match="prefix 'x.'"):
        model.init_weights()


def test_load_shape_matched_state_dict_rejects_non_tensors():
    with pytest.raises(ValueError, match="'conv1.weight'"):
        load_shape_matched_state_dict(DfMResNet(), {'conv1.weight': 1.0})
