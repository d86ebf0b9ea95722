"""swooper-rt: the onboard runtime of the Swooper aerial-grasping drone."""

__version__ = "0.1.0"
