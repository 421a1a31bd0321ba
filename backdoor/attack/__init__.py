"""The attack: DS and PIS injection into a trained planner (``inject``), the PIS gradient
solver, and the paper's training-run regime for the sampler (``training_run``) and for
Neural A* (``astar_run``, ``astar_fields``, ``astar_subgoals``).

May import ``backdoor.spec``, ``backdoor.triggers`` and ``planners``. The ``python -m``
drivers of ``astar_subgoals`` read their problems through ``backdoor.experiments``
(a lazy import inside ``main``).
"""
