"""Pictures for people: top-down PNGs of maps, paths and regions (``plot2d``, OpenCV) and
charts (``charts``, matplotlib Agg, PNG + PDF).

Imports nothing else of ``sim``.
"""
