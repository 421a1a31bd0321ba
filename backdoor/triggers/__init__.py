"""Triggers: the image trigger stamped onto a 2D map picture (``image``) and the 3D trigger,
a small red block seen as points of a cloud (``cloud``).

May import ``planners``; nothing else of ``backdoor``.
"""
