"""Worlds: 2D occupancy maps and 3D box scenes, their generators, signed distance fields,
the one world view of dimension-generic code, and path geometry in a world.

The bottom of the package: imports numpy/scipy only, and nothing else of ``planners``.
"""
