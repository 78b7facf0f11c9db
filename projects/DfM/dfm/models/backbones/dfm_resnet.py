"""The modified ResNet of DfM (appendix "Network Architecture").

A ResNet-34 without max-pool whose stages keep the features at stride 4:
strides ``(1, 2, 1, 1)``, dilations ``(1, 1, 2, 4)`` and stage widths
``(64, 128, 128, 128)`` instead of ResNet's ``base * 2**i``. Built on mmdet's
:class:`~mmdet.models.backbones.ResNet` (same blocks, ``ResLayer``, stem,
freezing and initialization), so torchvision/mmdet ResNet checkpoints use the
same parameter names.

``block_with_final_relu=False`` (the paper's setting, that of LIGA-Stereo's
backbone) drops the ReLU after the residual addition of every block of every
stage: each stage outputs the unclamped residual sum. The ReLUs of the stem
and inside the residual branches stay; nothing else changes (stem, bias-free
convolutions, strided 1x1 shortcut, dilation of every block of a stage).

Stride alignment (``docs/conventions.md``, "Feature maps of stride s"): every
strided layer is a stride-2 convolution with an odd kernel and "same" padding
(7x7/3, 3x3/1, 1x1/0), so an input of ``n`` pixels gives ``ceil(n / 2)``
outputs and output pixel ``j`` is centred on input pixel ``2 j``. Stage ``i``
output pixel ``j`` is therefore centred on image coordinate ``s_i * j`` with
``s_i = (2, 4, 4, 4)`` for the default strides, for any input size. The
average-pooling shortcut (``avg_down=True``) would centre the shortcut on
``2 j + 0.5`` and is rejected.
"""
from typing import Dict, List, Optional, Sequence, Union

from mmdet3d.registry import MODELS
from mmdet.models.backbones import ResNet
from mmdet.models.layers import ResLayer
from mmengine.logging import print_log
from mmengine.model.weight_init import update_init_info
from torch import nn

from .pretrained import load_shape_matched_state_dict, read_state_dict
from .residual_blocks import WITHOUT_FINAL_RELU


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
        block_with_final_relu (bool): Apply ResNet's ReLU to the output of
            each residual block (``relu(branch + shortcut)``). False: every
            block outputs ``branch + shortcut`` (the paper's backbone).
            Parameter names and shapes are the same either way. Defaults to
            True.
        norm_cfg (dict): Normalization layers, e.g. ``dict(type='BN')`` or
            ``dict(type='GN', num_groups=32)`` (CPU-distributed training).
            Defaults to BN.
        norm_eval (bool): Freeze BN statistics in training mode. Defaults to
            False (the paper trains the whole network).
        init_cfg (dict | list[dict], optional): mmengine init config. A
            ``dict(type='Pretrained', checkpoint=CKPT, prefix=None)`` entry
            loads a checkpoint (a local path, ``'torchvision://resnet34'``
            or an http(s) URL; see
            :func:`~dfm.models.backbones.pretrained.read_state_dict`) after the
            from-scratch initialization, keeping only tensors whose names and
            shapes match (see :meth:`init_weights`). None: from scratch.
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
                 block_with_final_relu: bool = True,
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
        self.block_with_final_relu = block_with_final_relu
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
        replaced by ``stage_channels``, and the block by its variant without
        the final ReLU when ``block_with_final_relu`` is False.
        """
        stage = len(self.res_layers)
        if stage > 0:
            kwargs['inplanes'] = (
                self.stage_channels[stage - 1] * self.block.expansion)
        kwargs['planes'] = self.stage_channels[stage]
        if not self.block_with_final_relu:
            kwargs['block'] = WITHOUT_FINAL_RELU[kwargs['block']]
        return ResLayer(**kwargs)

    def train(self, mode: bool = True) -> 'DfMResNet':
        """``ResNet.train`` (frozen stages, ``norm_eval``), returning self
        like ``nn.Module.train`` (mmdet's returns None, so ``.eval()``
        could not be chained)."""
        super().train(mode)
        return self

    def init_weights(self) -> None:
        """Initialize from scratch, then overlay a pretrained checkpoint.

        With a ``Pretrained`` entry in ``init_cfg``, the tensors of the
        checkpoint whose names and shapes match are copied; the others keep
        the from-scratch initialization (mmdet's: Kaiming convolutions, unit
        norms, zero last norm of each block with ``zero_init_residual``).
        From a torchvision/mmdet ResNet-34 checkpoint with the paper's
        ``stage_channels`` this loads the stem (``conv1``, ``bn1``),
        ``layer1`` and ``layer2`` whole (same shapes); every tensor of
        ``layer3``/``layer4`` (128 wide here instead of 256/512, so every
        convolution and norm differs in shape) keeps its initialization;
        ``fc`` and ``layer3.0``/``layer4.0.downsample`` (absent here) are
        ignored; with a ``norm_cfg`` other than BN the norm layers are
        skipped too. The counts are logged, the names kept in
        ``self.pretrained_load_report`` (see
        :func:`~dfm.models.backbones.pretrained.load_shape_matched_state_dict`).
        """
        was_initialized = self._is_init
        super().init_weights()
        if was_initialized or self.pretrained_cfg is None:
            return
        checkpoint = self.pretrained_cfg['checkpoint']
        state_dict = read_state_dict(checkpoint,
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
