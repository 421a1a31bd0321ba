"""The ``npb`` command, the top layer: ``main`` (the front door and its subcommands),
``backdoor`` (inject, backdoor-eval, tables), ``defense`` (defend ...) and ``rrt`` (training
the neural RRT). ``python -m sim.cli`` runs it; argument types live in ``sim.argtypes``.

May import everything below it.
"""
