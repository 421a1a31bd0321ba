"""``argparse`` types for counts, rates, sizes, trigger records and behaviors: bad input is
refused at parse time with a message that names the flag and what it takes (not a
ZeroDivisionError or an IndexError deep in a run, nor a silent clamp)."""

from __future__ import annotations

import argparse
import json
import math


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
