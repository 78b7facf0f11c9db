"""The modified ResNet of DfM (appendix "Network Architecture").

A ResNet-34 without max-pool whose stages keep the features at stride 4:
strides ``(1, 2, 1, 1)``, dilations ``(1, 1, 2, 4)`` and stage widths
``(64, 128, 128, 128)`` instead of ResNet's ``base * 2**i``. Built on mmdet's
:class:`~mmdet.models.backbones.ResNet` (same blocks, ``ResLayer``, stem,
freezing and initialization), so torchvision/mmdet ResNet checkpoints use the
same parameter names.

Stride alignment (``docs/conventions.md``, "Feature maps of stride s"): every
strided layer is a stride-2 convolution with an odd kernel and "same" padding
(7x7/3, 3x3/1, 1x1/0), so an input of ``n`` pixels gives ``ceil(n / 2)``
outputs and output pixel ``j`` is centred on input pixel ``2 j``. Stage ``i``
output pixel ``j`` is therefore centred on image coordinate ``s_i * j`` with
``s_i = (2, 4, 4, 4)`` for the default strides, for any input size. The
average-pooling shortcut (``avg_down=True``) would centre the shortcut on
``2 j + 0.5`` and is rejected.
"""
import os.path as osp
from typing import Dict, List, Optional, Sequence, Union

import torch
from mmdet3d.registry import MODELS
from mmdet.models.backbones import ResNet
from mmdet.models.layers import ResLayer
from mmengine.logging import print_log
from mmengine.model.weight_init import update_init_info
from mmengine.runner import CheckpointLoader
from torch import nn


def load_shape_matched_state_dict(
        module: nn.Module,
        state_dict: Dict[str, torch.Tensor]) -> Dict[str, List[str]]:
    """Load the sub-modules of ``state_dict`` that match in shape and kind.

    Unlike ``load_state_dict(strict=False)``, a shape mismatch skips (and
    reports) instead of raising. Sub-modules are loaded whole or not at all:
    a sub-module is skipped if one of its tensors differs in shape, or if
    the checkpoint holds a tensor the sub-module lacks (another layer type,
    e.g. a BatchNorm's ``running_mean`` for a GroupNorm of the same name).
    Tensors only the module has (e.g. ``num_batches_tracked``) may be
    absent.

    Args:
        module (nn.Module): The module to load into (in place).
        state_dict (dict[str, Tensor]): Source tensors by parameter/buffer
            name, relative to ``module``.

    Returns:
        dict[str, list[str]]: Sorted names under ``'loaded'``,
        ``'mismatched'`` (in both but skipped as above: kept as
        initialized), ``'unexpected'`` (only in ``state_dict``) and
        ``'missing'`` (only in ``module``).
    """
    own = module.state_dict()
    for name, value in state_dict.items():
        if not isinstance(value, torch.Tensor):
            raise ValueError(f'state_dict entry {name!r} is a '
                             f'{type(value).__name__}, expected a Tensor')

    def owner(name: str) -> str:
        return name.rpartition('.')[0]

    own_modules = {owner(name) for name in own}
    common = [name for name in state_dict if name in own]
    mismatched_modules = {
        owner(name)
        for name in common if own[name].shape != state_dict[name].shape
    } | {
        owner(name)
        for name in state_dict
        if name not in own and owner(name) in own_modules
    }
    matched = {
        name: state_dict[name]
        for name in common if owner(name) not in mismatched_modules
    }
    module.load_state_dict(matched, strict=False)
    return dict(
        loaded=sorted(matched),
        mismatched=sorted(name for name in common if name not in matched),
        unexpected=sorted(name for name in state_dict if name not in own),
        missing=sorted(name for name in own if name not in state_dict))


def read_local_state_dict(
        checkpoint: str,
        prefix: Optional[str] = None) -> Dict[str, torch.Tensor]:
    """Read a state dict from a local checkpoint file, never downloading.

    Accepts a plain state dict (torchvision style) or a dict holding it under
    ``'state_dict'`` (mmengine style); a leading ``'module.'`` (DDP) is
    removed.

    Args:
        checkpoint (str): Path of a local ``.pth`` file.
        prefix (str, optional): Keep only the entries under this sub-module
            name (e.g. ``'backbone.'`` for a detector checkpoint), with the
            prefix removed.

    Returns:
        dict[str, Tensor]: The state dict.
    """
    if not isinstance(checkpoint, str) or not osp.isfile(checkpoint):
        raise FileNotFoundError(
            f'pretrained checkpoint {checkpoint!r} is not a local file '
            '(DfMResNet loads local files only and never downloads)')
    ckpt = CheckpointLoader.load_checkpoint(checkpoint, map_location='cpu')
    if not isinstance(ckpt, dict):
        raise ValueError(f'{checkpoint}: expected a dict (a state dict or '
                         f'{{"state_dict": ...}}), got {type(ckpt).__name__}')
    state_dict = ckpt.get('state_dict', ckpt)
    state_dict = {
        (name[len('module.'):] if name.startswith('module.') else name): value
        for name, value in state_dict.items()
    }
    if prefix:
        prefix = prefix if prefix.endswith('.') else prefix + '.'
        state_dict = {
            name[len(prefix):]: value
            for name, value in state_dict.items() if name.startswith(prefix)
        }
        if not state_dict:
            raise ValueError(
                f'{checkpoint}: no entry starts with prefix {prefix!r}')
    return state_dict


def _summary(names: Sequence[str]) -> str:
    """``'layer1 (30), layer2 (41)'``: tensor counts per top-level module."""
    counts: Dict[str, int] = {}
    for name in names:
        top = name.split('.')[0]
        counts[top] = counts.get(top, 0) + 1
    if not counts:
        return 'none'
    return ', '.join(f'{top} ({count})' for top, count in counts.items())


@MODELS.register_module()
class DfMResNet(ResNet):
    """ResNet with free per-stage widths, no max-pool and stride-4 features.

    The defaults are the paper's backbone. Output ``i`` has
    ``stage_channels[i] * block.expansion`` channels (``self.out_channels``).

    Args:
        depth (int): ResNet depth (18, 34: BasicBlock; 50, 101, 152:
            Bottleneck). Defaults to 34.
        stage_channels (Sequence[int]): Width (``planes``) of each stage.
            Defaults to (64, 128, 128, 128).
        strides (Sequence[int]): Stride of the first block of each stage.
            Defaults to (1, 2, 1, 1).
        dilations (Sequence[int]): Dilation of each stage.
            Defaults to (1, 1, 2, 4).
        with_max_pool (bool): Keep ResNet's stem max-pool. Defaults to False.
        norm_cfg (dict): Normalization layers, e.g. ``dict(type='BN')`` or
            ``dict(type='GN', num_groups=32)`` (CPU-distributed training).
            Defaults to BN.
        norm_eval (bool): Freeze BN statistics in training mode. Defaults to
            False (the paper trains the whole network).
        init_cfg (dict | list[dict], optional): mmengine init config. A
            ``dict(type='Pretrained', checkpoint=PATH, prefix=None)`` entry
            loads a *local* checkpoint after the from-scratch initialization,
            keeping only tensors whose names and shapes match (see
            :meth:`init_weights`). None: from scratch.
        **kwargs: Other arguments of mmdet's ``ResNet`` (``stem_channels``,
            ``deep_stem``, ``frozen_stages``, ``out_indices``, ``with_cp``,
            ``zero_init_residual``, ...).
    """

    def __init__(self,
                 depth: int = 34,
                 stage_channels: Sequence[int] = (64, 128, 128, 128),
                 strides: Sequence[int] = (1, 2, 1, 1),
                 dilations: Sequence[int] = (1, 1, 2, 4),
                 with_max_pool: bool = False,
                 norm_cfg: dict = dict(type='BN', requires_grad=True),
                 norm_eval: bool = False,
                 init_cfg: Optional[Union[dict, List[dict]]] = None,
                 **kwargs) -> None:
        num_stages = kwargs.get('num_stages', 4)
        if not (len(stage_channels) == len(strides) == len(dilations) ==
                num_stages):
            raise ValueError(
                f'stage_channels {tuple(stage_channels)}, strides '
                f'{tuple(strides)} and dilations {tuple(dilations)} must '
                f'each have num_stages={num_stages} entries')
        if kwargs.get('avg_down', False):
            raise ValueError('avg_down=True centres the shortcut on 2j+0.5 '
                             'and breaks the stride alignment; use the '
                             'strided 1x1 shortcut (avg_down=False)')
        if 'pretrained' in kwargs:
            raise ValueError('use init_cfg=dict(type="Pretrained", '
                             'checkpoint=PATH) instead of pretrained')
        self.pretrained_cfg = self._find_pretrained_cfg(init_cfg)
        other_init_cfgs = self._other_init_cfgs(init_cfg)
        # read by make_res_layer while ResNet.__init__ builds the stages
        self.stage_channels = tuple(stage_channels)
        super().__init__(
            depth=depth,
            strides=strides,
            dilations=dilations,
            norm_cfg=norm_cfg,
            norm_eval=norm_eval,
            init_cfg=other_init_cfgs,
            **kwargs)
        if not with_max_pool:
            self.maxpool = nn.Identity()
        self.with_max_pool = with_max_pool
        self.out_channels = tuple(c * self.block.expansion
                                  for c in self.stage_channels)
        self.feat_dim = self.out_channels[-1]

    @staticmethod
    def _find_pretrained_cfg(init_cfg) -> Optional[dict]:
        cfgs = [init_cfg] if isinstance(init_cfg, dict) else init_cfg or []
        pretrained = [dict(c) for c in cfgs if c.get('type') == 'Pretrained']
        if len(pretrained) > 1:
            raise ValueError('init_cfg holds more than one Pretrained entry')
        if not pretrained:
            return None
        cfg = pretrained[0]
        unknown = set(cfg) - {'type', 'checkpoint', 'prefix', 'map_location'}
        if 'checkpoint' not in cfg or unknown:
            raise ValueError(
                'Pretrained init_cfg expects keys checkpoint (required) and '
                f'prefix; got {sorted(cfg)}')
        return cfg

    @staticmethod
    def _other_init_cfgs(init_cfg) -> Optional[List[dict]]:
        cfgs = [init_cfg] if isinstance(init_cfg, dict) else init_cfg or []
        others = [c for c in cfgs if c.get('type') != 'Pretrained']
        return others or None

    def make_res_layer(self, **kwargs) -> ResLayer:
        """Build stage ``len(self.res_layers)`` with its configured width.

        ``ResNet.__init__`` calls this once per stage, in order, with
        ``planes = base_channels * 2**i``; the width and the input width are
        replaced by ``stage_channels``.
        """
        stage = len(self.res_layers)
        if stage > 0:
            kwargs['inplanes'] = (
                self.stage_channels[stage - 1] * self.block.expansion)
        kwargs['planes'] = self.stage_channels[stage]
        return ResLayer(**kwargs)

    def train(self, mode: bool = True) -> 'DfMResNet':
        """``ResNet.train`` (frozen stages, ``norm_eval``), returning self
        like ``nn.Module.train`` (mmdet's returns None, so ``.eval()``
        could not be chained)."""
        super().train(mode)
        return self

    def init_weights(self) -> None:
        """Initialize from scratch, then overlay a local pretrained file.

        With a ``Pretrained`` entry in ``init_cfg``, the tensors of the
        checkpoint whose names and shapes match are copied; the others keep
        the from-scratch initialization. From a torchvision/mmdet ResNet-34
        checkpoint this loads the stem (``conv1``, ``bn1``), ``layer1`` and
        ``layer2`` (same shapes); ``layer3``/``layer4`` (128 wide here
        instead of 256/512, and without ``layer3.0.downsample``) and ``fc``
        are skipped; so are the norm layers when ``norm_cfg`` is not BN.
        The counts are logged, the names kept in
        ``self.pretrained_load_report`` (see
        :func:`load_shape_matched_state_dict`).
        """
        was_initialized = self._is_init
        super().init_weights()
        if was_initialized or self.pretrained_cfg is None:
            return
        checkpoint = self.pretrained_cfg['checkpoint']
        state_dict = read_local_state_dict(checkpoint,
                                           self.pretrained_cfg.get('prefix'))
        report = load_shape_matched_state_dict(self, state_dict)
        self.pretrained_load_report = report
        print_log(
            f'DfMResNet: from {checkpoint}, loaded '
            f'{_summary(report["loaded"])}; kept the initialization of '
            f'mismatched {_summary(report["mismatched"])} and '
            f'missing {_summary(report["missing"])}; ignored unexpected '
            f'{_summary(report["unexpected"])} (full lists: '
            'self.pretrained_load_report)',
            logger='current')
        if hasattr(self, '_params_init_info'):
            update_init_info(
                self,
                init_info=f'shape-matched tensors loaded from {checkpoint}')
