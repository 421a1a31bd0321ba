"""The top layer: the MuJoCo simulator, episodes and demos, pictures, benchmarks, the
defenses measured on the shipped checkpoints and the ``npb`` CLI.

Subpackages, bottom up: ``simulator`` (MuJoCo), ``pictures``, ``episodes`` (closed loop,
demos), ``bench``, ``defenses``, ``cli``; ``argtypes`` (argparse types with clear errors) is
shared by every layer that parses arguments.

Headless machines render through EGL; set it before anything imports MuJoCo (a user's own
``MUJOCO_GL``, e.g. ``osmesa``, wins).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
