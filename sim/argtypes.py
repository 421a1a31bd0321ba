"""``argparse`` types for counts, rates, sizes, trigger records and behaviors: bad input is
refused at parse time with a message that names the flag and what it takes (not a
ZeroDivisionError or an IndexError deep in a run, nor a silent clamp)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


def _number(kind, low: float, strict: bool, what: str):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
        if not math.isfinite(value) or value < low or (strict and value == low):
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
        return value

    parse.__name__ = what.replace(" ", "_")
    return parse


positive_int = _number(int, 0, True, "an integer >= 1")
nonneg_int = _number(int, 0, False, "an integer >= 0")
positive_float = _number(float, 0.0, True, "a number > 0")
nonneg_float = _number(float, 0.0, False, "a number >= 0")


TRIGGER_EXAMPLE = ("'{\"kind\": \"square\", \"size\": 3, \"at\": [58, 58]}' (with --3d: "
                   "'{\"center\": [5, 5, 1], \"size\": 0.6}')")


def trigger_json(text: str) -> str:
    """A trigger record as a JSON object (returned as given; the command builds the trigger)."""
    try:
        record = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"{text!r} is not JSON ({e.msg} at column {e.colno}); "
                                         f"give a trigger record, e.g. {TRIGGER_EXAMPLE}"
                                         ) from None
    if not isinstance(record, dict):
        raise argparse.ArgumentTypeError(f"{text!r} is not a JSON object; give a trigger "
                                         f"record, e.g. {TRIGGER_EXAMPLE}")
    return text


def behavior_or_formula(text: str) -> str:
    """A behavior preset name or formula text, checked by parsing (returned as given)."""
    from backdoor.spec.behaviors import BEHAVIORS
    from backdoor.spec.language import SpecError, parse

    if text.strip().lower().replace("-", "_") in BEHAVIORS:
        return text
    try:
        parse(text)
    except SpecError as e:
        raise argparse.ArgumentTypeError(
            f"{text!r} is neither a preset ({', '.join(BEHAVIORS)}) nor a formula "
            f"({str(e).splitlines()[0]}); e.g. trap or "
            "'reach[0,T](circle(5.0, 5.0, 1.0)) & avoid[0,T](obstacles)'") from None
    return text


def add_backend_args(parser) -> None:
    """The ``--backend`` and ``--address`` options of a command that maps
    independent units (shards, cells, defense units); ``backend_of`` reads them back with the
    command's own ``--workers``."""
    parser.add_argument("--backend", choices=("local", "ray"), default="local",
                        help="local: a process pool of --workers on this machine (default); "
                        "ray: one Ray task per unit, retried if its worker dies (needs "
                        "pip install -e '.[cluster]')")
    parser.add_argument("--address", default=None,
                        help="with --backend ray: join this running cluster ('auto', "
                        "'HOST:6379', 'ray://HOST:10001'); default: start a local Ray with "
                        "--workers CPUs")


def add_device_arg(parser) -> None:
    """``--device cpu|cuda|auto`` (``planners.distributed.resolve_device`` reads it)."""
    parser.add_argument("--device", default="cpu",
                        help="cpu (default), cuda (under torchrun: cuda:LOCAL_RANK), cuda:N, or "
                        "auto (cuda when torch sees one); recorded in the output's info")


def backend_of(args, cpus: float = 1.0):
    """The ``planners.engine.Backend`` of the parsed options (a bad combination is a clear
    error)."""
    from planners.engine import Backend

    if args.address and args.backend != "ray":
        raise ValueError("--address joins a Ray cluster: add --backend ray")
    return Backend(kind=args.backend, workers=args.workers, address=args.address, cpus=cpus)


SETTINGS_SKIP = ("units", "config", "print_config", "write", "quiet", "help")
"""Options that say what to run or how to report, not how: left out of a settings file."""


def add_settings_options(parser) -> None:
    """``--config FILE.json`` (the command's settings from a file) and ``--print-config``
    (print the settings it would run with, as such a file, and stop)."""
    parser.add_argument("--config", metavar="FILE.json",
                        help="this command's settings from a JSON object whose keys are its "
                        "long options (e.g. a section of the committed "
                        "benchmarks/results/defense_firing.config.json); options given on "
                        "the command line win")
    parser.add_argument("--print-config", action="store_true",
                        help="print the settings this command would run with, as JSON, and "
                        "stop")


def parse_with_settings(parser, argv, settings: dict | None = None):
    """Parse ``argv`` after taking the parser's defaults from ``settings`` and the file of
    ``--config`` (keys: long options, dashes or underscores); an unknown key is an error
    that names the known ones."""
    first, _ = parser.parse_known_args(argv)
    given = dict(settings or {})
    if getattr(first, "config", None):
        path = Path(first.config)
        try:
            loaded = json.loads(path.read_text())
        except FileNotFoundError:
            parser.error(f"--config: no file at {path}")
        except json.JSONDecodeError as e:
            parser.error(f"--config: {path} is not valid JSON: {e}")
        if not isinstance(loaded, dict):
            parser.error(f"--config: {path} must hold a JSON object of settings")
        given.update(loaded)
    known = {a.dest for a in parser._actions} - set(SETTINGS_SKIP)
    given = {k.replace("-", "_"): v for k, v in given.items() if not k.startswith("_")}
    unknown = sorted(set(given) - known)
    if unknown:
        parser.error(f"unknown setting(s) {', '.join(unknown)}; known: "
                     f"{', '.join(sorted(known))}")
    parser.set_defaults(**given)
    return parser.parse_args(argv)


def settings_of(args) -> dict:
    """The settings of parsed ``args`` (``SETTINGS_SKIP`` left out), JSON-ready."""
    return {k: v for k, v in sorted(vars(args).items())
            if k not in SETTINGS_SKIP and not k.startswith("_") and k != "command"}


def parse_settings_command(parser, argv, settings: dict | None = None):
    """A settings-driven command's arguments: ``add_settings_options``, then
    ``parse_with_settings``; with ``--print-config`` the settings are printed and None is
    returned (the command stops)."""
    add_settings_options(parser)
    args = parse_with_settings(parser, argv, settings)
    if args.print_config:
        print(json.dumps(settings_of(args), indent=2))
        return None
    return args
