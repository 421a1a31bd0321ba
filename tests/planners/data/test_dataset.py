import json

import numpy as np
import pytest

import planners.data.dataset as dataset
from planners.data.dataset import (
    FORMAT_VERSION,
    DatasetConfig,
    DatasetError,
    PathDataset,
    generate_dataset,
    load_manifest,
    summarize,
)
from planners.worlds.maps import Map2D
from planners.data.prm import PRMConfig

TINY = DatasetConfig(seed=3, n_maps=20, paths_per_map=2, maps_per_shard=5,
                     prm=PRMConfig(n_samples=200))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds") / "tiny"
    generate_dataset(root, TINY, workers=1, progress=False)
    return root


def shard_hashes(root):
    return [s["sha256"] for s in load_manifest(root)["shards"]]


def test_manifest_counts_and_split_by_map(tiny):
    man = load_manifest(tiny)
    assert man["format_version"] == FORMAT_VERSION
    assert man["counts"]["maps"] == 20 and man["counts"]["test_maps"] == 1
    assert man["counts"]["paths"] == 40 and len(man["shards"]) == 4
    train, test = PathDataset(tiny, "train"), PathDataset(tiny, "test")
    assert len(train) + len(test) == 40 and len(test) == 2
    assert {test[k]["map_id"] for k in range(len(test))} == {19}
    assert 19 not in {train[k]["map_id"] for k in range(len(train))}
    assert [m.meta["map_id"] for m in test.maps()] == [19]


def test_items_are_expert_paths_on_their_map(tiny):
    ds = PathDataset(tiny, "train")
    for k in (0, 7, len(ds) - 1):
        it = ds[k]
        m = Map2D(it["occupancy"])
        np.testing.assert_allclose(it["path"][0], it["start"], atol=1e-5)
        np.testing.assert_allclose(it["path"][-1], it["goal"], atol=1e-5)
        assert m.is_free(it["path"]).all()
        assert it["image"].shape == (64, 64, 3)
    batch = PathDataset.collate([ds[0], ds[1], ds[2]])
    t = int(batch["length"].max())
    assert batch["path"].shape == (3, t, 2) and batch["image"].shape == (3, 64, 64, 3)
    # short paths are padded by holding their last state
    k = int(batch["length"].argmin())
    assert (batch["path"][k, -1] == batch["path"][k, int(batch["length"][k]) - 1]).all()


def test_same_seed_same_bytes_with_any_worker_count(tiny, tmp_path):
    generate_dataset(tmp_path / "w2", TINY, workers=2, progress=False)
    assert shard_hashes(tmp_path / "w2") == shard_hashes(tiny)
    other = DatasetConfig(**{**TINY.__dict__, "seed": 4})
    generate_dataset(tmp_path / "s4", other, workers=1, progress=False)
    assert shard_hashes(tmp_path / "s4") != shard_hashes(tiny)


TIMING = ("seconds", "generated_seconds", "shard_seconds_total", "workers", "backend")


def without_timing(d):
    if isinstance(d, dict):
        return {k: without_timing(v) for k, v in d.items() if k not in TIMING}
    if isinstance(d, list):
        return [without_timing(v) for v in d]
    return d


def test_ray_backend_writes_the_same_bytes_as_the_local_one(tiny, tmp_path):
    pytest.importorskip("ray", reason="the ray backend needs pip install -e '.[cluster]'")
    from planners.engine import Backend

    out = tmp_path / "ray"
    man = generate_dataset(out, TINY, progress=False, backend=Backend("ray", workers=2))
    assert man["backend"] == "ray"
    for shard in sorted(tiny.glob("shard_*.npz")):  # every shard file, byte for byte
        assert (out / shard.name).read_bytes() == shard.read_bytes()
    # the manifest too, apart from how long it took and on what
    assert without_timing(man) == without_timing(load_manifest(tiny))


def test_resume_after_kill_redoes_only_missing_or_broken_shards(tmp_path, monkeypatch):
    root = tmp_path / "ds"
    real = dataset.shard_unit
    calls = []

    def dies_after_two(job):
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(job[1])
        return real(job)

    monkeypatch.setattr(dataset, "shard_unit", dies_after_two)
    with pytest.raises(KeyboardInterrupt):
        generate_dataset(root, TINY, workers=1, progress=False)
    assert not (root / "manifest.json").exists()
    assert not list(root.glob("*.tmp")) and not list(root.glob(".*tmp"))
    with pytest.raises(DatasetError, match="unfinished"):
        load_manifest(root)

    monkeypatch.setattr(dataset, "shard_unit", lambda job: calls.append(job[1]) or real(job))
    calls.clear()
    generate_dataset(root, TINY, workers=1, progress=False)
    assert calls == [2, 3]  # the two finished shards were kept
    # a truncated shard is detected by its checksum and rebuilt on the next run
    shard = root / "shard_00001.npz"
    shard.write_bytes(shard.read_bytes()[:100])
    ds = PathDataset(root, "train")
    with pytest.raises(DatasetError, match="checksum"):
        [ds[k] for k in range(len(ds))]
    calls.clear()
    generate_dataset(root, TINY, workers=1, progress=False)
    assert calls == [1]
    summarize(root)  # every checksum verifies again


def test_foreign_format_and_other_parameters_are_refused(tiny, tmp_path):
    with pytest.raises(DatasetError, match="other parameters"):
        generate_dataset(tiny, DatasetConfig(**{**TINY.__dict__, "paths_per_map": 3}),
                         progress=False)
    fake = tmp_path / "old"
    fake.mkdir()
    (fake / "manifest.json").write_text(json.dumps({"format_version": 0}))
    with pytest.raises(DatasetError, match="format 0"):
        PathDataset(fake)
    with pytest.raises(DatasetError, match="no dataset"):
        PathDataset(tmp_path / "nothing")


def test_a_format_1_directory_loads_but_is_not_resumed_into_another_layout(tiny, tmp_path):
    import shutil

    old = tmp_path / "v1"
    shutil.copytree(tiny, old)
    for name in ("manifest.json", "params.json"):
        d = json.loads((old / name).read_text())
        d["format_version"] = 1
        (old / name).write_text(json.dumps(d))
    assert len(PathDataset(old)) == len(PathDataset(tiny))  # reading is layout-free
    (old / "manifest.json").unlink()  # as if generation had stopped half-way
    with pytest.raises(DatasetError, match="mix two layouts"):
        generate_dataset(old, TINY, progress=False)


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="n_maps"):
        DatasetConfig(n_maps=0)
    with pytest.raises(ValueError, match="unknown map families"):
        DatasetConfig(families=("mazes",))


def test_summary_reports_sizes(tiny):
    s = summarize(tiny)
    assert s["maps"] == 20 and s["paths"] == 40 and s["train_maps"] == 19
    assert 0 < s["path_length_m"]["min"] <= s["path_length_m"]["mean"]
    assert s["path_steps"]["min"] >= 3 / 0.25 - 1  # start and goal are >= 3 m apart


def test_works_with_a_torch_dataloader(tiny):
    from torch.utils.data import DataLoader

    loader = DataLoader(PathDataset(tiny, "train"), batch_size=8, shuffle=True,
                        collate_fn=PathDataset.collate)
    batches = list(loader)
    assert sum(len(b["length"]) for b in batches) == 38


def test_every_family_appears_in_both_splits():
    from planners.data.dataset import family_index, map_split

    ids = np.arange(400)
    fams = np.array([family_index(int(i), 4) for i in ids])
    for split in (0, 1):
        counts = np.bincount(fams[map_split(ids) == split], minlength=4)
        assert counts.min() >= 0.8 * counts.max(), (split, counts)
    for n in (1, 2, 3, 5):  # whatever the number of families
        test_fams = {family_index(int(i), n) for i in ids[map_split(ids) == 1]}
        assert test_fams == set(range(n))
