"""Conversion of the DfM authors' KITTI checkpoint into this project's
``DfMDetector`` state dict.

The authors' release (an mmdet3d 0.x fork, saved by mmcv 1.x as
``{'meta', 'state_dict', 'optimizer'}``) names and arranges its tensors
differently; :func:`convert_official_state_dict` maps every tensor the
official-weights config
(``configs/dfm/dfm_r34_8xb1-60e_kitti-3class-official-weights.py``) needs
and :func:`convert_official_checkpoint` writes an mmengine checkpoint that
loads strictly into that config's model.

What the conversion does (the layout of their keys:
:func:`dfm.compat.official_layout.official_state_dict_shapes`):

- Groups. The 349 keys of the modules their ``simple_test`` runs are
  mapped; the auxiliary 2D branch (``neck_2d``, ``bbox_head_2d``: 47 keys)
  is dropped, because this project's ``DfMATSSHead`` regresses
  class-agnostic boxes and cannot host their class-specific ``atss_reg``
  (12 channels), and the official-weights config runs without an auxiliary
  head; the LiDAR teacher and the imitation layers (``lidar_model``,
  ``norm_imitation``, ``conv_imitation``: 115 keys) serve training only and
  are dropped.
- Renames (:data:`RENAME_RULES`): e.g. their ``backbone_stereo`` becomes
  our ``aggregation`` paths and ``fusion`` logit heads, ``backbone_3d`` our
  ``bev_backbone``, their ``Sequential(conv, norm)`` helpers our
  ``ConvModule`` names. Their first stereo / mono 3D conv feeds both names
  of our stem's shared weight (``stem.split_conv.conv`` and ``stem.conv``).
- Transforms, exact index maps:

  - ``fusion.phi``: their ``aggregate_cost`` (a bias-free 1x1 conv) reads
    ``[stereo logits d = 0..D-1, mono logits d = 0..D-1]``; our ``phi``
    reads the two logits of each depth side by side, ``2 d`` mono and
    ``2 d + 1`` stereo (``MonoStereoFusion.forward``). The input channels
    are permuted accordingly and the bias is written as zeros.
  - ``voxel_to_bev.conv``: their voxel features are ``[stereo feature
    volume (32), semantic x depth (32)]``, ours ``[semantic x depth,
    stereo feature volume]`` (``DfMDetector._lift``); the conv's input
    channel blocks are swapped.
  - 3D head predictors: the class order. The official-weights config keeps
    this project's order (Pedestrian, Cyclist, Car), so labels, metrics and
    the per-class training assigners stay as in every other config; their
    model was trained with (Car, Pedestrian, Cyclist). Both list one anchor
    size per class in class order and rotations innermost, so the output
    channel of (size ``s``, rotation ``r``, class ``c``) is
    ``(s R + r) K + c`` for the scores, ``(s R + r) 7 + k`` for the box
    deltas and ``(s R + r) 2 + k`` for the direction bins, in both. The rows
    of ``conv_cls``, ``conv_reg`` and ``conv_dir_cls`` are permuted with the
    class permutation applied to ``s`` and ``c``. Any order of the three
    class names works (the permutation is derived from the config's
    classes); :func:`check_official_anchors` checks that the config's
    anchors are the authors' sizes, rotations and heights in that order.

Everything else (norm groups, block layouts, numerics) is the config's
business: same names and shapes can hide a different function, which only
an output comparison catches (``tests/test_compat``).
"""
import hashlib
import logging
import os.path as osp
import pickle
import re
import zipfile
from collections import Counter, OrderedDict
from dataclasses import dataclass, field
from typing import Callable, Dict, Mapping, Pattern, Sequence, Tuple, Union

import torch
from mmengine.config import Config
from mmengine.logging import print_log
from torch import Tensor, nn

from ..utils.atomic_io import atomic_write
from .official_layout import official_group, official_state_dict_shapes

#: The authors' class order (their ``class_names``, ``cfg:241``)
OFFICIAL_CLASSES: Tuple[str, ...] = ('Car', 'Pedestrian', 'Cyclist')
#: Their anchors per class (``cfg:161-168``): ``[l, w, h]`` and the box
#: bottom height in the BEV frame (the pseudo-LiDAR frame, ours)
OFFICIAL_ANCHORS: Dict[str, Tuple[Tuple[float, float, float], float]] = {
    'Car': ((3.9, 1.6, 1.56), -1.78),
    'Pedestrian': ((0.8, 0.6, 1.73), -0.6),
    'Cyclist': ((1.76, 0.6, 1.73), -0.6),
}
#: Their anchor rotations (``cfg:166``)
OFFICIAL_ROTATIONS: Tuple[float, ...] = (0.0, 1.57)
#: Channel blocks of their voxel features, in their concatenation order
#: (``mmdet3d/models/necks/feature_transformation.py:157-158``)
OFFICIAL_VOXEL_BLOCKS: Tuple[Tuple[str, int],
                             ...] = (('geometry', 32), ('semantic', 32))
#: The blocks in ``DfMDetector._lift``'s order: ``[sem x depth, P_geo]``
OURS_VOXEL_ORDER: Tuple[str, ...] = ('semantic', 'geometry')
#: Our keys without a counterpart of theirs, written by the converter: the
#: bias of ``phi`` (their ``aggregate_cost`` has none)
SYNTHESIZED_KEYS: Tuple[str, ...] = ('fusion.phi.bias', )

#: Their 3D hourglass (``hg_stereo.0`` / ``hg_mono.0``) -> our
#: ``Hourglass3D``: suffix renames
_HOURGLASS_3D = {
    'conv1.0.0.weight': 'down1.conv.weight',
    'conv1.0.1.weight': 'down1.gn.weight',
    'conv1.0.1.bias': 'down1.gn.bias',
    'conv2.0.weight': 'conv1.conv.weight',
    'conv2.1.weight': 'conv1.gn.weight',
    'conv2.1.bias': 'conv1.gn.bias',
    'conv3.0.0.weight': 'down2.conv.weight',
    'conv3.0.1.weight': 'down2.gn.weight',
    'conv3.0.1.bias': 'down2.gn.bias',
    'conv4.0.0.weight': 'conv2.conv.weight',
    'conv4.0.1.weight': 'conv2.gn.weight',
    'conv4.0.1.bias': 'conv2.gn.bias',
    'conv5.0.weight': 'up1.deconv.weight',
    'conv5.1.weight': 'up1.norm.weight',
    'conv5.1.bias': 'up1.norm.bias',
    'conv6.0.weight': 'up2.deconv.weight',
    'conv6.1.weight': 'up2.norm.weight',
    'conv6.1.bias': 'up2.norm.bias',
}
#: Their BEV ``hourglass2d`` (``backbone_3d.bev_hourglass``) -> our
#: ``BEVHourglass``: suffix renames (their ``conv5`` is the upsampling from
#: the bottom, our ``up2``)
_HOURGLASS_2D = {
    'conv1.0.0.weight': 'down1.0.conv.weight',
    'conv1.0.1.weight': 'down1.0.gn.weight',
    'conv1.0.1.bias': 'down1.0.gn.bias',
    'conv2.0.weight': 'down1.1.conv.weight',
    'conv2.1.weight': 'down1.1.gn.weight',
    'conv2.1.bias': 'down1.1.gn.bias',
    'conv3.0.0.weight': 'down2.0.conv.weight',
    'conv3.0.1.weight': 'down2.0.gn.weight',
    'conv3.0.1.bias': 'down2.0.gn.bias',
    'conv4.0.0.weight': 'down2.1.conv.weight',
    'conv4.0.1.weight': 'down2.1.gn.weight',
    'conv4.0.1.bias': 'down2.1.gn.bias',
    'conv5.0.weight': 'up2.conv.weight',
    'conv5.1.weight': 'up2.gn.weight',
    'conv5.1.bias': 'up2.gn.bias',
    'conv6.0.weight': 'up1.conv.weight',
    'conv6.1.weight': 'up1.gn.weight',
    'conv6.1.bias': 'up1.gn.bias',
}


def _table_rules(prefix: str, ours: str, table: Mapping[str, str]) -> tuple:
    """Exact-name rules ``prefix.<theirs suffix>`` -> ``ours.<suffix>``."""
    return tuple((re.escape(f'{prefix}.{theirs}'), (f'{ours}.{suffix}', ))
                 for theirs, suffix in table.items())


def _path_rules(official: str, ours: str) -> tuple:
    """The renames of one 2.5D path: ``official`` is their suffix (``''``
    stereo, ``'_mono'``), ``ours`` the aggregation path and logit head
    name (``'stereo'``, ``'mono'``)."""
    path = f'aggregation.{ours}_path'
    stem = re.escape(f'backbone_stereo.dres0{official}')
    res = re.escape(f'backbone_stereo.dres1{official}')
    return (
        (rf'{stem}\.conv\.weight', (f'{path}.stem.split_conv.conv.weight',
                                    f'{path}.stem.conv.weight')),
        (rf'{stem}\.gn\.(weight|bias)', (rf'{path}.stem.norm.\1', )),
        (rf'{res}\.(conv\.weight|gn\.weight|gn\.bias)',
         (rf'{path}.res_block.conv.\1', )),
        *_table_rules(f'backbone_stereo.hg_{ours}.0', f'{path}.hourglass',
                      _HOURGLASS_3D),
        (rf'backbone_stereo\.pred_{ours}\.0\.(.+)',
         (rf'fusion.{ours}_head.\1', )),
    )


#: ``(pattern, targets)``: an authors' inference key that fully matches
#: ``pattern`` becomes each of ``targets`` (``re`` templates); the first
#: matching rule applies.
RENAME_RULES: Tuple[Tuple[str, Tuple[str, ...]], ...] = (
    (r'backbone\.(.+)', (r'backbone.\1', )),
    (r'neck\.spp_branches\.(\d+)\.1\.(.+)', (r'neck.spp_branches.\1.\2', )),
    (r'neck\.upconv_module\.conv\.(\d+)\.0\.weight',
     (r'neck.up_convs.\1.conv.weight', )),
    (r'neck\.upconv_module\.conv\.(\d+)\.1\.(.+)',
     (r'neck.up_convs.\1.bn.\2', )),
    (r'neck\.upconv_module\.redir\.(\d+)\.0\.weight',
     (r'neck.skip_convs.\1.conv.weight', )),
    (r'neck\.upconv_module\.redir\.(\d+)\.1\.(.+)',
     (r'neck.skip_convs.\1.bn.\2', )),
    (r'neck\.lastconv\.(.+)', (r'neck.geo_head.\1', )),
    (r'neck\.rpnconv\.(.+)', (r'neck.sem_head.\1', )),
    *_path_rules('', 'stereo'),
    *_path_rules('_mono', 'mono'),
    (r'backbone_stereo\.aggregate_cost\.weight', ('fusion.phi.weight', )),
    (r'feature_transformation\.voxel_convs\.0\.0\.(.+)',
     (r'voxel_to_bev.conv.\1', )),
    (r'backbone_3d\.compress_conv\.(.+)', (r'bev_backbone.stem.\1', )),
    *_table_rules('backbone_3d.bev_hourglass', 'bev_backbone', _HOURGLASS_2D),
    (r'bbox_head_3d\.(.+)', (r'bbox_head.\1', )),
)

_COMPILED_RULES: Tuple[Tuple[Pattern, Tuple[str, ...]], ...] = tuple(
    (re.compile(pattern), targets) for pattern, targets in RENAME_RULES)


def official_key_targets(name: str) -> Tuple[str, ...]:
    """Our keys an authors' inference key is written to (one, or two for
    the stems' shared weight).

    Raises:
        ValueError: No rule of :data:`RENAME_RULES` matches ``name``.
    """
    for pattern, targets in _COMPILED_RULES:
        match = pattern.fullmatch(name)
        if match is not None:
            return tuple(match.expand(t) for t in targets)
    raise ValueError(f'official key {name!r}: no rename rule matches it')


def class_permutation(classes: Sequence[str]) -> Tuple[int, ...]:
    """``perm[c]``: the authors' index of our class ``c``.

    Args:
        classes (Sequence[str]): The config's class names, in its order.

    Raises:
        ValueError: ``classes`` is not an order of :data:`OFFICIAL_CLASSES`.
    """
    if sorted(classes) != sorted(OFFICIAL_CLASSES):
        raise ValueError(f'classes must be an order of {OFFICIAL_CLASSES} '
                         f'(the classes of the authors\' 3D head), got '
                         f'{tuple(classes)}')
    return tuple(OFFICIAL_CLASSES.index(name) for name in classes)


def phi_input_index(num_depths: int) -> Tensor:
    """``index[j]``: the authors' ``aggregate_cost`` input channel that our
    ``fusion.phi`` input channel ``j`` is (our ``2 d``: mono depth ``d`` =
    their ``D + d``; our ``2 d + 1``: stereo depth ``d`` = their ``d``)."""
    depth = torch.arange(num_depths)
    return torch.stack([num_depths + depth, depth], dim=1).flatten()


def voxel_input_index() -> Tensor:
    """``index[j]``: the authors' voxel-conv input channel that our
    ``voxel_to_bev.conv`` input channel ``j`` is (see
    :data:`OFFICIAL_VOXEL_BLOCKS` and :data:`OURS_VOXEL_ORDER`)."""
    starts, offset = {}, 0
    for name, width in OFFICIAL_VOXEL_BLOCKS:
        starts[name] = (offset, width)
        offset += width
    return torch.cat([
        torch.arange(start, start + width)
        for start, width in (starts[name] for name in OURS_VOXEL_ORDER)
    ])


def head_output_index(perm: Sequence[int], num_rotations: int, per_anchor: int,
                      permute_last: bool) -> Tensor:
    """``index[j]``: the authors' output channel of a 3D head predictor
    that our channel ``j`` is.

    Channel ``(s R + r) P + k`` holds value ``k`` of the anchor of size
    ``s`` and rotation ``r`` (``P = per_anchor`` values per anchor); sizes
    follow the classes.

    Args:
        perm (Sequence[int]): :func:`class_permutation`.
        num_rotations (int): ``R``.
        per_anchor (int): ``P``: classes (scores), 7 (box deltas) or 2
            (direction bins).
        permute_last (bool): Whether ``k`` is a class index (the scores).
    """
    index = [(perm[size] * num_rotations + rot) * per_anchor +
             (perm[k] if permute_last else k) for size in range(len(perm))
             for rot in range(num_rotations) for k in range(per_anchor)]
    return torch.tensor(index)


def _rows(index: Tensor) -> Callable[[Tensor], Tensor]:
    return lambda tensor: tensor[index].clone()


def _transforms(perm: Sequence[int],
                num_depths: int) -> Dict[str, Callable[[Tensor], Tensor]]:
    """Our key -> the function of its authors' tensor that it gets."""
    rotations = len(OFFICIAL_ROTATIONS)
    phi = phi_input_index(num_depths)
    voxel = voxel_input_index()
    transforms = {
        'fusion.phi.weight': lambda t: t[:, phi].clone(),
        'voxel_to_bev.conv.conv.weight': lambda t: t[:, voxel].clone(),
    }
    for name, per_anchor, is_class in (('conv_cls', len(perm), True),
                                       ('conv_reg', 7, False), ('conv_dir_cls',
                                                                2, False)):
        rows = _rows(head_output_index(perm, rotations, per_anchor, is_class))
        for leaf in ('weight', 'bias'):
            transforms[f'bbox_head.{name}.{leaf}'] = rows
    return transforms


def _sparse_layouts(shape: Tuple[int, ...]) -> Tuple[Tuple[int, ...], ...]:
    """The accepted shapes of a layout entry: a 5-d sparse-conv weight of
    the LiDAR teacher ``(kD, kH, kW, in, out)`` (mmcv.ops) may also be
    stored as ``(out, kD, kH, kW, in)`` (spconv 2.x)."""
    if len(shape) == 5:
        return shape, (shape[4], *shape[:4])
    return (shape, )


def check_official_state_dict(state: Mapping[str, Tensor],
                              source: str = 'state dict') -> None:
    """Check a state dict against the authors' layout.

    Every inference key must be present; keys of the auxiliary 2D and
    training-only groups may be absent (they are dropped anyway); no key
    outside the layout is accepted; every present key must have the
    layout's shape (the LiDAR teacher's sparse-conv weights in either
    sparse-conv layout).

    Args:
        state (Mapping[str, Tensor]): The authors' tensors by name, without
            a ``module.`` prefix.
        source (str): What ``state`` is, for the messages (e.g. the file).

    Raises:
        ValueError: Naming the first missing, unexpected or mis-shaped key
            (checked in that order), or a value that is not a tensor.
    """
    layout = official_state_dict_shapes()
    for name, (shape, _) in layout.items():
        if name not in state and official_group(name) == 'inference':
            raise ValueError(
                f'{source}: missing key {name!r} (shape {list(shape)}) of '
                "the authors' DfM model; expected their KITTI checkpoint "
                '(dfm_r34_1x8_kitti-3d-3class)')
    for name in state:
        if name not in layout:
            raise ValueError(
                f'{source}: unexpected key {name!r}, not in the authors\' '
                'DfM KITTI model (another model or config?)')
    for name, value in state.items():
        if not isinstance(value, Tensor):
            raise ValueError(f'{source}: key {name!r} holds a '
                             f'{type(value).__name__}, expected a tensor')
        shape = layout[name][0]
        accepted = _sparse_layouts(shape) if official_group(
            name) == 'training_only' else (shape, )
        if tuple(value.shape) not in accepted:
            raise ValueError(
                f'{source}: key {name!r} has shape {list(value.shape)}, '
                f'expected {list(shape)}')


@dataclass
class ConversionReport:
    """What a conversion did.

    Attributes:
        mapped (Counter): Authors' keys written to ours, by group.
        dropped (Counter): Authors' keys dropped, by group.
        written (int): Our keys written (the stems' shared weight counts
            twice: both of its names are in our state dict).
        synthesized (tuple[str]): Our keys with no counterpart of theirs.
        permuted (tuple[str]): Our keys whose tensor is an index map of
            theirs.
    """
    mapped: Counter = field(default_factory=Counter)
    dropped: Counter = field(default_factory=Counter)
    written: int = 0
    synthesized: Tuple[str, ...] = ()
    permuted: Tuple[str, ...] = ()

    def summary(self) -> str:
        """One line of counts."""
        mapped = ', '.join(f'{g} {n}' for g, n in self.mapped.items())
        dropped = ', '.join(f'{g} {n}' for g, n in self.dropped.items())
        return (f'mapped {sum(self.mapped.values())} official keys '
                f'({mapped}) onto {self.written} keys, of which '
                f'{len(self.permuted)} permuted and {len(self.synthesized)} '
                f'synthesized ({", ".join(self.synthesized)}); dropped '
                f'{sum(self.dropped.values())} ({dropped or "none"})')


def convert_official_state_dict(
        state: Mapping[str, Tensor],
        classes: Sequence[str],
        source: str = 'state dict') -> Tuple['OrderedDict', ConversionReport]:
    """The authors' state dict as this project's (see the module docstring).

    Args:
        state (Mapping[str, Tensor]): Their tensors by name (no ``module.``
            prefix), checked by :func:`check_official_state_dict`.
        classes (Sequence[str]): Our class order (the config's).
        source (str): What ``state`` is, for the messages.

    Returns:
        tuple[OrderedDict[str, Tensor], ConversionReport]: Our tensors by
        name (new tensors where permuted; the stems' two names share one)
        and the counts.
    """
    check_official_state_dict(state, source)
    perm = class_permutation(classes)
    phi = state['backbone_stereo.aggregate_cost.weight']
    num_depths = phi.shape[0]
    transforms = _transforms(perm, num_depths)
    report = ConversionReport()
    out = OrderedDict()
    permuted = []
    for name, value in state.items():
        group = official_group(name)
        if group != 'inference':
            report.dropped[group] += 1
            continue
        report.mapped[group] += 1
        targets = official_key_targets(name)
        transform = transforms.get(targets[0])
        if transform is not None:
            value = transform(value)
            permuted.append(targets[0])
        for target in targets:
            if target in out:
                raise ValueError(f'{source}: two official keys map onto '
                                 f'{target!r}')
            out[target] = value
    out['fusion.phi.bias'] = phi.new_zeros(num_depths)
    report.written = len(out)
    report.synthesized = SYNTHESIZED_KEYS
    report.permuted = tuple(permuted)
    return out, report


def _one_line(err: Exception) -> str:
    """A short reason from a ``torch.load`` error."""
    text = str(err)
    marker = 'WeightsUnpickler error:'
    if marker in text:
        text = text.split(marker, 1)[1].split('Check the documentation')[0]
    text = ' '.join(text.split())
    return text[:300] or type(err).__name__


def load_official_checkpoint(path: str,
                             allow_pickle: bool = False
                             ) -> Tuple['OrderedDict', dict]:
    """Read the authors' checkpoint file.

    It is loaded with ``torch.load(weights_only=True)`` (tensors and plain
    containers only: an mmcv 1.x checkpoint needs nothing more) unless
    ``allow_pickle``, which unpickles arbitrary objects and so runs any code
    the file holds: only for a file one trusts.

    Args:
        path (str): The file (mmcv 1.x ``{'meta', 'state_dict', ...}`` or a
            bare state dict).
        allow_pickle (bool): Load with ``weights_only=False``.

    Returns:
        tuple[OrderedDict[str, Tensor], dict]: The state dict with any
        ``module.`` prefix stripped, and the file's ``meta`` (empty if none).

    Raises:
        FileNotFoundError: ``path`` is not a file.
        ValueError: The file is not a torch checkpoint, cannot be read
            (with ``weights_only`` or at all), or holds no state dict.
    """
    if not osp.isfile(path):
        raise FileNotFoundError(f'official checkpoint not found: {path}')
    with open(path, 'rb') as f:
        head = f.read(2)
    if not zipfile.is_zipfile(path) and not head.startswith(b'\x80'):
        raise ValueError(
            f'official checkpoint {path} is not a torch checkpoint (neither '
            'a zip archive nor a pickle); expected the authors\' epoch_53.pth'
            ' (dfm_r34_1x8_kitti-3d-3class)')
    try:
        checkpoint = torch.load(
            path, map_location='cpu', weights_only=not allow_pickle)
    except pickle.UnpicklingError as err:
        hint = '' if allow_pickle else (
            '; weights_only loading allows tensors and plain containers '
            'only: if you trust the file, convert with --allow-pickle')
        raise ValueError(f'official checkpoint {path} could not be read '
                         f'({_one_line(err)}){hint}') from None
    except Exception as err:  # torch and pickle raise many types
        raise ValueError(f'official checkpoint {path} could not be read '
                         f'({type(err).__name__}: {_one_line(err)})') from None
    if not isinstance(checkpoint, Mapping):
        raise ValueError(f'official checkpoint {path}: expected a dict, got '
                         f'{type(checkpoint).__name__}')
    state = checkpoint.get('state_dict', checkpoint)
    if not isinstance(state, Mapping) or not all(
            isinstance(k, str) for k in state):
        raise ValueError(f'official checkpoint {path}: state_dict must map '
                         'names to tensors')
    meta = checkpoint.get('meta') if 'state_dict' in checkpoint else None
    state = OrderedDict(
        (k[len('module.'):] if k.startswith('module.') else k, v)
        for k, v in state.items())
    return state, dict(meta) if isinstance(meta, Mapping) else {}


def config_classes(cfg: Config) -> Tuple[str, ...]:
    """The class order of a config: its test dataset's ``metainfo.classes``
    (what the predicted labels index), else ``class_names``.

    Raises:
        ValueError: Neither is set.
    """
    dataset = (cfg.get('test_dataloader') or {}).get('dataset') or {}
    classes = (dataset.get('metainfo') or {}).get('classes')
    if classes is None:
        classes = cfg.get('class_names')
    if classes is None:
        raise ValueError('the config names no classes '
                         '(test_dataloader.dataset.metainfo.classes or '
                         'class_names)')
    return tuple(classes)


def check_official_anchors(head: nn.Module, classes: Sequence[str]) -> None:
    """Check that a 3D head's anchors are the authors' in ``classes``
    order, which the predictor permutation relies on.

    Args:
        head (nn.Module): ``DfMAnchor3DHead`` (its ``prior_generator``: one
            range and one size per class, ``[l, w, h]``; the range's z is
            the box bottom).
        classes (Sequence[str]): The config's class order.

    Raises:
        ValueError: The sizes, rotations or heights differ (naming the
            class and the field).
    """
    generator = head.prior_generator
    sizes = [list(map(float, s)) for s in generator.sizes]
    ranges = [list(map(float, r)) for r in generator.ranges]
    if len(sizes) != len(classes) or len(ranges) != len(classes):
        raise ValueError(
            'bbox_head.anchor_generator must have one size and one range '
            f'per class ({len(classes)}), got {len(sizes)} sizes and '
            f'{len(ranges)} ranges')
    rotations = [float(r) for r in generator.rotations]
    if not _close(rotations, OFFICIAL_ROTATIONS):
        raise ValueError('bbox_head.anchor_generator.rotations must be the '
                         f'authors\' {list(OFFICIAL_ROTATIONS)}, got '
                         f'{rotations}')
    for index, name in enumerate(classes):
        size, bottom = OFFICIAL_ANCHORS[name]
        if not _close(sizes[index], size):
            raise ValueError(
                f'bbox_head.anchor_generator.sizes[{index}] ({name}) must be '
                f"the authors' {list(size)}, got {sizes[index]}")
        heights = (ranges[index][2], ranges[index][5])
        if not _close(heights, (bottom, bottom)):
            raise ValueError(
                f'bbox_head.anchor_generator.ranges[{index}] ({name}) must '
                f"have the authors' bottom z {bottom}, got {list(heights)}")


def _close(values: Sequence[float], expected: Sequence[float]) -> bool:
    return len(values) == len(expected) and all(
        abs(a - b) <= 1e-6 for a, b in zip(values, expected))


def load_converted_state_dict(model: nn.Module,
                              state: Mapping[str, Tensor]) -> None:
    """Load converted tensors strictly.

    Raises:
        ValueError: Naming the first key of the model that ``state`` lacks,
            the first key of ``state`` the model lacks, or the first shape
            mismatch (the config is not the official-weights one, or one of
            its module options is missing).
    """
    own = model.state_dict()
    for name, value in own.items():
        if name not in state:
            raise ValueError(
                f'the model has key {name!r} (shape {list(value.shape)}) '
                'that no official tensor feeds; is the config the '
                'official-weights one?')
    for name in state:
        if name not in own:
            raise ValueError(f'converted key {name!r} is not in the model; '
                             'is the config the official-weights one?')
    for name, value in own.items():
        if tuple(state[name].shape) != tuple(value.shape):
            raise ValueError(f'converted key {name!r} has shape '
                             f'{list(state[name].shape)}, the model '
                             f'{list(value.shape)}')
    model.load_state_dict(state, strict=True)


def build_official_model(cfg: Config) -> nn.Module:
    """The model of the official-weights config (randomly initialized)."""
    from mmdet3d.registry import MODELS
    from mmengine.registry import init_default_scope
    init_default_scope('mmdet3d')
    return MODELS.build(cfg.model)


def file_sha256(path: str) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, 'rb') as f:
        for chunk in iter(lambda: f.read(1 << 20), b''):
            digest.update(chunk)
    return digest.hexdigest()


def convert_official_checkpoint(
        src: str,
        dst: str,
        config: Union[str, Config],
        allow_pickle: bool = False) -> ConversionReport:
    """Convert the authors' checkpoint file into an mmengine checkpoint of
    the official-weights config.

    The converted tensors are loaded strictly into the config's model
    before anything is written; the file holds ``state_dict`` (in the
    model's order) and ``meta`` with ``dataset_meta.classes``,
    ``converted_from`` (``src`` as given), ``converted_from_sha256`` and,
    when ``src`` has them, the authors' ``epoch`` and ``iter``.

    Args:
        src (str): The authors' file (:func:`load_official_checkpoint`).
        dst (str): The checkpoint to write (atomically).
        config (str | Config): The official-weights config or its path.
        allow_pickle (bool): See :func:`load_official_checkpoint`.

    Returns:
        ConversionReport: The counts (also logged).

    Raises:
        FileNotFoundError: ``src`` or the config does not exist.
        ValueError: ``src`` is not the authors' checkpoint, or the config's
            model cannot host it (see :func:`load_converted_state_dict`,
            :func:`check_official_anchors`).
    """
    state, meta = load_official_checkpoint(src, allow_pickle)
    cfg = config if isinstance(config, Config) else Config.fromfile(config)
    classes = config_classes(cfg)
    converted, report = convert_official_state_dict(
        state, classes, source=f'official checkpoint {src}')
    model = build_official_model(cfg)
    load_converted_state_dict(model, converted)
    check_official_anchors(model.bbox_head, classes)
    out_meta = dict(
        dataset_meta=dict(classes=list(classes)),
        converted_from=src,
        converted_from_sha256=file_sha256(src))
    for key in ('epoch', 'iter'):
        if isinstance(meta.get(key), int):
            out_meta[f'official_{key}'] = meta[key]
    ordered = OrderedDict(
        (name, converted[name]) for name in model.state_dict())
    with atomic_write(dst) as tmp:
        torch.save(dict(meta=out_meta, state_dict=ordered), tmp)
    print_log(
        f'convert_official_checkpoint: {report.summary()}; wrote {dst}',
        logger='current',
        level=logging.INFO)
    return report


__all__ = [
    'OFFICIAL_ANCHORS', 'OFFICIAL_CLASSES', 'OFFICIAL_ROTATIONS',
    'OFFICIAL_VOXEL_BLOCKS', 'OURS_VOXEL_ORDER', 'RENAME_RULES',
    'SYNTHESIZED_KEYS', 'ConversionReport', 'build_official_model',
    'check_official_anchors', 'check_official_state_dict', 'class_permutation',
    'config_classes', 'convert_official_checkpoint',
    'convert_official_state_dict', 'file_sha256', 'head_output_index',
    'load_converted_state_dict', 'load_official_checkpoint',
    'official_key_targets', 'phi_input_index', 'voxel_input_index'
]
