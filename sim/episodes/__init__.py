"""Episodes, in 2D maps and 3D scenes alike: plan, drive the plan in MuJoCo and judge the
executed trajectory (``closed_loop``), the before | after demo (``demo``), replayed runs
(``replay``), the ``dm_env`` task (``env``), and the scripted stand-in planner
(``scripted``).

May import ``sim.simulator``, ``sim.pictures``, ``planners`` and ``backdoor``.
"""
