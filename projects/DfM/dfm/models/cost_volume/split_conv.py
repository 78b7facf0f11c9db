"""First 3D convolution over a plane-sweep volume whose current half is
constant along depth (see :class:`SplitConv3d`)."""
from typing import Optional, Tuple, Union

import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from torch import Tensor, nn


@MODELS.register_module()
class SplitConv3d(nn.Module):
    """3D convolution over ``concat(cur broadcast along D, warped)`` without
    building the concatenation.

    By linearity, ``conv3d(concat(cur_b, warped), W) = conv3d(cur_b, W_cur) +
    conv3d(warped, W_warp)``. ``cur_b`` is constant along D, so at output
    depth ``d`` its term is the 2D convolution of ``cur`` with ``W_cur``
    summed over the depth taps that fall inside ``[0, D)``. With zero depth
    padding those are all taps in the interior and fewer at the first/last
    ``padding`` depths: one 2D convolution per distinct tap set (at most
    ``2 * kd - 1``), broadcast-added to the warped term. The result equals
    ``nn.Conv3d`` over the concatenation (same parameters, stored as
    ``self.conv``, so checkpoints are interchangeable) up to float rounding.

    Stride and dilation are 1; zero padding.

    Args:
        cur_channels: channels of the current (constant-along-D) part.
        warp_channels: channels of the warped part (0: monocular volume).
        out_channels: output channels.
        kernel_size: int or ``(kd, kh, kw)``.
        padding: int or ``(pd, ph, pw)``, each ``0 <= p < k``.
        bias: whether to add a bias.
    """

    def __init__(self,
                 cur_channels: int,
                 warp_channels: int,
                 out_channels: int,
                 kernel_size: Union[int, Tuple[int, int, int]] = 3,
                 padding: Union[int, Tuple[int, int, int]] = 1,
                 bias: bool = True) -> None:
        super().__init__()
        if cur_channels < 1 or warp_channels < 0 or out_channels < 1:
            raise ValueError(
                'SplitConv3d: need cur_channels >= 1, warp_channels >= 0, '
                f'out_channels >= 1, got {cur_channels}, {warp_channels}, '
                f'{out_channels}')
        kernel = nn.modules.utils._triple(kernel_size)
        pad = nn.modules.utils._triple(padding)
        if any(not 0 <= p < k for p, k in zip(pad, kernel)):
            raise ValueError(f'SplitConv3d: padding {pad} must satisfy '
                             f'0 <= p < k for kernel {kernel}')
        self.cur_channels = cur_channels
        self.warp_channels = warp_channels
        self.conv = nn.Conv3d(
            cur_channels + warp_channels,
            out_channels,
            kernel,
            padding=pad,
            bias=bias)

    def forward(self,
                cur: Tensor,
                warped: Optional[Tensor] = None,
                num_depths: Optional[int] = None) -> Tensor:
        """
        Args:
            cur: ``(B, Cc, h, w)`` current features.
            warped: ``(B, Cw, D, h, w)``; None iff ``warp_channels == 0``.
            num_depths: D when ``warped`` is None.

        Returns:
            ``(B, out_channels, D', h', w')``, as ``self.conv`` on the
            concatenation.
        """
        if cur.dim() != 4 or cur.shape[1] != self.cur_channels:
            raise ValueError(f'cur: expected (B, {self.cur_channels}, h, w), '
                             f'got {tuple(cur.shape)}')
        if self.warp_channels == 0:
            if warped is not None or num_depths is None or num_depths < 1:
                raise ValueError('SplitConv3d with warp_channels=0: pass '
                                 'warped=None and num_depths >= 1')
        else:
            expected = (cur.shape[0], self.warp_channels)
            if (warped is None or warped.dim() != 5
                    or tuple(warped.shape[:2]) != expected
                    or warped.shape[-2:] != cur.shape[-2:]):
                raise ValueError(
                    f'warped: expected ({expected[0]}, {expected[1]}, D, '
                    f'{cur.shape[2]}, {cur.shape[3]}), got '
                    f'{None if warped is None else tuple(warped.shape)}')
            num_depths = warped.shape[2]
        weight, bias = self.conv.weight, self.conv.bias
        kd, pd = self.conv.kernel_size[0], self.conv.padding[0]
        out_depths = num_depths + 2 * pd - kd + 1
        if out_depths < 1:
            raise ValueError(f'num_depths {num_depths} is too small for '
                             f'kernel depth {kd} with padding {pd}')
        # depth taps [lo, hi] inside the input for each output depth; equal
        # tap sets form contiguous runs of output depths
        dep = torch.arange(out_depths)
        taps = torch.stack([(pd - dep).clamp_min(0),
                            (pd - dep + num_depths - 1).clamp_max(kd - 1)], 1)
        runs, counts = torch.unique_consecutive(
            taps, dim=0, return_counts=True)
        tap_mask = ((torch.arange(kd) >= runs[:, :1]) &
                    (torch.arange(kd) <= runs[:, 1:])).to(weight)  # (R, kd)
        w_cur = torch.einsum('rk,oikhw->roihw', tap_mask,
                             weight[:, :self.cur_channels])
        num_runs, out_ch = w_cur.shape[:2]
        # the bias goes to the convolution that covers every output voxel
        terms = F.conv2d(
            cur,
            w_cur.reshape(num_runs * out_ch, *w_cur.shape[2:]),
            bias=None
            if warped is not None or bias is None else bias.repeat(num_runs),
            padding=self.conv.padding[1:])
        terms = terms.view(cur.shape[0], num_runs, out_ch, *terms.shape[-2:])
        if warped is None:
            out = terms.new_empty(cur.shape[0], out_ch, out_depths,
                                  *terms.shape[-2:])
        else:
            out = F.conv3d(
                warped,
                weight[:, self.cur_channels:],
                bias=bias,
                padding=self.conv.padding)
        start = 0
        for run, count in enumerate(counts.tolist()):
            piece = out[:, :, start:start + count]
            term = terms[:, run].unsqueeze(2)
            if warped is None:
                piece.copy_(term.expand_as(piece))
            else:
                piece.add_(term)
            start += count
        return out
