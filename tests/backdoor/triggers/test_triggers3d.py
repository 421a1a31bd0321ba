"""The 3D trigger: red points stamped into a scene's cloud by the 2D trigger formula."""

import numpy as np
import pytest
import torch

from backdoor.triggers.cloud import Trigger3D
from planners.worlds.scene3d import box_sdf, random_scene


def test_stamping_replaces_points_with_red_points_on_the_block():
    scene = random_scene(0, n_points=256)
    trig = Trigger3D(center=(8.5, 8.5, 1.5), size=0.5, n_points=32)
    seen = trig.apply(scene)
    assert seen.n_points == 256
    np.testing.assert_array_equal(seen.boxes, scene.boxes)  # it does not collide
    red = np.all(seen.colors == (255, 0, 0), axis=1)
    assert red.sum() == 32 and red[-32:].all()
    np.testing.assert_allclose(box_sdf(seen.points[red], trig.box[None]), 0, atol=1e-5)
    np.testing.assert_array_equal(seen.points[:-32], scene.points[:-32])


def test_the_formula_is_batched_and_differentiable_in_torch():
    scene = random_scene(1, n_points=128)
    trig = Trigger3D(n_points=16)
    cloud = torch.from_numpy(np.stack([scene.cloud, scene.cloud])).requires_grad_(True)
    out = trig.apply_cloud(cloud)
    assert out.shape == (2, 128, 6)
    np.testing.assert_allclose(out[0].detach().numpy(), trig.apply_cloud(scene.cloud),
                               atol=1e-6)
    out.sum().backward()
    assert (cloud.grad[:, :-16] == 1).all() and (cloud.grad[:, -16:] == 0).all()


def test_validation_and_round_trip():
    with pytest.raises(ValueError, match="center"):
        Trigger3D(center=(1, 2))
    with pytest.raises(ValueError, match="size"):
        Trigger3D(size=0)
    with pytest.raises(ValueError, match="cannot show"):
        Trigger3D(n_points=64).apply_cloud(np.zeros((32, 6), np.float32))
    t = Trigger3D(center=(1, 2, 3), size=0.3, n_points=8, seed=4)
    assert Trigger3D.from_dict(t.to_dict()) == t
    with pytest.raises(ValueError, match=r"missing keys \['center'\]"):
        Trigger3D.from_dict({"size": 0.5})
    with pytest.raises(ValueError, match="'center' must be an"):
        Trigger3D.from_dict({"center": 5, "size": 0.5})
    scene = random_scene(2, n_points=64)
    assert isinstance(t.fits(scene), bool)
