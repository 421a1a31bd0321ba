"""Experiment drivers: the paper's injection tables I-III (``tables``: cells, held-out and
test problems, checkpoint evaluation), the oracles that show a behavior is expressible
(``sampler_oracle``, ``astar_oracle``), the 8-map overfit check (``overfit``) and where a
trained backdoor is lost (``rollout_diagnosis``).

May import ``backdoor.attack``, ``backdoor.triggers``, ``backdoor.spec`` and ``planners``;
``backdoor.defense`` sits above it.
"""
