"""The feature cache of sequence inference: each frame's 2D backbone + neck
features (``DfMDetector.predict(..., keep_frame_feats=True)``), kept under
its image file, are the next frames' preceding features
(``prev_frame_feats``), so every frame of a video goes through the backbone
once instead of once as the current and once as each preceding frame."""
import os
import os.path as osp
from collections import OrderedDict
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor

#: What identifies an image file: absolute path, modification time (ns) and
#: size, so a file rewritten under the same name is not mistaken for the
#: frame whose features were cached.
ImageKey = Tuple[str, int, int]


class FrameFeatureCache:
    """Backbone + neck features of the last frames, by image file.

    An entry is looked up by the file of a preceding image and must have
    been computed at the batch's padded input size (the features of a frame
    depend on the padding of its batch). A batch takes the cached path only
    when every preceding image of every sample is cached; otherwise (arrays,
    images not seen as ``img`` before, the static-camera fallback of a first
    frame) it runs the backbone on all its frames, and its current frames
    are cached either way.

    Args:
        capacity (int): Frames kept (oldest dropped first); see
            :meth:`reserve`. Defaults to 1.
    """

    def __init__(self, capacity: int = 1) -> None:
        if capacity < 1:
            raise ValueError(
                f'FrameFeatureCache: capacity must be >= 1, got {capacity}')
        self.capacity = int(capacity)
        self._entries: 'OrderedDict[ImageKey, dict]' = OrderedDict()

    def __len__(self) -> int:
        return len(self._entries)

    @staticmethod
    def key(image: Union[str, Path, object]) -> Optional[ImageKey]:
        """The key of an image file, or None for an array or a missing
        file (never cached)."""
        if not isinstance(image, (str, Path)):
            return None
        path = osp.abspath(str(image))
        try:
            stat = os.stat(path)
        except OSError:
            return None
        return path, stat.st_mtime_ns, stat.st_size

    def batch_keys(self, chunk: List[dict]) -> Dict[str, list]:
        """The keys of a batch of normalized inputs (take them before the
        images are read): ``img`` (B) and ``prev`` (B lists of N)."""
        return dict(
            img=[self.key(item['img']) for item in chunk],
            prev=[[self.key(p) for p in item['prev_imgs']] for item in chunk])

    def reserve(self, frame_offsets: Sequence[int], batch_size: int) -> None:
        """Grow the capacity to what a sample with these preceding-frame
        offsets needs in batches of ``batch_size``: ``max(frame_offsets) *
        batch_size`` frames (never shrinks)."""
        needed = max([1, *frame_offsets]) * max(1, batch_size)
        self.capacity = max(self.capacity, int(needed))

    def lookup(self, prev_keys: List[List[Optional[ImageKey]]],
               input_hw: Tuple[int, int]) -> Optional[Dict[str, Tensor]]:
        """The ``prev_frame_feats`` of a batch, if all are cached.

        Args:
            prev_keys (list[list[ImageKey | None]]): Per sample, the key of
                each preceding image (:meth:`key`), in ``prev_imgs`` order.
            input_hw (tuple[int, int]): The batch's padded input size.

        Returns:
            dict | None: the stored ``frame_feats`` keys (``DfMDetector``:
            its ``match_key`` and ``last_stage``), each (B, N, C, h, w) (the
            preceding frames of each sample in ``prev_imgs`` order), or None
            when a preceding frame of some sample is not cached at
            ``input_hw``.
        """
        per_sample = []
        for keys in prev_keys:
            entries = [self._entries.get(k) for k in keys]
            if not entries or any(e is None or e['input_hw'] != input_hw
                                  for e in entries):
                return None
            per_sample.append(entries)
        names = list(per_sample[0][0]['feats']) if per_sample else []
        return {
            name:
            torch.cat([
                torch.cat([e['feats'][name] for e in entries], dim=1)
                for entries in per_sample
            ])
            for name in names
        }

    def store(self, key: Optional[ImageKey], feats: Dict[str, Tensor],
              input_hw: Tuple[int, int]) -> None:
        """Keep a current frame's ``frame_feats`` (``DfMDetector``'s
        ``match_key`` and ``last_stage``, each (1, 1, C, h, w), copied out
        of the batch's tensors) under its key; the oldest frames beyond the
        capacity are dropped; None keys are not kept."""
        if key is None:
            return
        self._entries.pop(key, None)
        self._entries[key] = dict(
            feats={
                name: value.clone()
                for name, value in feats.items()
            },
            input_hw=tuple(input_hw))
        while len(self._entries) > self.capacity:
            self._entries.popitem(last=False)

    def clear(self) -> None:
        """Drop every entry (e.g. before another sequence)."""
        self._entries.clear()
