"""Backdoors in neural planners: the spec language, triggers, the attack, the paper's
experiment drivers and the defenses.

Layers, bottom up (each may import the ones before it and ``planners``): ``spec``,
``triggers``, ``attack``, ``experiments`` (Tables I-III, the oracles), ``defense`` (whose
Tables IV-V read the injection runs of ``experiments``).
"""
