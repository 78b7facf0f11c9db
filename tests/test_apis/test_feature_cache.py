"""Sequence inference with the feature cache (``DfMInferencer(...,
feature_cache=True)``): the cached path gives the uncached path's outputs
while each frame goes through the 2D backbone once.

Identity is checked in float64: the detector runs in float64 up to the BEV
features (``model.double()``, the backbone input cast by a pre-hook), the
anchor head in float32 on the float64 BEV features cast down (mmcv's rotated
NMS refuses float64). Equal float64 BEV features give equal float32 head
inputs, so the boxes, scores and labels must be bitwise equal as well as the
float64 depth map and fusion weight; in float32 the backbone on 1 frame
instead of 2 may round differently (oneDNN kernels per batch size) and NMS
could then keep other boxes.
"""
from pathlib import Path
from typing import Dict, List

import cv2
import numpy as np
import pytest
import torch

from dfm.apis import DfMInferencer, FrameFeatureCache


def _pose(z: float) -> np.ndarray:
    """``cur2prev`` of a camera ``z`` m ahead of the preceding one."""
    pose = np.eye(4)
    pose[2, 3] = z
    return pose


@pytest.fixture(scope='module')
def sequences(tmp_path_factory, make_frame) -> Dict[str, List[Path]]:
    """Two 5-frame sequences ``a`` and ``b`` of PNG files (a texture moving
    2 px per frame; other textures in ``a`` and ``b``)."""
    root = tmp_path_factory.mktemp('sequences')
    files = {}
    for name, seed in (('a', 0), ('b', 1)):
        files[name] = []
        for i in range(5):
            path = root / f'{name}_{i:06d}.png'
            cv2.imwrite(str(path), make_frame(seed, 2 * (4 - i)))
            files[name].append(path)
    return files


def _sequence_inputs(frames: List[Path], offsets: List[int], p2) -> list:
    """tools/demo.py's inputs of a folder: frame i with frames i - k
    (clamped to the first), the first frame in the static-camera
    fallback."""
    inputs = [dict(img=str(frames[0]), cam2img=p2)]
    for i in range(1, len(frames)):
        prev = [max(i - k, 0) for k in offsets]
        inputs.append(
            dict(
                img=str(frames[i]),
                prev_imgs=[str(frames[j]) for j in prev],
                frame_offsets=[i - j for j in prev],
                cam2img=p2,
                cur2prev=np.stack([_pose(i - j) for j in prev])))
    return inputs


def _inferencer(tiny_cfg, checkpoint, feature_cache: bool) -> tuple:
    """A tiny-config inferencer in float64 up to the BEV features (module
    docstring) and the list of its backbone's batch sizes (one per
    call)."""
    inferencer = DfMInferencer(
        tiny_cfg, str(checkpoint), device='cpu', feature_cache=feature_cache)
    model = inferencer.model.double()
    model.bbox_head.float()
    model.backbone.register_forward_pre_hook(lambda m, a: (a[0].double(), ))
    model.bbox_head.register_forward_pre_hook(
        lambda m, a: (tuple(x.float() for x in a[0]), ))
    batch_sizes = []
    model.backbone.register_forward_pre_hook(
        lambda m, a: batch_sizes.append(a[0].shape[0]))
    return inferencer, batch_sizes


def _run(tiny_cfg, checkpoint, inputs, feature_cache, batch_size=1):
    inferencer, batch_sizes = _inferencer(tiny_cfg, checkpoint, feature_cache)
    preds = []
    for start in range(0, len(inputs), batch_size):
        preds += inferencer(
            inputs[start:start + batch_size],
            batch_size=batch_size,
            return_datasamples=True)['predictions']
    return inferencer, preds, batch_sizes


def _assert_same_outputs(cached: list, uncached: list) -> None:
    assert len(cached) == len(uncached)
    for got, expected in zip(cached, uncached):
        assert 'frame_feats' not in got
        assert got.pred_depth_map.dtype == torch.float64
        for name in ('pred_depth_map', 'pred_fusion_weight'):
            assert torch.equal(getattr(got, name), getattr(expected, name))
        ours, theirs = got.pred_instances_3d, expected.pred_instances_3d
        assert len(theirs.scores_3d) > 0
        assert torch.equal(ours.bboxes_3d.tensor, theirs.bboxes_3d.tensor)
        assert torch.equal(ours.scores_3d, theirs.scores_3d)
        assert torch.equal(ours.labels_3d, theirs.labels_3d)


def test_cached_sequence_equals_uncached_and_runs_the_backbone_once(
        tiny_cfg, tiny_checkpoint, sequences, small_p2):
    """Frames 1-3 of a sequence, each with its predecessor: the cached run
    gives the uncached outputs bitwise in float64 and runs the backbone on
    each of the 4 images once (2 frames for the first input, 1 after), the
    uncached run on 2 frames per input.

    Catches: cached features of the wrong frame or a stale/garbled entry
    (outputs differ), a cache that never hits (backbone counts), the
    current frame's features taken from the wrong batch slot, and
    ``frame_feats`` leaking into the returned samples.
    """
    frames = sequences['a'][:4]
    inputs = _sequence_inputs(frames, [1], small_p2)[1:]
    inferencer, cached, cached_sizes = _run(tiny_cfg, tiny_checkpoint, inputs,
                                            True)
    _, uncached, uncached_sizes = _run(tiny_cfg, tiny_checkpoint, inputs,
                                       False)
    assert cached_sizes == [2, 1, 1]
    assert uncached_sizes == [2, 2, 2]
    assert len(inferencer.feature_cache) == 1
    assert len(inferencer.forward_times) == 3
    _assert_same_outputs(cached, uncached)


def test_two_preceding_frames_in_prev_imgs_order_with_a_bounded_cache(
        tiny_cfg, tiny_checkpoint, sequences, small_p2):
    """tools/demo.py's folder inputs with offsets 1 and 2 (first frame
    static, frame 1 with frame 0 twice), ``feature_cache=2`` (the largest
    offset): the cached run equals the uncached one in float64, the
    backbone runs on 2 frames for the static first frame and on 1 for each
    later one, and the cache keeps 2 frames.

    Catches: the preceding features concatenated out of ``prev_imgs`` order
    (their poses differ, so the outputs would), a cache that grows with the
    sequence or drops a frame still needed (backbone counts).
    """
    inputs = _sequence_inputs(sequences['a'][:4], [1, 2], small_p2)
    inferencer, cached, cached_sizes = _run(tiny_cfg, tiny_checkpoint, inputs,
                                            2)
    _, uncached, uncached_sizes = _run(tiny_cfg, tiny_checkpoint, inputs,
                                       False)
    assert cached_sizes == [2, 1, 1, 1]
    assert uncached_sizes == [2, 3, 3, 3]
    assert inferencer.feature_cache.capacity == 2
    assert len(inferencer.feature_cache) == 2
    _assert_same_outputs(cached, uncached)


def test_batches_of_two_sequences(tiny_cfg, tiny_checkpoint, sequences,
                                  small_p2):
    """Two sequences interleaved in batches of 2 (``a_i``, ``b_i``): from
    the second batch on, both samples' preceding frames come from the cache
    (backbone on the 2 current frames), and the outputs equal the uncached
    batches' in float64.

    Catches: the cached features of one sample given to the other (batch
    order of the concatenation), a capacity that ignores the batch size
    (``a``'s frame dropped when ``b``'s is stored).
    """
    a = _sequence_inputs(sequences['a'][:3], [1], small_p2)
    b = _sequence_inputs(sequences['b'][:3], [1], small_p2)
    inputs = [item for pair in zip(a, b) for item in pair]
    _, cached, cached_sizes = _run(tiny_cfg, tiny_checkpoint, inputs, True, 2)
    _, uncached, uncached_sizes = _run(tiny_cfg, tiny_checkpoint, inputs,
                                       False, 2)
    assert cached_sizes == [4, 2, 2]
    assert uncached_sizes == [4, 4, 4]
    _assert_same_outputs(cached, uncached)


def test_arrays_unknown_and_rewritten_images_take_the_uncached_path(
        tiny_cfg, tiny_checkpoint, sequences, small_p2, tmp_path):
    """Arrays are never cached nor looked up, an image file not seen as
    ``img`` before misses, and so does a file rewritten under the cached
    name (its modification time and size are part of the key).

    Catches: arrays keyed by something that collides, and stale features
    of a file that changed on disk (a camera overwriting ``latest.png``).
    """
    inferencer = DfMInferencer(
        tiny_cfg, str(tiny_checkpoint), device='cpu', feature_cache=True)
    sizes = []
    inferencer.model.backbone.register_forward_pre_hook(
        lambda m, a: sizes.append(a[0].shape[0]))
    frames = sequences['b']
    array = cv2.imread(str(frames[0]))
    pose = _pose(1.0)
    inferencer(
        dict(img=array, prev_imgs=[array], cam2img=small_p2, cur2prev=pose))
    assert len(inferencer.feature_cache) == 0
    inferencer(
        dict(
            img=str(frames[2]),
            prev_imgs=[str(frames[1])],
            cam2img=small_p2,
            cur2prev=pose))
    rewritten = tmp_path / 'latest.png'
    cv2.imwrite(str(rewritten), cv2.imread(str(frames[3])))
    inferencer(
        dict(
            img=str(rewritten),
            prev_imgs=[str(frames[2])],
            cam2img=small_p2,
            cur2prev=pose))
    cv2.imwrite(str(rewritten), cv2.imread(str(frames[0]))[::-1])
    inferencer(
        dict(
            img=str(frames[4]),
            prev_imgs=[str(rewritten)],
            cam2img=small_p2,
            cur2prev=pose))
    assert sizes == [2, 2, 1, 2]


def test_cache_capacity_and_lookup_rules():
    """``FrameFeatureCache`` alone: the oldest frame is dropped beyond the
    capacity, a lookup needs every preceding frame at the batch's input
    size, and the features come out (B, N, ...) in ``prev_imgs`` order.

    Catches: eviction of the newest frame, partial hits, entries of another
    padded size reused (their features have other shapes or padding).
    """
    with pytest.raises(ValueError, match='capacity must be >= 1'):
        FrameFeatureCache(0)
    cache = FrameFeatureCache()
    cache.reserve([0], 1)
    assert cache.capacity == 1
    cache.reserve([1, 2], 2)
    assert cache.capacity == 4

    def feats(value):
        return dict(
            geo=torch.full((1, 1, 2, 3, 4), float(value)),
            last_stage=torch.full((1, 1, 5, 1, 2), float(value)))

    keys = [(f'/frames/{i}.png', 0, 1) for i in range(6)]
    for i, key in enumerate(keys):
        cache.store(key, feats(i), (64, 96))
    assert len(cache) == 4
    assert cache.lookup([[keys[1]]], (64, 96)) is None
    assert cache.lookup([[keys[5], keys[4]]], (64, 128)) is None
    assert cache.lookup([[keys[5]], [keys[0]]], (64, 96)) is None
    out = cache.lookup([[keys[5], keys[2]], [keys[3], keys[4]]], (64, 96))
    assert out['geo'].shape == (2, 2, 2, 3, 4)
    assert out['last_stage'].shape == (2, 2, 5, 1, 2)
    assert out['geo'][:, :, 0, 0, 0].tolist() == [[5, 2], [3, 4]]
    cache.store(None, feats(9), (64, 96))
    assert len(cache) == 4
    cache.clear()
    assert len(cache) == 0
