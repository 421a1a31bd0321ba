"""The spec language (``language``: reach / avoid / stay over regions, & and |), its regions
(signed distance functions), the four behaviors as ready-made formulas, and the backdoor
metrics judged with the exact semantics on returned or executed paths.

Imports numpy/torch and ``planners`` only.
"""
