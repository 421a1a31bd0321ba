"""The defenses: clean fine-tuning (``finetune``), trigger inversion (``inversion``), the
objective-free scan (``scan``) and the paper's defense tables IV and V (``tables``).

May import ``backdoor.attack`` and below; ``tables`` also reads the injection runs of
``backdoor.experiments``.
"""
