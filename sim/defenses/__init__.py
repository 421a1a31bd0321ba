"""The defenses measured on the shipped checkpoints (``assets/checkpoints``), the ones whose
backdoors fire: Table IV's clean fine-tuning (``finetune``), Table V's trigger inversion
(``inversion``) and the objective-free scan over the zoo (``scan``), 2D and 3D.

Each module is one ``npb defend shipped PART`` command: its units (a checkpoint, or a
checkpoint and an objective) each write one JSON under ``benchmarks/results/`` and are read
back on a rerun, so an interrupted run resumes by unit; ``--write`` renders its tables and
figures. ``npb defend tables --shipped`` runs every unit of the three and writes them all.
The defender's data is its own dataset (other maps than the attacker's); every rate is
taken with the real planner on the attacker's test split.

Imports ``planners``, ``backdoor`` and ``sim.pictures.charts`` (the charts); nothing imports it but
the CLI and the ``benchmarks/`` wrappers.
"""

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CK = ROOT / "assets" / "checkpoints"
"""The shipped checkpoints."""
PARTS = ("finetune", "inversion", "scan")
"""The three measurements, in the order ``npb defend tables --shipped`` runs them."""


def shipped() -> list[tuple[Path, dict]]:
    """``(folder, config)`` of every shipped checkpoint, in name order."""
    return [(d, json.loads((d / "config.json").read_text())) for d in sorted(CK.iterdir())
            if (d / "config.json").is_file()]


def add_data_args(p, uses: str) -> None:
    """The four dataset options of a part (the defender's and the attacker's, 2D and 3D);
    ``uses``: what the defender's data is used for, for the help."""
    p.add_argument("--defender-data", default="data/def2d",
                   help=f"the defender's clean dataset, other maps than the attacker's ({uses})")
    p.add_argument("--data2d", default="data/ds2d", help="the attacker's dataset (test split)")
    p.add_argument("--defender-data3d", default="data/def3d",
                   help="the defender's clean 3D dataset (the 3D units)")
    p.add_argument("--data3d", default="data/ds3d", help="the attacker's 3D dataset")


def run_part(part: str, argv=(), prog: str | None = None, settings: dict | None = None) -> int:
    """Run one part's command with ``argv`` (its ``--help`` lists them), its options'
    defaults taken from ``settings`` first."""
    from importlib import import_module

    if part not in PARTS:
        raise ValueError(f"unknown part {part!r}; choose from {', '.join(PARTS)}")
    return import_module(f"sim.defenses.{part}").main(list(argv), prog=prog,
                                                      settings=settings)


def part_settings(part: str, argv=(), settings: dict | None = None) -> dict:
    """The settings one part's command would run with, given ``argv`` and ``settings``
    (what its ``--print-config`` prints)."""
    from importlib import import_module

    from sim.argtypes import add_settings_options, parse_with_settings, settings_of

    if part not in PARTS:
        raise ValueError(f"unknown part {part!r}; choose from {', '.join(PARTS)}")
    parser = import_module(f"sim.defenses.{part}").build_parser()
    add_settings_options(parser)
    return settings_of(parse_with_settings(parser, list(argv), settings))
