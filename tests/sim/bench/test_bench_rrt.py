"""`npb train --planner neural-rrt` and the sampling-planner benchmark, end to end (tiny)."""

import json

from planners.data.dataset import DatasetConfig, generate_dataset
from planners.data.prm import PRMConfig
from sim.bench.samplers import run_bench
from sim.cli.main import main


def test_cli_trains_a_neural_rrt_then_the_benchmark_compares_it(tmp_path, capsys):
    data = tmp_path / "ds"
    generate_dataset(data, DatasetConfig(seed=1, n_maps=20, paths_per_map=2, maps_per_shard=10,
                                         prm=PRMConfig(n_samples=200)), progress=False)
    ck = tmp_path / "ck"
    argv = ["train", "--planner", "neural-rrt", "--data", str(data), "--out", str(ck),
            "--epochs", "1", "--batch-size", "16", "--latent", "16", "--plan-eval", "2",
            "--quiet"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["finished"] and out["epochs"] == 1
    cfg = json.loads((ck / "config.json").read_text())
    assert cfg["planner"] == "neural-rrt" and cfg["dim"] == 2
    assert main(argv) == 0  # a finished run returns at once
    res = run_bench(data, None, ck, None, tmp_path / "res", problems=2, max_samples=300)
    rows = res["worlds"]["2d"]["rows"]
    assert [r["planner"].split()[0] for r in rows] == ["neural-rrt", "uniform-rrt",
                                                        "uniform-rrt", "uniform-rrt",
                                                        "rrt-connect"]
    assert all(r["problems"] == 2 for r in rows)
    saved = json.loads((tmp_path / "res" / "neural_rrt.json").read_text())
    assert saved["machine"]["cores"] >= 1
    assert (tmp_path / "res" / "neural_rrt.md").read_text().startswith("# Neural RRT")
