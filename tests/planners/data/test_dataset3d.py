"""3D scenes in the shared dataset format: same shards, checksums, resume and 19:1 split."""

import numpy as np
import pytest

from planners.data.dataset import (
    DatasetConfig,
    PathDataset,
    generate_dataset,
    load_manifest,
    summarize,
)
from planners.worlds.paths import path_free
from planners.data.prm import PRMConfig
from planners.worlds.scene3d import Scene3D

TINY3D = DatasetConfig(seed=5, n_maps=20, paths_per_map=2, maps_per_shard=10, world="scene3d",
                       n_points=64, prm=PRMConfig(n_samples=150))


@pytest.fixture(scope="module")
def tiny3d(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds3d") / "tiny"
    generate_dataset(root, TINY3D, workers=1, progress=False)
    return root


def test_scenes_and_paths_round_trip_with_the_split(tiny3d):
    man = load_manifest(tiny3d)
    assert man["config"]["world"] == "scene3d" and man["families"] == ["boxes", "walls"]
    assert man["counts"] == {"maps": 20, "paths": 40, "test_maps": 1, "test_paths": 2}
    test = PathDataset(tiny3d, "test")
    (scene,) = list(test.maps())
    assert isinstance(scene, Scene3D) and scene.meta["map_id"] == 19 and scene.n_points == 64
    for k in range(len(test)):
        it = test[k]
        assert it["cloud"].shape == (64, 6) and it["path"].shape[1] == 3
        np.testing.assert_array_equal(it["cloud"], scene.cloud)
        np.testing.assert_allclose(it["path"][0], it["start"])
        assert path_free(it["path"].astype(np.float64), scene.checker())
    batch = PathDataset.collate([test[0], test[1]])
    assert batch["cloud"].shape == (2, 64, 6) and batch["path"].shape[2] == 3
    assert "image" not in batch


def test_same_seed_same_bytes_and_resume(tiny3d, tmp_path):
    generate_dataset(tmp_path / "again", TINY3D, workers=2, progress=False)
    hashes = [s["sha256"] for s in load_manifest(tmp_path / "again")["shards"]]
    assert hashes == [s["sha256"] for s in load_manifest(tiny3d)["shards"]]
    (tmp_path / "again" / "shard_00001.npz").write_bytes(b"broken")
    generate_dataset(tmp_path / "again", TINY3D, workers=1, progress=False)
    assert [s["sha256"] for s in load_manifest(tmp_path / "again")["shards"]] == hashes


def test_summary_and_config_checks(tiny3d):
    s = summarize(tiny3d)
    assert s["world"] == "scene3d" and s["maps_per_family"] == {"boxes": 10, "walls": 10}
    with pytest.raises(ValueError, match="unknown scene families"):
        DatasetConfig(world="scene3d", families=("forest",))
    with pytest.raises(ValueError, match="world must be"):
        DatasetConfig(world="volume")
    # a 2D config prints as it always did (old datasets keep resuming)
    assert "world" not in DatasetConfig().to_dict()
    assert DatasetConfig.from_dict(TINY3D.to_dict()) == TINY3D
