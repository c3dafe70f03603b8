"""Dataset readers: each yields Scan records (points, sensor pose, optional labels, timestamp)."""
from .pcd import PcdFolder
from .scan import Scan

__all__ = ["Scan", "PcdFolder"]
