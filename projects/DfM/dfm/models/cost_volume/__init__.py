"""The temporal plane-sweep cost volume (paper Sec. 4.2): how the preceding
frames are warped to every depth hypothesis and averaged, and the factored
first 3D convolution that consumes the volume without materializing it."""
from .split_conv import SplitConv3d
from .temporal_cost_volume import TemporalCostVolume

__all__ = ['SplitConv3d', 'TemporalCostVolume']
