"""Convert the DfM authors' KITTI checkpoint for this project's model.

The authors' release (github.com/Tai-Wang/Depth-from-Motion) ships
``dfm_r34_1x8_kitti-3d-3class/epoch_53.pth``, an mmcv 1.x checkpoint of
their mmdet3d 0.x model. This tool renames and permutes its tensors
(:mod:`dfm.compat.official_checkpoint`), loads them strictly into the model
of the official-weights config and writes an mmengine checkpoint for
``tools/test.py``::

    python tools/convert_official_checkpoint.py epoch_53.pth \\
        checkpoints/dfm_r34_kitti-3class_official.pth
    python tools/test.py \\
        configs/dfm/dfm_r34_8xb1-60e_kitti-3class-official-weights.py \\
        checkpoints/dfm_r34_kitti-3class_official.pth

The auxiliary 2D head and the training-only LiDAR teacher / imitation
layers of the release are dropped (their counts are logged).
"""
import argparse
import os
import sys
from pathlib import Path
from typing import List, Optional

from dfm.compat.official_checkpoint import convert_official_checkpoint

DEFAULT_CONFIG = (
    Path(__file__).resolve().parents[1] / 'configs' / 'dfm' /
    'dfm_r34_8xb1-60e_kitti-3class-official-weights.py')


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Convert the DfM authors' KITTI checkpoint into an "
        'mmengine checkpoint of the official-weights config')
    parser.add_argument('src', help="the authors' checkpoint (epoch_53.pth)")
    parser.add_argument('dst', help='the checkpoint to write')
    parser.add_argument(
        '--config',
        default=str(DEFAULT_CONFIG),
        help='the config whose model hosts the weights (default: '
        '%(default)s)')
    parser.add_argument(
        '--allow-pickle',
        action='store_true',
        help='load SRC with torch.load(weights_only=False), which runs any '
        'code the file holds: only for a trusted file that weights_only '
        'loading refuses')
    return parser.parse_args(argv)


def main(argv: Optional[List[str]] = None) -> int:
    args = parse_args(argv)
    if os.path.abspath(args.src) == os.path.abspath(args.dst):
        print(
            'convert_official_checkpoint.py: error: dst must differ from '
            'src',
            file=sys.stderr)
        return 2
    try:
        Path(args.dst).resolve().parent.mkdir(parents=True, exist_ok=True)
        convert_official_checkpoint(
            args.src, args.dst, args.config, allow_pickle=args.allow_pickle)
    except (ValueError, FileNotFoundError) as err:
        print(f'convert_official_checkpoint.py: error: {err}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
