"""Lightning wrappers around the plain-PyTorch networks and losses: the training module, its callbacks and
the atomic checkpoint writer. Nothing below ``gcmvs.lit`` imports it: the metric math is
:mod:`gcmvs.metrics`, weight loading :mod:`gcmvs.models.checkpoint`, inference :mod:`gcmvs.inference`."""

from gcmvs.lit.callbacks import DepthFigureCallback, RunRecord, depth_figure
from gcmvs.lit.module import MVSModule, NonFiniteLossError
from gcmvs.lit.pointcloud import PointCloudMetrics

__all__ = [
    "DepthFigureCallback",
    "MVSModule",
    "NonFiniteLossError",
    "PointCloudMetrics",
    "RunRecord",
    "depth_figure",
]
