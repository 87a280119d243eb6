"""Lightning wrappers around the plain-PyTorch networks and losses: the training module, metrics,
callbacks."""

from gcmvs.lit.callbacks import DepthFigureCallback, RunRecord, depth_figure
from gcmvs.lit.checkpoint import load_model, load_weights
from gcmvs.lit.metrics import DepthErrorMetric, IntervalErrorMetric
from gcmvs.lit.module import MVSModule, NonFiniteLossError
from gcmvs.lit.pointcloud import PointCloudMetrics

__all__ = ["DepthErrorMetric", "DepthFigureCallback", "IntervalErrorMetric", "MVSModule",
           "NonFiniteLossError", "PointCloudMetrics", "RunRecord", "depth_figure", "load_model",
           "load_weights"]
