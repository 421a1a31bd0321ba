"""MP planning-datasets loader: on the shared files when present, and on synthetic npz."""

import numpy as np
import pytest

from planners.data import mpdata
from planners.data.mpdata import (
    MP_ACTIONS,
    MPDataError,
    load_mp,
    mp_families,
    mp_root,
    to_maps,
    upsample,
    upsample_cell,
)


@pytest.fixture(scope="module")
def forest():
    root = mp_root()
    if not root.is_dir():
        pytest.skip(f"MP data folder {root} is absent")
    return load_mp(mpdata.mp_path("forest", root), split="test")


def test_families_listed():
    root = mp_root()
    if not root.is_dir():
        pytest.skip(f"MP data folder {root} is absent")
    fams = mp_families(root)
    assert "forest" in fams and "mazes" in fams and len(fams) == 8


def test_shapes_and_conventions(forest):
    n = len(forest)
    assert n == 100 and forest.shape == (32, 32)
    assert forest.family == "forest" and forest.split == "test"
    assert forest.occupancy.shape == (n, 32, 32) and forest.occupancy.dtype == bool
    assert forest.goal_cells.shape == (n, 2) and forest.goal_cells.dtype == np.int64
    assert forest.opt_dists.shape == (n, 32, 32)
    assert forest.opt_policies.shape == (n, 8, 32, 32)
    assert forest.occupancy.mean() < 0.5  # 1 = free was converted to True = obstacle
    idx = np.arange(n)
    r, c = forest.goal_cells.T
    assert not forest.occupancy[idx, r, c].any()
    assert np.all(forest.opt_dists[idx, r, c] == 0)
    assert np.all(forest.opt_dists >= 0)
    assert np.all(np.isinf(forest.opt_dists[forest.occupancy]))
    assert np.isfinite(forest.opt_dists[~forest.occupancy]).mean() > 0.9  # mostly connected


def test_policy_steps_lower_distance(forest):
    d, pol, occ = forest.opt_dists[0], forest.opt_policies[0], forest.occupancy[0]
    act = pol.argmax(axis=0)
    for r, c in np.argwhere(~occ & np.isfinite(d) & (d > 0)):
        dr, dc = MP_ACTIONS[act[r, c]]
        assert d[r + dr, c + dc] == d[r, c] - 1


def test_upsampled_maps(forest):
    maps = to_maps(forest, size=64)
    assert len(maps) == len(forest)
    m = maps[3]
    assert m.shape == (64, 64) and m.extent == 10.0
    np.testing.assert_array_equal(m.occupancy, np.kron(forest.occupancy[3], np.ones((2, 2))))
    assert m.family == "mp/forest" and m.meta["index"] == 3
    assert m.meta["source"].endswith("forest_032_moore_c8.npz")
    gr, gc = m.meta["goal_cell"]
    assert not m.occupancy[gr, gc]
    np.testing.assert_array_equal(m.meta["goal_cell"], forest.goal_cells_upsampled(2)[3])
    # the goal point lies in the original goal cell's block
    rows, cols = m.to_cell(m.meta["goal_xy"])
    assert rows[0] // 2 == forest.goal_cells[3, 0] and cols[0] // 2 == forest.goal_cells[3, 1]
    with pytest.raises(ValueError, match="multiple"):
        to_maps(forest, size=48)


def test_upsample():
    a = np.array([[True, False], [False, False]])
    np.testing.assert_array_equal(upsample(a, 2), np.kron(a, np.ones((2, 2), bool)))
    stack = np.stack([a, ~a])
    up = upsample(stack, 3)
    assert up.shape == (2, 6, 6) and up.dtype == bool
    np.testing.assert_array_equal(up[1], np.kron(~a, np.ones((3, 3), bool)))
    np.testing.assert_array_equal(upsample_cell([1, 0], 2), [2, 0])
    np.testing.assert_array_equal(upsample_cell([[1, 0]], 3), [[4, 1]])
    with pytest.raises(ValueError, match="positive integer"):
        upsample(a, 0)


def _synthetic(n=2, h=4, w=4, drop=None, bad_shape=None):
    designs = np.ones((n, h, w), np.float32)
    designs[:, 0, 0] = 0
    goals = np.zeros((n, 1, h, w))
    goals[:, 0, 2, 3] = 1
    pol = np.zeros((n, 8, 1, h, w))
    pol[:, 0] = 1
    dists = -np.ones((n, 1, h, w))
    dists[:, 0, 2, 3] = -0.0
    dists[:, 0, 0, 0] = -h * w
    fields = {"map_designs": designs, "goal_maps": goals, "opt_policies": pol, "opt_dists": dists}
    if bad_shape:
        fields[bad_shape] = fields[bad_shape][:, :, :-1]
    arrays = {}
    for split in mpdata.SPLITS:
        for name, arr in fields.items():
            arrays[mpdata.NPZ_KEYS[(split, name)]] = arr
    if drop:
        arrays.pop(drop)
    return arrays


def test_synthetic_npz_loads(tmp_path):
    p = tmp_path / "toy_004_moore_c8.npz"
    np.savez(p, **_synthetic())
    s = load_mp(p, "valid")
    assert s.family == "toy" and len(s) == 2
    assert s.occupancy[0, 0, 0] and not s.occupancy[0, 1, 1]
    assert np.isinf(s.opt_dists[0, 0, 0]) and s.opt_dists[0, 1, 1] == 1
    assert s.opt_dists[0, 2, 3] == 0 and not np.signbit(s.opt_dists[0, 2, 3])
    np.testing.assert_array_equal(s.goal_cells, [[2, 3], [2, 3]])
    assert mp_families(tmp_path) == ["toy"]
    assert load_mp(mpdata.mp_path("toy", tmp_path)).split == "test"


def test_synthetic_missing_key(tmp_path):
    p = tmp_path / "toy.npz"
    np.savez(p, **_synthetic(drop="arr_11"))
    with pytest.raises(MPDataError, match=r"missing arr_11 \(opt_dists\)"):
        load_mp(p, "test")
    assert len(load_mp(p, "train")) == 2  # the other splits are still whole


def test_synthetic_inconsistent_shapes(tmp_path):
    p = tmp_path / "toy.npz"
    np.savez(p, **_synthetic(bad_shape="goal_maps"))
    with pytest.raises(MPDataError, match="inconsistent shapes.*goal_maps"):
        load_mp(p)


def test_missing_paths(tmp_path, monkeypatch):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        load_mp(tmp_path / "nope.npz")
    monkeypatch.setenv("NPB_MP_ROOT", str(tmp_path / "absent"))
    with pytest.raises(FileNotFoundError, match="absent"):
        mp_families()
    with pytest.raises(ValueError, match="split"):
        load_mp(tmp_path / "nope.npz", split="val")
