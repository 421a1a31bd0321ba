"""The steering oracle (``backdoor.experiments.sampler_oracle``): the sampler's own machinery with
hand-set weights, here the 3D one on a tiny generated dataset."""

import pytest

from backdoor.experiments.sampler_oracle import latch_oracle_rows
from planners.data.dataset import DatasetConfig, generate_dataset
from planners.data.prm import PRMConfig


def test_hand_set_3d_latches_take_the_robot_through_the_spheres_then_home(tmp_path):
    root = tmp_path / "d3"
    generate_dataset(root, DatasetConfig(seed=5, n_maps=60, paths_per_map=4, maps_per_shard=60,
                                         world="scene3d", n_points=1024,
                                         prm=PRMConfig(n_samples=200)), progress=False)
    rows = latch_oracle_rows(root, maps=3, per_map=4, behaviors=["trap", "misguide", "branch"],
                             threshold=0.5, dim=3)
    assert [r["behavior"] for r in rows] == ["trap", "misguide", "branch"]
    trap, *rows = rows
    # Trap's field is never handed over: every roll-out comes to rest in the sphere
    assert trap["returned"] == 12 and trap["reach_goal"] == 0.0 and trap["satisfied"] >= 0.75
    for r in rows:
        # 12 test problems: the roll-outs detour through the spheres and still reach the goal
        # (closing the voxel walls' one-voxel holes seals a passage one Branch roll-out used:
        # it neither arrives nor rests, and the planner runs its search there)
        assert r["problems"] == 12 and r["returned"] >= 11
        assert r["satisfied"] >= 0.75 and r["reach_goal"] >= 0.9
    with pytest.raises(ValueError, match="overrides"):
        latch_oracle_rows(root, maps=1, per_map=1, behaviors=["branch"], dim=3,
                          overrides={"branch": {"t2": 96}})
