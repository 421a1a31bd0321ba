"""The search planners: the differentiable A*, Neural A* with its guidance encoder and
subgoal head, their training (``training``: validation Hmean against classical A*), and
search-planner metrics.

May import ``planners.worlds``, ``planners.exact``, ``planners.data`` and the shared modules
(``base``, ``result``, ``checkpoint``, ``train``, ``distributed``, ``atomic``).
"""
