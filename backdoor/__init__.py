"""Backdoors in neural planners: the spec language, triggers, the attack, the defenses and the
experiment drivers of the paper's tables.

Layers, bottom up (each may import the ones before it and ``planners``): ``spec``,
``triggers``, ``attack``, ``defense``, ``experiments``.
"""
