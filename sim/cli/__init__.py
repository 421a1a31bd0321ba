"""The ``npb`` command, the top layer: ``main`` (the front door and its subcommands),
``backdoor`` (inject, backdoor-eval, tables), ``defense`` (defend ...), ``rrt`` (training the
neural RRT) and ``argtypes`` (argument types with clear errors). ``python -m sim.cli`` runs it.

May import everything below it.
"""
