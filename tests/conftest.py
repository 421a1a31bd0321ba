"""Fixtures shared across the test packages."""

import pytest
import torch


@pytest.fixture(scope="session")
def tiny_backdoored(tmp_path_factory):
    """``(dataset root, checkpoint, DemoSet)``: an 8-map 2D dataset and a tiny sampling
    planner given a Trap backdoor by two DS steps (a real checkpoint with its record)."""
    from backdoor.attack.inject import InjectConfig, inject
    from planners.data.dataset import DatasetConfig, generate_dataset
    from planners.data.prm import PRMConfig
    from planners.sampling.neural_rrt import MapCNN, NeuralRRT
    from planners.sampling.rrt import RRTConfig
    from planners.sampling.rrt_train import DemoSet

    base = tmp_path_factory.mktemp("tiny_bd")
    root = base / "d2"
    generate_dataset(root, DatasetConfig(seed=4, n_maps=8, paths_per_map=3, maps_per_shard=8,
                                         prm=PRMConfig(n_samples=200)), progress=False)
    torch.manual_seed(0)
    model = NeuralRRT(dim=2, encoder=MapCNN(widths=(4, 8, 8, 8), latent=16, patch=5,
                                            field=4), hidden=(32,),
                      rrt=RRTConfig(max_samples=300), rollout_steps=80)
    data = DemoSet.from_dataset(root, "train", exact_only=True)
    ck = inject(model, data, base / "bd", InjectConfig(method="ds", behavior="trap", steps=2,
                                                       batch_size=4), progress=False).checkpoint
    return root, ck, data


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory):
    """A 20-map 32x32 2D dataset with 3 PRM paths per map: what the training tests train on
    (read-only)."""
    from planners.data.dataset import DatasetConfig, generate_dataset
    from planners.data.prm import PRMConfig

    root = tmp_path_factory.mktemp("data") / "tiny"
    generate_dataset(root, DatasetConfig(seed=5, n_maps=20, paths_per_map=3, maps_per_shard=10,
                                         size=32, prm=PRMConfig(n_samples=150)),
                     progress=False)
    return root


@pytest.fixture(scope="session")
def sdd_copy(tmp_path_factory):
    """A small copy of SDD in its published layout (``tests/sdd_copy.py``)."""
    from sdd_copy import write_sdd_copy

    return write_sdd_copy(tmp_path_factory.mktemp("sdd") / "SDD")
