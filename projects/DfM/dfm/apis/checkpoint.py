"""The model of ``DfMInferencer``: built from the config, loaded from a
checkpoint that must fit it exactly, with its class names."""
import logging
import os.path as osp
from typing import Optional

import mmengine
import torch
from mmdet3d.registry import MODELS
from mmengine.logging import print_log
from mmengine.runner.checkpoint import _load_checkpoint

#: state-dict prefixes of training-only parts (``DfMDetector(imitation=...)``)
#: that a checkpoint may hold for a model built without them
TRAINING_ONLY_PREFIXES = ('teacher.', 'imitation.')


def load_fitting_checkpoint(model: torch.nn.Module, path: str) -> dict:
    """Load a checkpoint whose state dict must fit ``model`` exactly (the
    frozen teacher and imitation adapters of a student checkpoint, see
    :data:`TRAINING_ONLY_PREFIXES`, are left out for a model without them).

    Args:
        model: the model built from the config.
        path: checkpoint file (mmengine's, or a bare state dict).

    Returns:
        The loaded checkpoint dict.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: it cannot be read, or its parameters do not fit the
            model (missing or unexpected keys, or shape mismatches; a few
            are named).
    """
    if not osp.isfile(path):
        raise FileNotFoundError(f'checkpoint not found: {path}')
    try:
        checkpoint = _load_checkpoint(path, map_location='cpu')
    except Exception as err:  # torch/pickle raise many types
        raise ValueError(f'checkpoint {path} could not be read: '
                         f'{type(err).__name__}: {err}') from None
    if not isinstance(checkpoint, dict):
        raise ValueError(f'checkpoint {path}: expected a dict, got '
                         f'{type(checkpoint).__name__}')
    state = checkpoint.get('state_dict', checkpoint)
    state = {
        k[len('module.'):] if k.startswith('module.') else k: v
        for k, v in state.items()
    }
    own = model.state_dict()
    # a student trained with the LiDAR imitation carries its frozen teacher
    # and adapters: not needed by a model built without them
    own_parts = {k.split('.', 1)[0] for k in own}
    state = {
        k: v
        for k, v in state.items() if not k.startswith(TRAINING_ONLY_PREFIXES)
        or k.split('.', 1)[0] in own_parts
    }
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    mismatched = [
        f'{k} (checkpoint {tuple(state[k].shape)}, model '
        f'{tuple(own[k].shape)})' for k in own
        if k in state and tuple(state[k].shape) != tuple(own[k].shape)
    ]
    problems = []
    for what, keys in (('missing from the checkpoint',
                        missing), ('unexpected in the checkpoint', unexpected),
                       ('with mismatched shapes', mismatched)):
        if keys:
            problems.append(f'{len(keys)} key(s) {what}, e.g. '
                            f'{", ".join(keys[:3])}')
    if problems:
        raise ValueError(f'checkpoint {path} does not fit the model of the '
                         f'config: {"; ".join(problems)}')
    model.load_state_dict(state, strict=True)
    return checkpoint


def build_inference_model(cfg: mmengine.Config,
                          weights: Optional[str],
                          device: str = 'cpu') -> torch.nn.Module:
    """The config's model in eval mode on ``device``, with ``dataset_meta``
    (the class names) and ``cfg`` set.

    Args:
        cfg (Config): The config (its ``model``; class names from
            ``class_names`` or the test dataset's metainfo unless the
            checkpoint has them).
        weights (str, optional): Checkpoint (:func:`load_fitting_checkpoint`);
            None: randomly initialized weights (with a warning).
        device (str): Where the model runs.

    Returns:
        torch.nn.Module: The model.

    Raises:
        ValueError: the checkpoint does not fit, or the class names are
            missing or do not match the head's class count.
    """
    model = MODELS.build(cfg.model)
    meta = {}
    if weights is None:
        print_log(
            'DfMInferencer: no checkpoint given, the model runs with '
            'randomly initialized weights',
            logger='current',
            level=logging.WARNING)
        model.init_weights()
    else:
        meta = load_fitting_checkpoint(model, weights).get('meta', {})
    classes = (meta.get('dataset_meta') or {}).get('classes')
    if classes is None:
        classes = cfg.get('class_names')
    if classes is None:
        dataloader = cfg.get('test_dataloader') or {}
        classes = ((dataloader.get('dataset') or {}).get('metainfo')
                   or {}).get('classes')
    num_classes = model.bbox_head.num_classes
    if classes is None or len(classes) != num_classes:
        raise ValueError(
            f'DfMInferencer: the model predicts {num_classes} classes; '
            'their names must come from the checkpoint meta '
            '(dataset_meta.classes) or the config (class_names), got '
            f'{classes}')
    model.dataset_meta = dict(classes=list(classes))
    model.cfg = cfg
    model.to(device)
    model.eval()
    return model
