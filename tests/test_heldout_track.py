"""The tracker on data its own model did not make: time-of-flight flying pixels must not carry the
followed person onto the wall behind (`core.fit.segment.mixed_pixels`, `follow_person`'s
reject_mixed / join_depth)."""
from __future__ import annotations

import numpy as np

from core.fit.segment import follow_person, mixed_pixels, segment_person
from core.io.camera import Camera

CAM = Camera.preset("kinect1").resized(320, 240)


def _scene(u0: int, rng: np.random.Generator, wall: float = 3.7, flying: float = 0.7) -> np.ndarray:
    """A (240, 320) depth image: a person-like figure (a 24 x 120 px trunk at 3.0 m with a 4 px
    wide arm out to the side at 2.95 m) in front of a wall at `wall` m, with its left edge at
    column u0, and time-of-flight flying pixels: `flying` of the pixels on either side of every
    depth edge read a depth drawn uniformly between the two surfaces."""
    z = np.full((240, 320), wall)
    z[60:180, u0:u0 + 24] = 3.0 + rng.normal(0, 0.003, (120, 24))
    z[80:84, u0 + 24:u0 + 60] = 2.95
    pad = np.pad(z, 1, mode="edge")
    near = np.minimum.reduce([pad[1:-1, 2:], pad[1:-1, :-2], pad[2:, 1:-1], pad[:-2, 1:-1], z])
    far = np.maximum.reduce([pad[1:-1, 2:], pad[1:-1, :-2], pad[2:, 1:-1], pad[:-2, 1:-1], z])
    edge = (far - near > 0.1) & (rng.random(z.shape) < flying)
    a = rng.random(z.shape)
    return np.where(edge, a * near + (1 - a) * far, z)


def test_a_flying_pixel_is_mixed_and_a_thin_limb_is_not():
    z = np.full((20, 20), 4.0)
    z[5:15, 5:8] = 3.0                  # a 3 px wide forearm in front of a wall
    z[5:15, 8] = 3.5                    # a column of mixed readings beside it
    z[2:4, 14:16] = 2.8                 # a 2 x 2 px hand with holes round it (structured light)
    z[1, 13:17] = 0.0
    z[4, 13:17] = 0.0
    m = mixed_pixels(z)
    assert m[6:14, 8].all()             # between the forearm and the wall: flagged
    assert not m[5:15, 5:8].any()       # the forearm keeps every pixel, its rim too
    assert not m[2:4, 14:16].any()      # nothing nearer beside the hand: kept
    assert not m[z == 4.0].any()        # the wall's own pixels agree with the wall


def _follow(reject: bool, frames: int = 25):
    """The person followed over `frames` frames of a figure walking right by 1 px a frame; the
    99th percentile of the followed points' depth per frame (m)."""
    rng = np.random.default_rng(0)
    depth = _scene(100, rng)
    points = CAM.unproject(depth)
    seg = segment_person(points, depth > 0, CAM, pixel=(110, 120), remove_floor=False,
                         min_height=0.5, max_floor_gap=None)
    far = []
    for i in range(1, frames):
        seg = follow_person(_scene(100 + i, rng), CAM, seg, normals=False, reject_mixed=reject, join_depth=reject)
        far.append(np.percentile(seg.points[:, 2], 99))
    return np.array(far), seg


def test_flying_pixels_do_not_carry_the_followed_person_onto_the_wall():
    far, seg = _follow(True)
    # measured: the 99th percentile stays at 3.01-3.03 m (the trunk at 3.0 m, the wall at 3.7)
    assert far.max() < 3.1
    assert seg.person_pixel_bbox[2] - seg.person_pixel_bbox[0] < 70      # the figure is 60 px wide
    # without the rejection the followed depth range grows onto the wall within a few frames
    # (measured: the 99th percentile reaches the wall's 3.7 m): the failure this guards against
    far_old, _ = _follow(False)
    assert far_old.max() > 3.5
