"""Closed-loop Trigger Rate of a planner on unseen maps, next to the open-loop one.

    python demos/closed_loop.py --planner scripted_backdoor:behavior=misguide \
        --behavior misguide --maps 20 --videos 2 --out closed_loop_out

The same as `npb sim eval` (same flags, see `--help`). Prints the markdown summary; writes
closed_loop.json / closed_loop.md (and videos/) to --out.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.cli.main import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(["sim", "eval", *sys.argv[1:]]))
