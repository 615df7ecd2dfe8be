"""The paper's mathematics as a plain numpy/scipy library.

Nothing under this package imports rclpy: the dynamics, feedback laws, history
embeddings, first-order theory and the reference DDE engine run anywhere.
"""
from .systems import LieSystem, planar, so3  # noqa: F401
