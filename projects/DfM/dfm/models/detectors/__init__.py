from .dfm_detector import DfMDetector

__all__ = ['DfMDetector']
