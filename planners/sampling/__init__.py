"""The sampling planners: RRT in any dimension with an optional learned proposal, the neural
RRT's Gaussian sampler, and its training on PRM demonstrations.

May import ``planners.worlds``, ``planners.data``, ``planners.search`` (grid and voxel
repairs) and the shared modules.
"""
