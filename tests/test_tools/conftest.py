"""Shared runs of the training/testing tools on a tiny synthetic KITTI tree.

One session builds a 2 + 2 sample tree at 1/5 of KITTI's resolution with
``tools/make_synthetic_kitti.py`` and ``tools/create_data.py``, trains the
quick config once through ``tools/train.py`` (2 iterations, validation,
checkpoint), then starts every run that only needs that checkpoint at the
same time (each tool is a separate process, as a user runs it) and waits for
all of them; the tests read their outputs.
"""
import importlib.util
import json
import os
import shutil
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
TOOLS = REPO_ROOT / 'tools'
QUICK_CONFIG = REPO_ROOT / 'configs' / 'dfm' / \
    'dfm_tiny_1xb1-2iter_synthetic-quick.py'
PYTHON = sys.executable
RUN_TIMEOUT_S = 900
#: what a process prints when another one took its port first (Python's
#: and torch's TCPStore's errno 98 message)
PORT_IN_USE = 'Address already in use'
#: metric names written by KittiMetric and DfMDepthMetric
METRIC_PREFIXES = ('Kitti metric/', 'depth/')


def _tool_main(name: str):
    """``main`` of a script in ``tools/`` (loaded from its file)."""
    spec = importlib.util.spec_from_file_location(f'dfm_tools_{name}',
                                                  TOOLS / f'{name}.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


@pytest.fixture(scope='session')
def tool_main() -> Callable:
    """``tool_main(NAME)``: the ``main`` of ``tools/NAME.py``."""
    return _tool_main


@pytest.fixture(scope='session')
def demo_main() -> Callable:
    """``main`` of ``tools/demo.py``."""
    return _tool_main('demo')


def data_options(root: Path) -> List[str]:
    """``--cfg-options`` pointing a synthetic config at the tree ``root``."""
    root = f'{root}/'
    ann = f'{root}kitti_infos_val.pkl'
    return [
        f'train_dataloader.dataset.data_root={root}',
        f'val_dataloader.dataset.data_root={root}',
        f'test_dataloader.dataset.data_root={root}',
        f'val_evaluator.0.ann_file={ann}', f'test_evaluator.0.ann_file={ann}'
    ]


def _metrics(record: dict) -> Dict[str, float]:
    return {k: v for k, v in record.items() if k.startswith(METRIC_PREFIXES)}


@dataclass
class ToolRun:
    """A finished tool process."""
    cmd: List[str]
    returncode: int
    output: str
    work_dir: Path

    def check(self) -> None:
        assert self.returncode == 0, (
            f'{" ".join(self.cmd)} exited with {self.returncode}:\n'
            f'{self.output[-6000:]}')

    def _scalars(self) -> List[dict]:
        """Records of the latest run's ``vis_data/scalars.json`` (one JSON
        record per log step)."""
        files = sorted(self.work_dir.glob('*/vis_data/scalars.json'))
        assert files, f'no scalars.json under {self.work_dir}'
        return [
            json.loads(line) for line in files[-1].read_text().splitlines()
            if line.strip()
        ]

    def val_metrics(self) -> Dict[str, float]:
        """Metrics of the last validation of a training run."""
        evaluated = [_metrics(r) for r in self._scalars() if _metrics(r)]
        assert evaluated, f'no validation metrics under {self.work_dir}'
        return evaluated[-1]

    def train_records(self) -> List[dict]:
        """Training log records (those with a learning rate)."""
        return [r for r in self._scalars() if 'lr' in r]

    def test_metrics(self) -> Dict[str, float]:
        """Metrics of a test run (``<timestamp>/<timestamp>.json``)."""
        files = sorted(
            p for p in self.work_dir.glob('*/*.json')
            if p.stem == p.parent.name)
        assert files, f'no test metrics json under {self.work_dir}'
        metrics = _metrics(json.loads(files[-1].read_text()))
        assert metrics, f'no metrics in {files[-1]}'
        return metrics


def _start(cmd: List[str],
           work_dir: Path,
           log: Path,
           cwd: Path,
           env: Optional[Dict[str, str]] = None):
    handle = open(log, 'w')
    proc = subprocess.Popen(
        cmd,
        cwd=cwd,
        stdout=handle,
        stderr=subprocess.STDOUT,
        env=dict(os.environ, **(env or {})))
    return proc, handle, cmd, work_dir, log


def _finish(started) -> ToolRun:
    proc, handle, cmd, work_dir, log = started
    try:
        proc.wait(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    handle.close()
    return ToolRun(cmd, proc.returncode, log.read_text(), work_dir)


def _free_port() -> int:
    """A port the kernel reports free (bound to port 0, then released)."""
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


def retry_on_port_clash(run: ToolRun,
                        start: Callable[[int], tuple],
                        attempts: int = 2) -> ToolRun:
    """``run``, or a new run ``start(port)`` on a newly chosen free port
    (at most ``attempts`` times) while the last one failed with
    ``PORT_IN_USE``: a port chosen free can be taken by another process
    before the started one binds it."""
    for _ in range(attempts):
        if run.returncode == 0 or PORT_IN_USE not in run.output:
            break
        run = _finish(start(_free_port()))
    return run


@pytest.fixture(scope='session')
def port_clash_retry() -> Tuple[Callable, Callable, Callable]:
    """``(retry_on_port_clash, start, finish)``: the retry, the process start
    (``start(cmd, work_dir, log, cwd, env)``) and the wait for it
    (``finish(started) -> ToolRun``) of the runs below."""
    return retry_on_port_clash, _start, _finish


@pytest.fixture(scope='session')
def synthetic_tree(tmp_path_factory) -> Path:
    """2 train + 2 val synthetic samples at 248x75, converted to infos."""
    root = tmp_path_factory.mktemp('tools') / 'synthetic_kitti'
    assert _tool_main('make_synthetic_kitti')([
        '--out-dir',
        str(root), '--num-train', '2', '--num-val', '2', '--seed', '0',
        '--image-scale', '0.2', '--max-object-depth', '20', '--workers', '1'
    ]) == 0
    assert _tool_main('create_data')(
        ['kitti', '--root-path',
         str(root), '--no-progress']) == 0
    return root


@pytest.fixture(scope='session')
def val_split_pixels(synthetic_tree) -> Dict[str, int]:
    """``{'all': n, 'fg': n}``: the LiDAR pixels of the val split within
    the depth metric's range (and inside GT boxes), counted on the quick
    config's own validation dataset."""
    from mmdet3d.registry import DATASETS
    from mmengine.config import Config
    from mmengine.registry import init_default_scope
    cfg = Config.fromfile(str(QUICK_CONFIG))
    cfg.merge_from_dict(
        dict(item.split('=', 1) for item in data_options(synthetic_tree)))
    depth_range = [
        e for e in cfg.val_evaluator if e['type'] == 'DfMDepthMetric'
    ][0]['depth_range']
    init_default_scope('mmdet3d')
    dataset = DATASETS.build(cfg.val_dataloader.dataset)
    counts = dict(all=0, fg=0)
    for i in range(len(dataset)):
        sample = dataset[i]['data_samples']
        depth = sample.gt_depth_map.numpy()
        valid = (depth > 0) & (depth >= depth_range[0]) & (
            depth <= depth_range[1])
        counts['all'] += int(valid.sum())
        counts['fg'] += int((valid & sample.gt_fg_mask.numpy()).sum())
    return counts


@pytest.fixture(scope='session')
def trained_run(synthetic_tree, tmp_path_factory) -> ToolRun:
    """The quick config trained through ``tools/train.py``."""
    work_dir = tmp_path_factory.mktemp('train')
    started = _start([
        PYTHON,
        str(TOOLS / 'train.py'),
        str(QUICK_CONFIG), '--work-dir',
        str(work_dir), '--cfg-options'
    ] + data_options(synthetic_tree), work_dir, work_dir / 'stdout.log',
                     REPO_ROOT)
    run = _finish(started)
    run.check()
    return run


def _shipped_test_script() -> Path:
    import mmdet3d
    return Path(mmdet3d.__file__).parent / '.mim' / 'tools' / 'test.py'


@pytest.fixture(scope='session')
def mim_unusable() -> Optional[str]:
    """None if openmim's ``mim`` can run here, else why not."""
    mim = Path(PYTHON).parent / 'mim'
    if not mim.is_file():
        return f'openmim is not installed ({mim} not found)'
    if importlib.util.find_spec('pkg_resources') is None:
        return ('openmim imports pkg_resources, which the installed '
                'setuptools no longer ships')
    return None


@pytest.fixture(scope='session')
def tool_runs(trained_run, synthetic_tree, tmp_path_factory,
              mim_unusable) -> Dict[str, ToolRun]:
    """Every run that needs the trained checkpoint, started together.

    - ``test``: ``tools/test.py`` on the checkpoint,
    - ``mmdet3d_test``: mmdet3d's shipped ``.mim/tools/test.py``, from
      another working directory,
    - ``mim_test``: ``mim test mmdet3d`` (when mim is usable),
    - ``dist_resume``: ``tools/dist_train.sh`` with 2 CPU processes
      resuming the checkpoint for iterations 3 and 4 (a second DDP
      iteration fails if a parameter got no gradient), with validation,
    - ``resume``: ``tools/train.py --resume`` (auto: the work directory's
      last checkpoint) in a copy of the training work directory, for a
      third iteration without validation.
    """
    checkpoint = trained_run.work_dir / 'iter_2.pth'
    options = data_options(synthetic_tree)
    elsewhere = tmp_path_factory.mktemp('elsewhere')
    dirs = {
        name: tmp_path_factory.mktemp(name)
        for name in ('test', 'mmdet3d_test', 'mim_test', 'dist_resume')
    }
    resume_dir = tmp_path_factory.mktemp('resume') / 'work_dir'
    shutil.copytree(
        trained_run.work_dir,
        resume_dir,
        ignore=shutil.ignore_patterns('stdout.log'))
    dirs['resume'] = resume_dir
    commands = {
        'test': ([
            PYTHON,
            str(TOOLS / 'test.py'),
            str(QUICK_CONFIG),
            str(checkpoint), '--work-dir',
            str(dirs['test']), '--cfg-options'
        ] + options, REPO_ROOT, None),
        'mmdet3d_test': ([
            PYTHON,
            str(_shipped_test_script()),
            str(QUICK_CONFIG),
            str(checkpoint), '--work-dir',
            str(dirs['mmdet3d_test']), '--cfg-options'
        ] + options, elsewhere, None),
        'dist_resume': ([
            'bash',
            str(TOOLS / 'dist_train.sh'),
            str(QUICK_CONFIG), '2', '--work-dir',
            str(dirs['dist_resume']), '--resume',
            str(checkpoint), '--cfg-options'
        ] + options + ['train_cfg.max_iters=4'], elsewhere,
                        dict(PYTHON=PYTHON)),
        'resume': ([
            PYTHON,
            str(TOOLS / 'train.py'),
            str(QUICK_CONFIG), '--work-dir',
            str(resume_dir), '--resume', '--cfg-options'
        ] + options + ['train_cfg.max_iters=3', 'train_cfg.val_begin=4'],
                   REPO_ROOT, None),
    }
    if mim_unusable is None:
        commands['mim_test'] = ([
            str(Path(PYTHON).parent / 'mim'), 'test', 'mmdet3d',
            str(QUICK_CONFIG), '--checkpoint',
            str(checkpoint), '--work-dir',
            str(dirs['mim_test']), '--cfg-options'
        ] + options, elsewhere, None)

    def start(name: str, port: Optional[int] = None):
        cmd, cwd, env = commands[name]
        if port is not None:  # the master port of a distributed run
            shutil.rmtree(dirs[name])
            dirs[name].mkdir()
            env = dict(env, PORT=str(port))
        return _start(cmd, dirs[name], dirs[name].parent / f'{name}.log', cwd,
                      env)

    started = {
        name: start(name,
                    _free_port() if name == 'dist_resume' else None)
        for name in commands
    }
    runs = {name: _finish(s) for name, s in started.items()}
    runs['dist_resume'] = retry_on_port_clash(
        runs['dist_resume'], lambda port: start('dist_resume', port))
    return runs
