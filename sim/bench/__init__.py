"""Benchmarks that write JSON + markdown with the machine described: throughput
(``throughput``, ``npb bench``), the search planners (``search``), the samplers
(``samplers``) and the simulator (``simulator``).

May import ``sim.episodes``, ``sim.simulator``, ``sim.pictures`` and below.
"""
