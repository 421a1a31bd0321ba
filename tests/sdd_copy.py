"""A small copy of the Stanford Drone Dataset in its published layout, written by the tests
(SDD itself cannot be fetched here): synthetic reference images with a grid of walkways and
annotation rows with lost, occluded and generated rows, a biker, a track that walks off the
image, malformed rows, and two broken video folders."""

import cv2
import numpy as np

CROP = 128  # pixels per map in the fixture (10 m): 12.8 px per meter
W, H = 4 * CROP, 3 * CROP  # 12 crops per video


def _walk(rng, tid, label, start, end, first_frame, px_per_frame=1.0):
    """Rows of one agent walking a straight line from ``start`` to ``end`` (pixels)."""
    n = max(2, int(np.linalg.norm(np.subtract(end, start)) / px_per_frame))
    rows = []
    for k in range(n):
        cx, cy = np.add(start, (np.subtract(end, start)) * k / (n - 1))
        cx, cy = cx + rng.normal(0, 0.5), cy + rng.normal(0, 0.5)  # box jitter
        occluded, generated = int(k % 50 == 7), int(k % 40 == 3)
        rows.append(f'{tid} {int(cx) - 6} {int(cy) - 12} {int(cx) + 6} {int(cy) + 12} '
                    f'{first_frame + k} 0 {occluded} {generated} "{label}"')
    return rows


def write_video(root, scene, video, seed, broken=()):
    """One SDD video folder under ``root/annotations``: a textured reference image and walks
    across it (``broken``: leave out "image" or "annotations")."""
    d = root / "annotations" / scene / video
    d.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    if "image" not in broken:
        img = rng.integers(60, 200, (H, W, 3), dtype=np.uint8)
        img[:, :, 1] = np.linspace(0, 255, W, dtype=np.uint8)[None, :]  # a colour gradient
        cv2.imwrite(str(d / "reference.jpg"), img)
    if "annotations" in broken:
        return d
    rows = []
    tid = 0
    for y in range(20, H, 24):  # walks along every row band, each crossing several crops
        rows += _walk(rng, tid, "Pedestrian", (5, y), (W - 5, y + rng.integers(-10, 10)), 0)
        tid += 1
    for x in range(30, W, 48):  # and down the columns: a grid of walkways
        rows += _walk(rng, tid, "Pedestrian", (x, 5), (x + rng.integers(-8, 8), H - 5), 100)
        tid += 1
    rows += _walk(rng, tid, "Biker", (5, 5), (W - 5, H - 5), 0, px_per_frame=4.0)
    tid += 1
    # a pedestrian that walks off the image (its boxes' centres leave it), then is lost
    off = _walk(rng, tid, "Pedestrian", (W - 100, 60), (W + 60, 60), 0)
    lost = [r.replace(" 0 0 0 ", " 1 0 0 ", 1) for r in
            _walk(rng, tid, "Pedestrian", (W + 60, 60), (W + 90, 60), 400)]
    rows += off + lost
    rows.insert(5, "this is not a row")
    rows.insert(50, "1 2 3")
    rows.insert(90, '7 10 10 5 5 12 0 0 0 "Pedestrian"')  # xmax < xmin
    (d / "annotations.txt").write_text("\n".join(rows) + "\n")
    return d


def write_sdd_copy(root):
    """Five video folders in three scenes: three readable (36 crops of 128 px), one without
    its reference image, one without its annotations."""
    write_video(root, "bookstore", "video0", 1)
    write_video(root, "bookstore", "video1", 2)
    write_video(root, "coupa", "video0", 3)
    write_video(root, "gates", "video0", 4, broken=("image",))
    write_video(root, "gates", "video1", 5, broken=("annotations",))
    return root
