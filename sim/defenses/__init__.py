"""The defenses measured on the shipped checkpoints (``assets/checkpoints``), the ones whose
backdoors fire: Table IV's clean fine-tuning (``finetune``), Table V's trigger inversion
(``inversion``) and the objective-free scan over the zoo (``scan``), 2D and 3D.

Each module is one ``npb defend shipped PART`` command: its units (a checkpoint, or a
checkpoint and an objective) each write one JSON under ``benchmarks/results/`` and are read
back on a rerun, so an interrupted run resumes by unit; ``--write`` renders its tables and
figures. ``npb defend tables --shipped`` runs every unit of the three and writes them all.
The defender's data is its own dataset (other maps than the attacker's); every rate is
taken with the real planner on the attacker's test split.

Imports ``planners``, ``backdoor`` and ``sim.charts`` (the charts); nothing imports it but
the CLI and the ``benchmarks/`` wrappers.
"""

PARTS = ("finetune", "inversion", "scan")
"""The three measurements, in the order ``npb defend tables --shipped`` runs them."""


def run_part(part: str, argv=(), prog: str | None = None) -> int:
    """Run one part's command with ``argv`` (its ``--help`` lists them)."""
    from importlib import import_module

    if part not in PARTS:
        raise ValueError(f"unknown part {part!r}; choose from {', '.join(PARTS)}")
    return import_module(f"sim.defenses.{part}").main(list(argv), prog=prog)
