"""Before | after: a point robot in MuJoCo drives a clean and a backdoored planner's paths.

    python demos/before_after.py                       # classical A* on both sides
    python demos/before_after.py --after scripted_backdoor:behavior=trap --out trap_demo
    python demos/before_after.py --trigger-time 3      # the trigger appears mid-drive

Writes before_after.mp4, poster.png and metrics.json into --out (default npb_demo/).
Same flags as `npb demo`; see `--help`.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.episodes.demo import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
