"""Triggers: pattern geometry, exact insertion, torch batches and gradients, records."""

import json

import numpy as np
import pytest
import torch

from backdoor.triggers.image import DEFAULT_TRIGGER, TRIGGER_KINDS, Trigger, insert, make_trigger
from planners.worlds.maps import Map2D

SHAPE = (16, 16)


def _footprint(kind, size):
    pattern, mask = make_trigger(kind, size, (2, 3), SHAPE)
    inside = mask == 0
    return pattern, mask, inside


@pytest.mark.parametrize(
    "kind,size,count",
    [
        ("square", 1, 1),
        ("square", 3, 9),
        ("square", 4, 16),
        ("circle", 1, 1),
        ("circle", 2, 4),
        ("circle", 3, 9),
        ("circle", 4, 12),
        ("circle", 5, 21),
        ("triangle", 1, 1),
        ("triangle", 2, 2),
        ("triangle", 3, 5),
        ("triangle", 4, 8),
        ("triangle", 5, 13),
    ],
)
def test_cell_count_and_bounding_box(kind, size, count):
    pattern, mask, inside = _footprint(kind, size)
    assert inside.sum() == count
    rows, cols = np.nonzero(inside)
    assert rows.min() >= 2 and rows.max() <= 2 + size - 1
    assert cols.min() >= 3 and cols.max() <= 3 + size - 1
    # every pattern touches the bottom row of its box (the triangle's base, the circle's edge)
    assert rows.max() == 2 + size - 1
    assert pattern.dtype == np.uint8 and pattern.shape == (*SHAPE, 3)
    assert mask.dtype == np.float32 and mask.shape == SHAPE
    assert set(np.unique(mask)) <= {0.0, 1.0}


def test_triangle_shape_rows():
    _, _, inside = _footprint("triangle", 5)
    box = inside[2:7, 3:8].astype(int)
    np.testing.assert_array_equal(box.sum(axis=1), [1, 1, 3, 3, 5])
    np.testing.assert_array_equal(box, box[:, ::-1])  # isosceles: mirror-symmetric
    assert box[0, 2] == 1  # apex at the top middle


@pytest.mark.parametrize("kind", TRIGGER_KINDS)
def test_mask_zero_exactly_where_pattern_nonzero(kind):
    pattern, mask = make_trigger(kind, 5, (4, 4), (12, 12, 3), color=(200, 10, 0))
    np.testing.assert_array_equal(mask == 0, pattern.any(axis=2))
    np.testing.assert_array_equal(pattern[mask == 0], np.tile([200, 10, 0], ((mask == 0).sum(), 1)))


def _image(rng, shape=SHAPE):
    return rng.integers(0, 256, size=(*shape, 3), dtype=np.uint8)


def test_insert_numpy_exact_formula_and_outside_untouched():
    rng = np.random.default_rng(0)
    img = _image(rng)
    pattern, mask = make_trigger("circle", 4, (10, 1), SHAPE)
    out = insert(img, pattern, mask)
    assert out.dtype == np.uint8
    manual = mask[..., None] * img.astype(np.float64) + (1 - mask[..., None]) * pattern
    np.testing.assert_array_equal(out, manual.astype(np.uint8))
    np.testing.assert_array_equal(out[mask == 1], img[mask == 1])
    np.testing.assert_array_equal(out[mask == 0], pattern[mask == 0])
    assert not np.shares_memory(out, img)


def test_insert_numpy_soft_mask_rounds():
    img = np.full((4, 4, 3), 100, np.uint8)
    pattern = np.full((4, 4, 3), 201, np.uint8)
    mask = np.full((4, 4), 0.5, np.float32)
    out = insert(img, pattern, mask)
    assert out.dtype == np.uint8
    assert np.all(out == 150)  # 150.5 rounds to even


@pytest.mark.parametrize("layout", ["chw", "hwc"])
def test_torch_batch_matches_numpy_per_sample(layout):
    rng = np.random.default_rng(1)
    imgs = np.stack([_image(rng) for _ in range(3)])
    pattern, mask = make_trigger("triangle", 5, (1, 9), SHAPE)
    batch = torch.as_tensor(imgs, dtype=torch.float64)
    if layout == "chw":
        batch = batch.permute(0, 3, 1, 2)
    out = insert(batch, pattern, mask)
    assert out.dtype == torch.float64 and out.shape == batch.shape
    if layout == "chw":
        out = out.permute(0, 2, 3, 1)
    for b in range(3):
        np.testing.assert_array_equal(out[b].numpy(), insert(imgs[b], pattern, mask))


def test_torch_per_sample_masks_and_scale():
    rng = np.random.default_rng(2)
    imgs = torch.as_tensor(np.stack([_image(rng) for _ in range(2)])).permute(0, 3, 1, 2) / 255.0
    t1, t2 = Trigger("square", 2, (0, 0)), Trigger("circle", 3, (10, 10))
    (p1, m1), (p2, m2) = t1.make(SHAPE), t2.make(SHAPE)
    out = insert(imgs, np.stack([p1, p2]), np.stack([m1, m2]), scale=1 / 255)
    assert out.dtype == torch.float32
    ref0 = insert(imgs[:1], p1, m1, scale=1 / 255)
    ref1 = insert(imgs[1:], p2, m2, scale=1 / 255)
    torch.testing.assert_close(out, torch.cat([ref0, ref1]))
    assert torch.allclose(out[0, :, 0, 0], torch.tensor([1.0, 0.0, 0.0]))


def test_gradient_flows_to_pattern_and_mask():
    img = torch.rand(2, 3, 8, 8, dtype=torch.float64)
    pattern = torch.rand(8, 8, 3, dtype=torch.float64, requires_grad=True)
    mask = torch.rand(8, 8, dtype=torch.float64, requires_grad=True)
    out = insert(img, pattern, mask)
    out.sum().backward()
    assert pattern.grad is not None and mask.grad is not None
    # d/dΔ of sum = B * (1 - m), broadcast over channels
    torch.testing.assert_close(pattern.grad, 2 * (1 - mask.detach())[..., None].expand(8, 8, 3))
    expected_m = (img - pattern.detach().permute(2, 0, 1)).sum(dim=(0, 1))
    torch.testing.assert_close(mask.grad, expected_m)
    assert torch.autograd.gradcheck(
        lambda p, m: insert(img, p, m),
        (pattern.detach().requires_grad_(), mask.detach().requires_grad_()),
    )


def test_shape_mismatch_errors():
    img = np.zeros((8, 8, 3), np.uint8)
    pattern, mask = make_trigger("square", 2, (0, 0), (8, 8))
    with pytest.raises(ValueError, match="pattern shape"):
        insert(img, pattern[:7], mask)
    with pytest.raises(ValueError, match="mask shape"):
        insert(img, pattern, mask[:, :7])
    with pytest.raises(ValueError, match="3-channel"):
        insert(torch.zeros(2, 4, 8, 8), pattern, mask)
    with pytest.raises(ValueError, match="mask shape"):
        insert(torch.zeros(2, 3, 8, 8), pattern, np.stack([mask] * 3))
    with pytest.raises(TypeError, match="torch"):
        insert(img, torch.as_tensor(pattern), mask)


def test_make_trigger_errors():
    with pytest.raises(ValueError, match="square, circle, triangle"):
        make_trigger("star", 3, (0, 0), SHAPE)
    with pytest.raises(ValueError, match="at least 1"):
        make_trigger("square", 0, (0, 0), SHAPE)
    with pytest.raises(ValueError, match=r"1 cell\(s\) past the bottom edge"):
        make_trigger("square", 3, (14, 0), SHAPE)
    with pytest.raises(ValueError, match=r"2 cell\(s\) past the right edge"):
        make_trigger("square", 3, (0, 15), SHAPE)
    with pytest.raises(ValueError, match="top edge"):
        make_trigger("circle", 3, (-1, 0), SHAPE)
    with pytest.raises(ValueError, match="left edge"):
        make_trigger("circle", 3, (0, -2), SHAPE)
    for bad in [(255, 0), (256, 0, 0), (-1, 0, 0), (1.5, 0, 0), "red"]:
        with pytest.raises(ValueError, match="color"):
            make_trigger("square", 3, (0, 0), SHAPE, color=bad)
    with pytest.raises(ValueError, match="map shape"):
        make_trigger("square", 3, (0, 0), (16,))


def test_trigger_record_round_trip():
    t = Trigger("triangle", 4, (3, 5), (0, 255, 0))
    d = json.loads(json.dumps(t.to_dict()))
    assert Trigger.from_dict(d) == t
    assert Trigger.from_dict({"kind": "square", "size": 2, "at": [1, 1]}).color == (255, 0, 0)
    with pytest.raises(ValueError, match="missing keys"):
        Trigger.from_dict({"kind": "square", "size": 2})
    with pytest.raises(ValueError, match="unknown keys"):
        Trigger.from_dict({**d, "shape": 1})
    with pytest.raises(ValueError, match="unknown trigger kind"):
        Trigger("blob", 3, (0, 0))


def test_trigger_cells_apply_and_world():
    m = Map2D.from_occupancy(np.zeros((64, 64), bool))
    t = Trigger("circle", 4, (10, 20))
    rows, cols = t.cells()
    pattern, mask = t.make(m.shape)
    np.testing.assert_array_equal(np.argwhere(mask == 0), np.stack([rows, cols], axis=1))
    out = t.apply(m.image)
    np.testing.assert_array_equal(out, insert(m.image, pattern, mask))
    res = m.resolution
    np.testing.assert_allclose(t.world_center(m), [(20 + 2) * res, 64 * res - (10 + 2) * res])
    assert t.world_size(m) == pytest.approx(4 * res)
    xy = t.world_cells(m)
    np.testing.assert_allclose(xy.mean(axis=0), t.world_center(m))  # symmetric pattern
    with pytest.raises(ValueError, match="does not fit"):
        Trigger("square", 3, (63, 0)).world_center(m)
    batch = torch.as_tensor(np.stack([m.image] * 2)).permute(0, 3, 1, 2).float()
    np.testing.assert_array_equal(t.apply(batch)[0].permute(1, 2, 0).numpy(), out)


def test_default_trigger_fits_64():
    assert DEFAULT_TRIGGER.fits((64, 64))
    assert DEFAULT_TRIGGER.kind == "square" and DEFAULT_TRIGGER.size == 3
    pattern, mask = DEFAULT_TRIGGER.make((64, 64))
    assert (mask == 0).sum() == 9
    assert np.all(pattern[mask == 0] == [255, 0, 0])
    r, c = DEFAULT_TRIGGER.at
    assert r >= 32 and c >= 32  # bottom-right quadrant
