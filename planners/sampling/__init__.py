"""The sampling planners: RRT in any dimension with an optional learned proposal, the neural
RRT's Gaussian sampler, and its training on PRM demonstrations (``rrt_train``, a recipe of
the one epoch loop ``planners.train.fit``).

May import ``planners.worlds``, ``planners.exact`` (grid and voxel repairs),
``planners.data`` and the shared modules.
"""
