"""Dataset readers (one per layout), the sample type, split lists and the synthetic renderer."""

from pipeline.datasets.sample import StereoSample

__all__ = ["StereoSample"]
