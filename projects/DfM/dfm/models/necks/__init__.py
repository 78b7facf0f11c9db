from .feature_neck import DfMFeatureNeck

__all__ = ['DfMFeatureNeck']
