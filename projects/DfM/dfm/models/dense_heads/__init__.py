from .dfm_anchor3d_head import DfMAnchor3DHead
from .dfm_atss_head import DfMATSSHead

__all__ = ['DfMAnchor3DHead', 'DfMATSSHead']
