from .dfm_anchor3d_head import DfMAnchor3DHead

__all__ = ['DfMAnchor3DHead']
