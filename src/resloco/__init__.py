"""resloco: modular residual learning on top of convex MPC for quadruped locomotion."""

__version__ = "0.1.0"
