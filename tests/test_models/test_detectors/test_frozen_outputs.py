"""The tiny detector's outputs equal the frozen reference
(``tests/data/frozen_detector_outputs.json``, written by
``frozen_reference.py`` before the #11 restructure): a refactor of the
detector, the cost volume, the heads or the geometry must not change what
the model computes."""
import json

import numpy as np
import pytest
from frozen_reference import (FROZEN_FILE, FROZEN_KEYS_FILE, VARIANTS,
                              run_variant, state_dict_shapes)

# The reference was computed on one CPU; another CPU's float32 kernels
# (AVX2 vs AVX-512, other blockings) differ per operation by a few ulp
# (~1e-7 relative), which a randomly initialized network of ~30 layers
# amplifies to at most ~1e-5 of a tensor's magnitude. A behavioural change
# (another bin centre, a missing frame, a different normalizer) moves the
# fingerprints by > 1e-3 of it.
RELATIVE_TOLERANCE = 1e-4


@pytest.fixture(scope='module')
def frozen() -> dict:
    return json.loads(FROZEN_FILE.read_text())


@pytest.mark.numerics
@pytest.mark.parametrize('variant', VARIANTS)
def test_outputs_equal_frozen_reference(frozen, variant):
    """Catches any change of the losses, the raw head outputs, the depth and
    fusion-weight maps, the predicted boxes/scores/labels or the predicted
    pose of the fused (two preceding frames, one pose-invalid), pose-free
    and refine variants."""
    expected = frozen[variant]
    got = run_variant(variant)
    assert sorted(got) == sorted(expected)
    for key, ref in expected.items():
        value = got[key]
        if isinstance(ref, dict):
            assert value['shape'] == ref['shape'], key
            scale = RELATIVE_TOLERANCE * (ref['abs_sum'] + 1e-6)
            np.testing.assert_allclose([value['sum'], *value['projections']],
                                       [ref['sum'], *ref['projections']],
                                       rtol=0,
                                       atol=scale,
                                       err_msg=key)
        elif key.endswith('labels_3d'):
            assert value == ref, key
        else:
            np.testing.assert_allclose(
                np.asarray(value, dtype=np.float64),
                np.asarray(ref, dtype=np.float64),
                rtol=RELATIVE_TOLERANCE,
                atol=1e-6,
                err_msg=key)


def test_checkpoints_keep_loading():
    """Catches a renamed, added, removed or reshaped parameter or buffer of
    the tiny variants and the paper config against the shapes recorded
    before the #11 restructure (old checkpoints would no longer load)."""
    expected = json.loads(FROZEN_KEYS_FILE.read_text())
    got = state_dict_shapes()
    for name, shapes in expected.items():
        assert got[name] == shapes, name
