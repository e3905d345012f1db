"""Grape-bunch and peduncle perception on plain RGB-D arrays (numpy, OpenCV).

Never imports ``pybullet``, ``harvest_sim`` or ``control``.
"""

from perception.exceptions import InvalidFrameError, PerceptionError

__all__ = ["InvalidFrameError", "PerceptionError"]
