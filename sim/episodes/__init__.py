"""Episodes: plan, drive the plan in MuJoCo and judge the executed trajectory
(``closed_loop``, both worlds), the demos (``demo``, ``demo3d``), replayed runs
(``replay``), the ``dm_env`` task (``env``), and the scripted stand-in planner
(``scripted``).

May import ``sim.simulator``, ``sim.pictures``, ``planners`` and ``backdoor``.
"""
