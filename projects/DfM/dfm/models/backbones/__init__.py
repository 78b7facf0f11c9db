from .dfm_resnet import DfMResNet

__all__ = ['DfMResNet']
