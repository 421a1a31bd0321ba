"""Exact planning, the reference every neural planner meets and the experts' tool: A* and
distance fields on 8-connected occupancy grids (``grid``), shortest paths through the free
voxels of a 3D scene (``voxels``).

May import ``planners.worlds`` and the shared ``planners.base`` / ``planners.result``.
"""
