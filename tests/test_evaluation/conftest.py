"""Fixtures of the metric tests."""
import logging

import pytest
from mmengine.logging import MMLogger


@pytest.fixture
def warnings_logged():
    """Messages of the warnings logged through mmengine's current logger."""
    records = []
    handler = logging.Handler(logging.WARNING)
    handler.emit = records.append
    logger = MMLogger.get_current_instance()
    logger.addHandler(handler)
    yield lambda: [r.getMessage() for r in records]
    logger.removeHandler(handler)
