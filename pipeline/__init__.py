"""LR-PSMNet: long-range stereo depth with a semantics-guided depth loss.

The library knows nothing of DVC or params.yaml; `stages/` and the `lrstereo` CLI are thin
faces over it. See docs/ARCHITECTURE.md for the map of modules.
"""

__version__ = "0.1.0"
