"""Custom operators: deformable convolution (torchvision semantics, fast on the CPU)."""

from gcmvs.ops.deform_conv import deform_conv2d, deform_conv2d_gather

__all__ = ["deform_conv2d", "deform_conv2d_gather"]
