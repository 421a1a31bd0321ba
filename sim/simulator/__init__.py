"""The MuJoCo simulator: arenas built with ``MjSpec`` (2D maps and 3D scenes), the point
robot's controller and path follower, offscreen rendering, camera perception, mp4
writing, and the ``dm_env`` task.

May import ``planners`` and ``backdoor``; nothing else of ``sim``.
"""
