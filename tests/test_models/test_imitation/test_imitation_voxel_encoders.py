import itertools

import pytest
import torch

from dfm.models.imitation import (DfMDenseVoxelEncoder, DfMSparseVoxelEncoder,
                                  encoder_layer_plan, encoder_output_shape)

KITTI_LAYOUT = dict(
    base_channels=16,
    encoder_channels=((16, ), (32, 32, 32), (64, 64, 64)),
    encoder_strides=(1, 2, (1, 2, 2)),
    out_channels=32)
# 16 channels: an active voxel whose features are all zero after the ReLUs
# is unlikely (about 2^-16 each), so nonzero features show the active set
WIDE_LAYOUT = dict(
    base_channels=16,
    encoder_channels=((16, ), (16, 16)),
    encoder_strides=(1, 2),
    out_channels=16)
SMALL_LAYOUT = dict(
    base_channels=4,
    encoder_channels=((4, ), (6, 6)),
    encoder_strides=(1, 2),
    out_channels=5)


def test_kitti_plan_reaches_the_student_grid():
    plan = encoder_layer_plan(3, **KITTI_LAYOUT)
    # input conv, 1 + 3 + 3 stage layers, output conv
    assert len(plan) == 9
    strided = [i for i, layer in enumerate(plan) if not layer.submanifold]
    assert strided == [2, 5]
    assert plan[2].stride == (2, 2, 2) and plan[5].stride == (1, 2, 2)
    assert [layer.out_channels
            for layer in plan] == [16, 16, 32, 32, 32, 64, 64, 64, 32]
    last = plan[-1]
    assert (last.kernel, last.padding, last.norm_act) == (1, 0, False)
    # 0.05 x 0.05 x 0.1 m input voxels -> the student's 0.2 m grid
    assert encoder_output_shape(
        (40, 1216, 1152), KITTI_LAYOUT['encoder_strides']) == (20, 304, 288)


def test_plan_errors():
    with pytest.raises(ValueError, match='multiple of the total stride'):
        encoder_output_shape((41, 1216, 1152), (1, 2, (1, 2, 2)))
    with pytest.raises(ValueError, match='one stride per stage'):
        encoder_layer_plan(3, 16, ((16, ), (32, )), (1, ), 32)
    with pytest.raises(ValueError, match=r'encoder_strides\[1\]'):
        encoder_layer_plan(3, 16, ((16, ), (32, )), (1, (2, 2)), 32)


def _single_voxel(encoder, zyx, batch=1, sample=0):
    features = torch.ones(1, encoder.plan[0].in_channels)
    coors = torch.tensor([[sample, *zyx]], dtype=torch.int32)
    return encoder(features, coors, batch)


def test_dense_encoder_active_set_follows_the_sparse_rules():
    """One point at input voxel v: the stride-1 (submanifold) layers keep
    {v}; the stride-2 k3 p1 layer activates the outputs o with
    2 o - 1 <= v <= 2 o + 1 on each axis; everything else stays 0."""
    torch.manual_seed(0)
    encoder = DfMDenseVoxelEncoder(
        in_channels=3, grid_shape=(8, 8, 8), **WIDE_LAYOUT).eval()
    for zyx in ((3, 4, 5), (0, 7, 2)):
        out = _single_voxel(encoder, zyx, batch=2, sample=1)
        assert out.shape == (2, 16, 4, 4, 4)
        assert not out[0].any()
        expected = torch.zeros(4, 4, 4, dtype=torch.bool)
        axes = [[o for o in range(4) if 2 * o - 1 <= v <= 2 * o + 1]
                for v in zyx]
        for idx in itertools.product(*axes):
            expected[idx] = True
        active = out[1].ne(0).any(0)
        assert torch.equal(active, expected), zyx


def test_dense_encoder_norm_sees_active_voxels_only():
    """In training mode the batch norm statistics come from the active
    voxels: padding the grid with empty space changes nothing at them (a
    dense norm over all voxels would mix the zeros in). The points sit in
    input voxels 0..2, whose outputs are 0..1 in both grids."""
    torch.manual_seed(0)
    small = DfMDenseVoxelEncoder(
        in_channels=3, grid_shape=(4, 4, 4), **SMALL_LAYOUT).train()
    large = DfMDenseVoxelEncoder(
        in_channels=3, grid_shape=(8, 12, 8), **SMALL_LAYOUT).train()
    large.load_state_dict(small.state_dict())
    features = torch.randn(20, 3)
    coors = torch.unique(torch.randint(0, 3, (20, 3)), dim=0)
    features = features[:len(coors)]
    coors = torch.cat([torch.zeros(len(coors), 1, dtype=torch.long), coors], 1)
    out_small = small(features, coors, 1)
    out_large = large(features, coors, 1)
    assert out_large.shape == (1, 5, 4, 6, 4)
    # float32: the same values, summed in another order by the kernels
    torch.testing.assert_close(
        out_large[..., :2, :2, :2], out_small, rtol=1e-5, atol=1e-6)
    outside = out_large.clone()
    outside[..., :2, :2, :2] = 0
    assert not outside.any()


def test_encoder_input_errors():
    encoder = DfMDenseVoxelEncoder(
        in_channels=3, grid_shape=(4, 4, 4), **SMALL_LAYOUT)
    with pytest.raises(ValueError, match='expected 3 channels'):
        encoder(torch.ones(2, 4), torch.zeros(2, 4, dtype=torch.int32), 1)
    with pytest.raises(ValueError, match=r'coors \(M, 4\)'):
        encoder(torch.ones(2, 3), torch.zeros(2, 3, dtype=torch.int32), 1)


def test_sparse_encoder_has_the_dense_layers():
    dense = DfMDenseVoxelEncoder(
        in_channels=3, grid_shape=(40, 1216, 1152), **KITTI_LAYOUT)
    sparse = DfMSparseVoxelEncoder(
        in_channels=3, grid_shape=(40, 1216, 1152), **KITTI_LAYOUT)
    assert sparse.output_shape == dense.output_shape == (20, 304, 288)

    def kernels(module):
        # the sparse kernels are (k, k, k, in, out), Conv3d's (out, in, k,
        # k, k): compare the sorted dimensions
        return sorted(tuple(sorted(p.shape)) for p in module.parameters())

    assert kernels(sparse) == kernels(dense)


def _mmcv_sparse_on_cuda() -> bool:
    if not torch.cuda.is_available():
        return False
    from mmcv.ops import SparseConvTensor, SubMConv3d
    x = SparseConvTensor(
        torch.ones(1, 1, device='cuda'),
        torch.zeros(1, 4, dtype=torch.int32, device='cuda'), [2, 2, 2], 1)
    try:
        SubMConv3d(1, 1, 3).cuda()(x)
    except RuntimeError:
        return False
    return True


@pytest.mark.skipif(
    not _mmcv_sparse_on_cuda(),
    reason='sparse convolutions need CUDA (mmcv 2.1 has no CPU kernels)')
def test_sparse_encoder_active_set_matches_dense():
    torch.manual_seed(0)
    sparse = DfMSparseVoxelEncoder(
        in_channels=3, grid_shape=(8, 8, 8), **WIDE_LAYOUT).cuda().eval()
    dense = DfMDenseVoxelEncoder(
        in_channels=3, grid_shape=(8, 8, 8), **WIDE_LAYOUT).cuda().eval()
    coors = torch.unique(torch.randint(0, 8, (30, 3)), dim=0)
    coors = torch.cat([torch.zeros(len(coors), 1, dtype=torch.long), coors],
                      1).cuda()
    features = torch.rand(len(coors), 3).cuda()
    out_sparse = sparse(features, coors.int(), 1)
    out_dense = dense(features, coors, 1)
    assert out_sparse.shape == out_dense.shape == (1, 16, 4, 4, 4)
    assert torch.equal(out_sparse.ne(0).any(1), out_dense.ne(0).any(1))
