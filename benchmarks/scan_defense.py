"""`npb defend shipped scan` under the name its committed results were first run with
(`sim.defenses.scan`; `--help` explains it)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.defenses import run_part  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(run_part("scan", sys.argv[1:], prog="benchmarks/scan_defense.py"))
