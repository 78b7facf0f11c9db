"""The conversion of the authors' KITTI checkpoint
(dfm.compat.official_checkpoint) on a synthesized state dict with their
layout: every key maps and loads strictly into the official-weights
config's model, wrong files fail naming the first offending key, and each
index map reproduces the authors' computation (written here from their
definitions) in float64."""
import copy
import pickle
import re
from math import prod
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from mmdet3d.structures import Det3DDataSample
from mmengine.config import Config

# yapf: disable
from dfm.compat import (official_state_dict_shapes,
                        synthesize_official_state_dict)
from dfm.compat.official_checkpoint import (OFFICIAL_ANCHORS, OFFICIAL_CLASSES,
                                            OFFICIAL_ROTATIONS, RENAME_RULES,
                                            build_official_model,
                                            check_official_anchors,
                                            check_official_state_dict,
                                            class_permutation, config_classes,
                                            convert_official_state_dict,
                                            load_converted_state_dict,
                                            load_official_checkpoint,
                                            official_key_targets)

# yapf: enable
CONFIGS = Path(__file__).resolve().parents[2] / 'configs' / 'dfm'
OFFICIAL_CONFIG = CONFIGS / 'dfm_r34_8xb1-60e_kitti-3class-official-weights.py'
#: GroupNorm's epsilon (torch's default, which mmcv's GN layers keep)
GN_EPS = 1e-5


def plausible(state: dict) -> dict:
    """The synthesized tensors with conv weights scaled by 1 / sqrt(fan):
    standard normal weights would multiply the activations by ~30 per
    layer (the BN layers use their stored statistics), which overflows
    float32 over the 80 layers; the index maps are the same."""
    out = {}
    for name, value in state.items():
        if name.endswith('weight') and value.dim() >= 2:
            value = value / prod(value.shape[1:])**0.5
        out[name] = value
    return out


@pytest.fixture(scope='module')
def official_cfg() -> Config:
    return Config.fromfile(str(OFFICIAL_CONFIG))


@pytest.fixture(scope='module')
def classes(official_cfg):
    return config_classes(official_cfg)


@pytest.fixture(scope='module')
def official_model(official_cfg):
    return build_official_model(official_cfg).eval()


@pytest.fixture(scope='module')
def theirs() -> dict:
    return plausible(synthesize_official_state_dict(seed=0))


@pytest.fixture(scope='module')
def converted(theirs, classes):
    return convert_official_state_dict(theirs, classes)


@pytest.fixture(scope='module')
def loaded_model(official_model, converted):
    model = copy.deepcopy(official_model)
    load_converted_state_dict(model, converted[0])
    return model


@pytest.fixture(scope='module')
def model64(loaded_model):
    return copy.deepcopy(loaded_model).double()


def test_classes_keep_the_project_order(classes):
    assert classes == ('Pedestrian', 'Cyclist', 'Car')
    assert class_permutation(classes) == (1, 2, 0)


def test_every_key_maps_and_loads_strictly(official_model, loaded_model,
                                           theirs, converted):
    out, report = converted
    own = official_model.state_dict()
    assert set(out) == set(own)
    assert {
        k: tuple(v.shape)
        for k, v in out.items()
    } == {
        k: tuple(v.shape)
        for k, v in own.items()
    }
    # nothing left over: every official key is mapped or dropped
    assert dict(report.mapped) == dict(inference=349)
    assert dict(report.dropped) == dict(auxiliary_2d=47, training_only=115)
    assert sum(report.mapped.values()) + sum(
        report.dropped.values()) == len(theirs) == 511
    # 349 + the second name of each stem's shared weight + phi's bias
    assert report.written == len(own) == 352
    assert report.synthesized == ('fusion.phi.bias', )
    assert sorted(report.permuted) == sorted([
        'fusion.phi.weight', 'voxel_to_bev.conv.conv.weight',
        'bbox_head.conv_cls.weight', 'bbox_head.conv_cls.bias',
        'bbox_head.conv_reg.weight', 'bbox_head.conv_reg.bias',
        'bbox_head.conv_dir_cls.weight', 'bbox_head.conv_dir_cls.bias'
    ])
    # the loaded model holds exactly the converted tensors
    state = loaded_model.state_dict()
    for name, value in out.items():
        assert torch.equal(state[name], value), name
    # unpermuted tensors are copies; permuted ones rearrange their source
    for name, value in theirs.items():
        if not name.startswith(('lidar_model', 'norm_imitation',
                                'conv_imitation', 'neck_2d', 'bbox_head_2d')):
            for target in official_key_targets(name):
                if target in report.permuted:
                    assert torch.equal(out[target].flatten().sort()[0],
                                       value.flatten().sort()[0]), target
                else:
                    assert torch.equal(out[target], value), target
    assert torch.equal(out['fusion.phi.bias'], torch.zeros(72))
    for path in ('mono', 'stereo'):
        stem = f'aggregation.{path}_path.stem'
        assert out[f'{stem}.conv.weight'] is out[
            f'{stem}.split_conv.conv.weight']


def test_rename_rules_are_one_to_one_and_all_used():
    layout = official_state_dict_shapes()
    inference = [
        k for k in layout
        if not k.startswith(('lidar_model', 'norm_imitation', 'conv_imitation',
                             'neck_2d', 'bbox_head_2d'))
    ]
    targets = [t for k in inference for t in official_key_targets(k)]
    assert len(targets) == len(set(targets)) == 351
    used = {
        pattern
        for pattern, _ in RENAME_RULES
        for k in inference if re.fullmatch(pattern, k)
    }
    assert used == {pattern for pattern, _ in RENAME_RULES}
    with pytest.raises(ValueError, match="'neck_2d.fpn_convs.0.conv.weight'"):
        official_key_targets('neck_2d.fpn_convs.0.conv.weight')


def test_wrong_state_dicts_name_the_first_offending_key(theirs, classes):
    missing = dict(theirs)
    del missing['neck.rpnconv.0.gn.bias']
    del missing['bbox_head_3d.conv_cls.bias']
    with pytest.raises(
            ValueError, match=r"missing key 'neck\.rpnconv\.0\.gn\.bias'"):
        convert_official_state_dict(missing, classes)
    extra = dict(theirs, **{'neck.extra.weight': torch.zeros(1)})
    with pytest.raises(
            ValueError, match=r"unexpected key 'neck\.extra\.weight'"):
        check_official_state_dict(extra, 'file x.pth')
    wrong = dict(theirs)
    wrong['bbox_head_3d.conv_cls.weight'] = torch.zeros(21, 64, 3, 3)
    with pytest.raises(
            ValueError,
            match=r"x\.pth: key 'bbox_head_3d\.conv_cls\.weight' has shape "
            r'\[21, 64, 3, 3\], expected \[18, 64, 3, 3\]'):
        check_official_state_dict(wrong, 'x.pth')
    not_tensor = dict(theirs, **{'backbone.conv1.weight': [1.0]})
    with pytest.raises(ValueError, match='holds a list'):
        check_official_state_dict(not_tensor)
    with pytest.raises(ValueError, match='must be an order of'):
        convert_official_state_dict(theirs, ('Car', 'Pedestrian', 'Van'))


def test_dropped_groups_may_be_absent_or_in_spconv2_layout(theirs, classes):
    inference_only = {
        k: v
        for k, v in theirs.items()
        if not k.startswith(('lidar_model', 'norm_imitation', 'conv_imitation',
                             'neck_2d', 'bbox_head_2d'))
    }
    out, report = convert_official_state_dict(inference_only, classes)
    assert len(out) == 352 and not report.dropped
    # a spconv >= 2 environment stores the teacher's sparse weights as
    # (out, kD, kH, kW, in)
    spconv2 = dict(theirs)
    name = ('lidar_model.middle_encoder.encoder_layers.encoder_layer2.0.0.'
            'weight')
    spconv2[name] = spconv2[name].permute(4, 0, 1, 2, 3)
    check_official_state_dict(spconv2)
    spconv2[name] = spconv2[name].transpose(0, 4)  # (in, ..., out)
    with pytest.raises(ValueError, match=name):
        check_official_state_dict(spconv2)


def test_files(tmp_path, theirs):
    wrapped = {f'module.{k}': v for k, v in list(theirs.items())[:3]}
    path = tmp_path / 'mmcv1.pth'
    torch.save(
        dict(
            meta=dict(epoch=53, CLASSES=OFFICIAL_CLASSES),
            state_dict=wrapped,
            optimizer=dict(state={}, param_groups=[dict(lr=1e-4)])), path)
    state, meta = load_official_checkpoint(str(path))
    assert list(state) == list(theirs)[:3] and meta['epoch'] == 53
    text = tmp_path / 'notes.txt'
    text.write_text('not a checkpoint')
    with pytest.raises(ValueError, match=f'{text} is not a torch checkpoint'):
        load_official_checkpoint(str(text))
    listed = tmp_path / 'list.pth'
    torch.save([1, 2], listed)
    with pytest.raises(ValueError, match=f'{listed}: expected a dict'):
        load_official_checkpoint(str(listed))
    # an object weights_only loading refuses (any class outside torch's
    # allow-list), accepted when the user opts in
    code = tmp_path / 'code.pth'
    torch.save(dict(state_dict={}, meta=dict(opened=Path('/x'))), code)
    with pytest.raises(
            ValueError, match=f'{code} could not be read.*'
            '--allow-pickle'):
        load_official_checkpoint(str(code))
    assert load_official_checkpoint(
        str(code), allow_pickle=True)[1] == dict(opened=Path('/x'))
    truncated = tmp_path / 'truncated.pth'
    truncated.write_bytes(pickle.dumps({'a': 1})[:-3])
    with pytest.raises(ValueError, match=f'{truncated} could not be read'):
        load_official_checkpoint(str(truncated))
    with pytest.raises(FileNotFoundError, match='missing.pth'):
        load_official_checkpoint(str(tmp_path / 'missing.pth'))


def test_configs_without_the_release_layout_cannot_host_it(
        official_cfg, converted, classes):
    cfg = copy.deepcopy(official_cfg)
    cfg.model.aggregation.mono_path.depth_embedding = True
    with pytest.raises(
            ValueError,
            match=r"key 'aggregation\.mono_path\.stem\.depth_embedding' "
            r'\(shape \[1, 32, 72, 1, 1\]\) that no official tensor feeds'):
        load_converted_state_dict(build_official_model(cfg), converted[0])
    cfg = copy.deepcopy(official_cfg)
    cfg.model.voxel_to_bev.update(height_reduction='conv', height_stride=2)
    with pytest.raises(ValueError, match=r"'voxel_to_bev\.down\.conv"):
        load_converted_state_dict(build_official_model(cfg), converted[0])

    def head(**anchor_generator):
        head_cfg = copy.deepcopy(official_cfg.model.bbox_head)
        head_cfg.anchor_generator.update(anchor_generator)
        return MODELS.build(dict(head_cfg, in_channels=64))

    ranges = official_cfg.model.bbox_head.anchor_generator.ranges
    sizes = official_cfg.model.bbox_head.anchor_generator.sizes
    check_official_anchors(head(), classes)
    ground = [[2.0, -30.4, -1.65, 59.6, 30.4, -1.65]] * 3
    with pytest.raises(
            ValueError, match=r'ranges\[0\] \(Pedestrian\).*bottom z -0\.6'):
        check_official_anchors(head(ranges=ground), classes)
    with pytest.raises(
            ValueError, match=r'sizes\[0\] \(Pedestrian\).*\[0\.8, 0\.6'):
        check_official_anchors(head(sizes=sizes[::-1]), classes)
    with pytest.raises(ValueError, match='rotations'):
        check_official_anchors(head(rotations=[0, 0.785]), classes)
    with pytest.raises(ValueError, match='one size and one range per class'):
        check_official_anchors(
            head(ranges=ranges[:1], sizes=sizes[:1]), classes)


def test_official_anchors_in_the_config_order(official_model, classes):
    check_official_anchors(official_model.bbox_head, classes)
    generator = official_model.bbox_head.prior_generator
    # per location (size, rotation, 7): size s is class s's, rotations
    # innermost, as the head's channels (s R + r) P + k assume
    anchors = generator.grid_anchors([(4, 4)], device='cpu')[0]
    anchors = anchors.reshape(4, 4, len(classes), len(OFFICIAL_ROTATIONS), 7)
    for s, name in enumerate(classes):
        size, bottom = OFFICIAL_ANCHORS[name]
        for r, rot in enumerate(OFFICIAL_ROTATIONS):
            box = anchors[..., s, r, :]
            assert torch.allclose(box[..., 3:6], torch.tensor(size))
            assert torch.allclose(box[..., 2], torch.tensor(bottom))
            assert torch.allclose(box[..., 6], torch.tensor(rot))
    # the release's end-inclusive centres: x = linspace(2, 59.6, 288)
    xs = generator.grid_anchors([(304, 288)],
                                device='cpu')[0].reshape(304, 288, -1, 7)[0, :,
                                                                          0, 0]
    assert torch.allclose(xs, torch.linspace(2.0, 59.6, 288), atol=1e-5)


def _their_conv_module(x, state, prefix, conv, act=True, padding=1):
    """mmcv's ConvModule(conv, GN, ReLU) as the release runs it."""
    y = conv(x, state[f'{prefix}.conv.weight'], padding=padding)
    y = F.group_norm(y, 32, state[f'{prefix}.gn.weight'],
                     state[f'{prefix}.gn.bias'], GN_EPS)
    return F.relu(y) if act else y


def test_fusion_blend_equals_their_aggregate_cost(model64, theirs):
    """Their mono_stereo_aggregate (backbone_stereo): per path a logit
    head, then w = sigmoid(conv1x1(cat(stereo, mono).flatten(1, 2))) and
    w stereo + (1 - w) mono."""
    t = {k: v.double() for k, v in theirs.items()}
    gen = torch.Generator().manual_seed(1)
    stereo = torch.randn(2, 32, 72, 3, 4, generator=gen, dtype=torch.float64)
    mono = torch.randn(2, 32, 72, 3, 4, generator=gen, dtype=torch.float64)

    def pred(x, path):
        prefix = f'backbone_stereo.pred_{path}.0'
        y = _their_conv_module(x, t, f'{prefix}.0', F.conv3d)
        return F.conv3d(y, t[f'{prefix}.1.weight'], padding=1)

    cost1, mono_cost1 = pred(stereo, 'stereo'), pred(mono, 'mono')
    cost = torch.cat((cost1, mono_cost1), dim=1).flatten(1, 2)
    weight = F.conv2d(
        cost,
        t['backbone_stereo.aggregate_cost.weight']).unsqueeze(1).sigmoid()
    expected = weight * cost1 + (1 - weight) * mono_cost1
    # the weights are informative (neither saturated nor constant)
    assert 0.05 < weight.mean() < 0.95 and weight.std() > 0.05
    with torch.no_grad():
        fused, ours_weight = model64.fusion(mono, stereo)
    torch.testing.assert_close(fused, expected, rtol=0, atol=1e-12)
    torch.testing.assert_close(ours_weight, weight[:, 0], rtol=0, atol=1e-12)


def test_head_channels_follow_the_class_names(model64, theirs, classes):
    """Their LIGAAnchor3DHead: two GN conv towers, scores and direction
    bins from the classification tower, box deltas from the regression
    tower; channel (anchor of class a, rotation r, value k) in their class
    order vs ours."""
    t = {k: v.double() for k, v in theirs.items()}
    x = torch.randn(
        1,
        64,
        6,
        8,
        generator=torch.Generator().manual_seed(2),
        dtype=torch.float64)

    def tower(name):
        y = x
        for i in range(2):
            y = _their_conv_module(y, t, f'bbox_head_3d.{name}.{i}', F.conv2d)
        return y

    cls_feat, reg_feat = tower('cls_convs'), tower('reg_convs')

    def conv(feat, name, padding):
        return F.conv2d(
            feat,
            t[f'bbox_head_3d.{name}.weight'],
            t[f'bbox_head_3d.{name}.bias'],
            padding=padding)

    their_outs = dict(
        cls=conv(cls_feat, 'conv_cls', 1),
        reg=conv(reg_feat, 'conv_reg', 1),
        dir=conv(cls_feat, 'conv_dir_cls', 0))
    with torch.no_grad():
        cls, reg, dirs = model64.bbox_head((x, ))
    ours = dict(cls=cls[0], reg=reg[0], dir=dirs[0])
    rotations = len(OFFICIAL_ROTATIONS)
    for key, values in (('cls', len(classes)), ('reg', 7), ('dir', 2)):
        for anchor_class in classes:
            for r in range(rotations):
                for k in range(values):
                    value_ours = value_theirs = k
                    if key == 'cls':
                        value_ours = classes.index(classes[k])
                        value_theirs = OFFICIAL_CLASSES.index(classes[k])
                    j_ours = (classes.index(anchor_class) * rotations +
                              r) * values + value_ours
                    j_theirs = (OFFICIAL_CLASSES.index(anchor_class) *
                                rotations + r) * values + value_theirs
                    torch.testing.assert_close(
                        ours[key][:, j_ours],
                        their_outs[key][:, j_theirs],
                        rtol=0,
                        atol=1e-12)


def _small_grid_lifting(official_cfg, model):
    """The official lifting on a 3.2 x 3.2 x 4 m grid (16 x 16 x 20
    voxels): the weights do not depend on the grid's extent."""
    cfg = dict(
        official_cfg.model.voxel_lifting,
        point_cloud_range=[2.0, -1.6, -3.0, 5.2, 1.6, 1.0],
        **model.depth_bins.child_overrides()['voxel_lifting'])
    return MODELS.build(cfg).double()


def test_voxel_conv_reads_their_channel_order(official_cfg, model64, theirs):
    """Their FrustumToVoxel convolves cat([stereo feature voxels, semantic
    x depth voxels]); our _lift's concatenation is found from its output
    (the geometry channels are those that vanish with P_geo = 0)."""
    model = copy.deepcopy(model64)
    model.voxel_lifting = _small_grid_lifting(official_cfg, model)
    gen = torch.Generator().manual_seed(3)
    h, w = 8, 20
    sem = torch.randn(1, 32, h, w, generator=gen, dtype=torch.float64)
    logits = torch.randn(1, 72, h, w, generator=gen, dtype=torch.float64)
    p_geo = torch.randn(1, 32, 72, h, w, generator=gen, dtype=torch.float64)
    cam2img = torch.tensor(
        [[[20.0, 0, 40, 0], [0, 20, 10, 0], [0, 0, 1, 0], [0, 0, 0, 1]]],
        dtype=torch.float64)
    captured = []
    # the voxels enter voxel_to_bev's first conv; _lift returns its reduced
    # volume (the BEV features with the heights as channels)
    hook = model.voxel_to_bev.conv.register_forward_pre_hook(
        lambda module, args: captured.append(args[0]))
    prob = logits.softmax(dim=1)
    with torch.no_grad():
        bev = model.voxel_to_bev.volume_to_bev(
            model._lift(sem, logits, prob, p_geo, cam2img, (4 * h, 4 * w)))
        model._lift(sem, logits, prob, torch.zeros_like(p_geo), cam2img,
                    (4 * h, 4 * w))
    hook.remove()
    voxels, without_geo = captured
    geo = (voxels - without_geo).flatten(2).abs().amax(dim=2)[0] > 0
    assert int(geo.sum()) == 32 and without_geo[:, geo].abs().max() == 0
    assert voxels[:, ~geo].abs().amax(dim=(0, 2, 3, 4)).min() > 0
    their_order = torch.cat([voxels[:, geo], voxels[:, ~geo]], dim=1)
    their_module = copy.deepcopy(model.voxel_to_bev)
    with torch.no_grad():
        their_module.conv.conv.weight.copy_(
            theirs['feature_transformation.voxel_convs.0.0.conv.weight'])
        expected = their_module(their_order)
    assert bev.shape == (1, 32 * 5, 16, 16)
    torch.testing.assert_close(bev, expected, rtol=0, atol=1e-12)


def _sample(h: int, w: int) -> Det3DDataSample:
    cam2img = np.array([[180.0, 0, w / 2, 0], [0, 180.0, h / 3, 0],
                        [0, 0, 1, 0], [0, 0, 0, 1]])
    cur2prev = np.eye(4)
    cur2prev[2, 3] = -1.0  # the previous frame 1 m behind
    return Det3DDataSample(
        metainfo=dict(
            cam2img=[cam2img, cam2img],
            cur2prev=cur2prev[None],
            pose_valid=np.ones(1, bool),
            static_camera=False,
            img_shape=(h, w),
            pad_shape=(h, w)))


def test_official_model_runs_with_the_converted_weights(loaded_model):
    """Tensor mode, float32, one sample of 2 frames at 96 x 320 (the grid
    is the paper's: 20 x 304 x 288 voxels)."""
    h, w = 96, 320
    frames = torch.rand(
        2, 3, h, w, generator=torch.Generator().manual_seed(4)) * 255
    data = loaded_model.data_preprocessor(
        dict(inputs=dict(img=[frames]), data_samples=[_sample(h, w)]), False)
    assert data['inputs']['imgs'].shape == (1, 2, 3, h, w)
    with torch.no_grad():
        outs = loaded_model(**data, mode='tensor')
    assert outs['cls_scores'][0].shape == (1, 18, 304, 288)
    assert outs['bbox_preds'][0].shape == (1, 42, 304, 288)
    assert outs['dir_cls_preds'][0].shape == (1, 12, 304, 288)
    assert outs['depth_logits'].shape == (1, 72, h // 4, w // 4)
    for key in ('cls_scores', 'bbox_preds', 'dir_cls_preds'):
        assert torch.isfinite(outs[key][0]).all(), key
        assert outs[key][0].std() > 0, key
    assert torch.isfinite(outs['depth_logits']).all()
    assert torch.isfinite(outs['fusion_weight']).all()
