"""The MuJoCo simulator: arenas built with ``MjSpec`` (2D maps and 3D scenes), the point
robot's controller and path follower, offscreen rendering, camera perception, and mp4
writing.

May import ``planners`` and ``backdoor``; nothing else of ``sim``.
"""
