from .feature_neck import DfMFeatureNeck
from .temporal_cost_volume import SplitConv3d, TemporalCostVolume

__all__ = ['DfMFeatureNeck', 'SplitConv3d', 'TemporalCostVolume']
