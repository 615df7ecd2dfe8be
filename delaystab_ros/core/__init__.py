"""
The paper's mathematics as a plain numpy/scipy library.

Nothing under this package imports rclpy: the dynamics, feedback laws, history
embeddings, first-order theory and the reference DDE engine run anywhere.
"""
from .systems import CartanSystem, make_system, planar, sln, so3, son  # noqa: F401
