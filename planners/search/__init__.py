"""The search planners: exact A* on grids and voxels (the reference), the differentiable
A*, Neural A* with its guidance encoder and subgoal head, and search-planner metrics.

May import ``planners.worlds``, ``planners.data`` and the shared modules (``base``,
``result``, ``checkpoint``, ``train``).
"""
