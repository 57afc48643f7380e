"""Classical stereo baselines the learned models are compared against."""
