"""Checks of the files given to ``tools/train.py`` and ``tools/test.py``,
run before the runner is built: a wrong path or a broken checkpoint then
gives one line naming the file and what was expected, instead of a
traceback (after an 800-line config dump for ``--resume``)."""
import os.path as osp
import zipfile

import torch


def check_config_file(path: str) -> None:
    """Check that a config path is an existing file.

    Args:
        path (str): The config given on the command line.

    Raises:
        FileNotFoundError: ``path`` is not a file.
    """
    if not osp.isfile(path):
        raise FileNotFoundError(
            f'config file not found: {path} (expected a Python config such '
            'as configs/dfm/dfm_tiny_1xb2-24e_synthetic.py)')


def _reason(err: Exception) -> str:
    """One line of a ``torch.load`` error: for a refused ``weights_only``
    load, the unpickler's reason (not torch's generic preamble)."""
    text = str(err)
    marker = 'WeightsUnpickler error:'
    if marker in text:
        text = text.split(marker, 1)[1].split('Check the documentation')[0]
        return 'unpickler: ' + ' '.join(text.split())
    text = text.strip()
    return text.splitlines()[0] if text else type(err).__name__


def check_checkpoint_file(path: str,
                          what: str = 'checkpoint',
                          resume: bool = False) -> None:
    """Check that a local checkpoint file can be loaded.

    The file is loaded as mmengine will load it (``torch.load`` with
    ``weights_only=True``, the allow-list of
    :func:`dfm.utils.checkpoint.register_checkpoint_safe_globals`); zip
    checkpoints are memory-mapped, so their tensors are not read. Remote
    paths (``scheme://...``) are left to mmengine's file backends.

    Args:
        path (str): The checkpoint given on the command line.
        what (str): What it is, for the messages (e.g. ``'--resume
            checkpoint'``).
        resume (bool): Whether training resumes from it, which needs
            mmengine's ``meta`` and ``state_dict``.

    Raises:
        FileNotFoundError: a local ``path`` is not a file.
        ValueError: the file is not a readable checkpoint (e.g. truncated,
            or not written by ``torch.save``), or for ``resume`` it lacks
            ``meta`` / ``state_dict``.
    """
    if '://' in path:
        return
    if not osp.isfile(path):
        raise FileNotFoundError(f'{what} not found: {path}')
    with open(path, 'rb') as f:
        zip_header = f.read(4) == b'PK\x03\x04'
    is_zip = zipfile.is_zipfile(path)
    if zip_header and not is_zip:
        # torch reports this as "[Errno 22] Invalid argument" or
        # "PytorchStreamReader failed reading zip archive"
        raise ValueError(f'{what} {path} is truncated (a zip archive without '
                         'its central directory); expected a complete '
                         'checkpoint written by mmengine or torch.save')
    try:
        checkpoint = torch.load(
            path, map_location='cpu', weights_only=True, mmap=is_zip)
    except Exception as err:  # torch and pickle raise many types
        raise ValueError(
            f'{what} {path} could not be read ({_reason(err)}); expected '
            'a checkpoint written by mmengine or torch.save') from None
    if not isinstance(checkpoint, dict):
        raise ValueError(f'{what} {path}: expected a dict (a checkpoint or a '
                         f'state dict), got {type(checkpoint).__name__}')
    missing = [key for key in ('meta', 'state_dict') if key not in checkpoint]
    if resume and missing:
        raise ValueError(f'{what} {path}: no {" and ".join(missing)}; '
                         'expected a checkpoint saved by training (resume '
                         'restores its iteration and optimizer)')
