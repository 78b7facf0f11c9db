from .backbones import *  # noqa: F401,F403
from .dense_heads import *  # noqa: F401,F403
from .depth import *  # noqa: F401,F403
from .detectors import *  # noqa: F401,F403
from .lifting import *  # noqa: F401,F403
from .losses import *  # noqa: F401,F403
from .necks import *  # noqa: F401,F403
from .pose import *  # noqa: F401,F403
