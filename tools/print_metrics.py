"""Print the headline figures of a ``tools/test.py`` run: moderate AP40 per
class (3D and BEV at the strict and loose IoU), the depth errors and the
mean fusion weights, from the metrics JSON mmengine writes
(``WORK_DIR/<timestamp>/<timestamp>.json``).

Usage::

    python tools/print_metrics.py METRICS_JSON_OR_TEST_WORK_DIR [--json]

A work dir stands for its newest ``2*/2*.json``. ``--json`` prints the
selected figures as one JSON object instead of the markdown tables.
"""
import argparse
import glob
import json
import os.path as osp
import sys
from typing import Dict

KITTI = 'Kitti metric/pred_instances_3d/KITTI/'
CLASSES = ('Car', 'Pedestrian', 'Cyclist')
#: KittiMetric's IoU thresholds (strict / loose) per class
IOUS = dict(Car=(0.7, 0.5), Pedestrian=(0.5, 0.25), Cyclist=(0.5, 0.25))


def metrics_file(path: str) -> str:
    """``path`` itself, or the newest metrics JSON of a test work dir."""
    if osp.isfile(path):
        return path
    found = sorted(glob.glob(osp.join(path, '2*', '2*.json')))
    if not found:
        raise FileNotFoundError(
            f'{path}: neither a metrics JSON nor a tools/test.py work dir '
            'with a <timestamp>/<timestamp>.json')
    return found[-1]


def headline(metrics: Dict[str, float]) -> Dict[str, float]:
    """The selected figures, named ``<Class> <3D|BEV> M @<IoU>``, ``fg /
    all median depth err (m)`` and ``stereo weight <part>``."""
    out = {}
    for cls in CLASSES:
        for kind in ('3D', 'BEV'):
            for iou, tag in zip(IOUS[cls], ('strict', 'loose')):
                key = f'{KITTI}{cls}_{kind}_AP40_moderate_{tag}'
                if key in metrics:
                    out[f'{cls} {kind} M @{iou:g}'] = metrics[key]
    for part in ('fg', 'all'):
        key = f'depth/{part}_median_err'
        if key in metrics:
            out[f'{part} median depth err (m)'] = metrics[key]
    for part in ('static_cam', 'moving_cam', 'static_obj', 'moving_obj'):
        key = f'fusion_weight/{part}_mean'
        if key in metrics:
            out[f'stereo weight {part}'] = metrics[key]
    if not out:
        raise ValueError('no KittiMetric, DfMDepthMetric or '
                         'DfMFusionWeightMetric figure in the metrics')
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('path', help='metrics JSON or test work dir')
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args(argv)
    path = metrics_file(args.path)
    with open(path) as f:
        figures = headline(json.load(f))
    if args.json:
        sys.stdout.write(json.dumps(figures) + '\n')
        return
    lines = [f'metrics of {path}', '', '| figure | value |', '|---|---|']
    lines += [f'| {name} | {value:.3f} |' for name, value in figures.items()]
    sys.stdout.write('\n'.join(lines) + '\n')


if __name__ == '__main__':
    main()
