"""The scene distribution of the held-out evaluation and its static background, in numpy.

World frame: Blender's and the model's (metres, Z up), the floor is z = 0. A camera is a pose
(camera_from_world (4, 4), OpenCV axes: x right, y down, z forward) plus the project's `Camera`
intrinsics. The background is a floor, a wall behind the person and, in some scenes, a box (a
piece of furniture beside the person's path); its depth is computed once per scene by exact ray
intersection, and the person's ray casts are merged over it frame by frame.

Scene draws (`sample_scene`, seeded): camera 1.8-4.0 m from the centre of the person's path
(horizontally), 0.4-2.0 m high, pitched -25..+25 deg (positive: looking up), turned about the
path centre by -20..+20 deg from the clip's own front (the person keeps the heading the motion
capture recorded; `yaw` is only a small jitter of the camera's side); wall 0.8-2.0 m behind the
path, box in half of the scenes. A draw is kept only if every true joint of every frame (and the
top of the head) projects inside the image with a margin (`fits`): a camera that cuts the person
off measures the framing, not the tracker. The rejected draws are counted in the scene record;
a path too long for every draw (a run towards the camera) is seen from up to FALLBACK_DISTANCE.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

DISTANCE = (1.8, 4.0)        # m
HEIGHT = (0.4, 2.0)          # m
PITCH = (-25.0, 25.0)        # deg
YAW = (-20.0, 20.0)          # deg
WALL_BEHIND = (0.8, 2.0)     # m behind the farthest point of the path
BOX_SHARE = 0.5
MARGIN = 0.04                # share of the image width kept free at every border
MAX_DRAWS = 400
FALLBACK_DISTANCE = 5.0      # m: no farther back than this when no draw fits

LABEL_NONE, LABEL_BODY, LABEL_FLOOR, LABEL_WALL, LABEL_BOX = 0, 1, 2, 3, 4


@dataclass
class Scene:
    distance: float          # m, camera to the path centre, horizontally
    height: float            # m, camera above the floor
    pitch: float             # deg, positive looks up
    yaw: float               # deg, camera turned about the path centre (counter-clockwise)
    centre: tuple            # (x, y) m, the path centre
    wall: float              # m, wall plane's distance from the camera (horizontally, along the view)
    box: tuple | None        # (x0, y0, x1, y1, height) m, axis-aligned in the camera's ground frame
    draws: int               # draws made until this one fitted

    def to_json(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


def look(position: np.ndarray, heading: np.ndarray, pitch_deg: float) -> np.ndarray:
    """camera_from_world (4, 4) for a camera at `position` (3,) looking along the horizontal
    `heading` (2,) tilted up by `pitch_deg`."""
    g = np.array([heading[0], heading[1], 0.0]) / math.hypot(*heading)
    p = math.radians(pitch_deg)
    f = math.cos(p) * g + math.sin(p) * np.array([0.0, 0.0, 1.0])
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    down = np.cross(f, r)
    T = np.eye(4)
    T[:3, :3] = np.stack([r, down, f])
    T[:3, 3] = -T[:3, :3] @ np.asarray(position, dtype=np.float64)
    return T


def camera_pose(scene: Scene) -> np.ndarray:
    """camera_from_world (4, 4) of a scene: the camera on the clip's front side (-Y of the path
    centre), turned by `yaw`."""
    a = math.radians(scene.yaw)
    back = np.array([math.sin(a), -math.cos(a)])          # from the centre towards the camera
    c = np.asarray(scene.centre, dtype=np.float64)
    pos = np.array([*(c + scene.distance * back), scene.height])
    return look(pos, -back, scene.pitch)


def project(T: np.ndarray, camera, points: np.ndarray) -> np.ndarray:
    """(N, 3) world points -> (N, 3) columns u, v (pixels) and z (m, camera depth)."""
    pc = points @ T[:3, :3].T + T[:3, 3]
    z = pc[:, 2]
    zs = np.where(z > 1e-6, z, 1e-6)
    return np.column_stack([camera.fx * pc[:, 0] / zs + camera.cx, camera.fy * pc[:, 1] / zs + camera.cy, z])


def fits(T: np.ndarray, camera, points: np.ndarray, margin: float = MARGIN) -> bool:
    """True when all (N, 3) world points are in front of the camera and inside the image with
    `margin` (a share of the width) free at every border."""
    uvz = project(T, camera, points)
    m = margin * camera.width
    return bool(np.all(uvz[:, 2] > 0.3) and np.all(uvz[:, 0] >= m) and np.all(uvz[:, 0] <= camera.width - 1 - m)
                and np.all(uvz[:, 1] >= m) and np.all(uvz[:, 1] <= camera.height - 1 - m))


def sample_scene(rng: np.random.Generator, camera, points: np.ndarray) -> Scene:
    """A scene whose camera sees every (N, 3) world point (the true joints of all frames and the
    head tops); draws until one fits, at most MAX_DRAWS. When none fits (a long run towards the
    camera), the last draw is moved back until it fits, but no farther than FALLBACK_DISTANCE:
    then some frames are partly out of view (the record's `draws` is MAX_DRAWS and its distance
    shows it; bench_heldout.py tracks the longest run of frames in view)."""
    centre = points[:, :2].mean(axis=0)
    for k in range(1, MAX_DRAWS + 1):
        s = Scene(distance=float(rng.uniform(*DISTANCE)), height=float(rng.uniform(*HEIGHT)),
                  pitch=float(rng.uniform(*PITCH)), yaw=float(rng.uniform(*YAW)),
                  centre=(float(centre[0]), float(centre[1])), wall=0.0, box=None, draws=k)
        if fits(camera_pose(s), camera, points):
            break
    else:
        while not fits(camera_pose(s), camera, points) and s.distance < FALLBACK_DISTANCE:
            s.distance = min(s.distance + 0.1, FALLBACK_DISTANCE)
    # the path's far end along the view, in the camera's ground frame
    origin, _, fwd = ground_frame(s)
    along = (points[:, :2] - origin) @ fwd
    s.wall = float(along.max() + rng.uniform(*WALL_BEHIND))
    if rng.random() < BOX_SHARE:
        s.box = _place_box(rng, s, points)
    return s


def ground_frame(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(origin (2,), right (2,), forward (2,)): the camera's foot point on the floor and its
    horizontal right and viewing directions."""
    a = math.radians(scene.yaw)
    back = np.array([math.sin(a), -math.cos(a)])
    origin = np.asarray(scene.centre) + scene.distance * back
    fwd = -back
    right = np.array([fwd[1], -fwd[0]])
    return origin, right, fwd


def _place_box(rng: np.random.Generator, scene: Scene, points: np.ndarray) -> tuple:
    """A box 0.4-0.8 m wide and deep, 0.4-0.9 m high, beside the path (0.4-0.8 m clear of it,
    on a random side), between the path centre and the wall."""
    origin, right, fwd = ground_frame(scene)
    rel = points[:, :2] - origin
    x, y = rel @ right, rel @ fwd
    w, d, h = rng.uniform(0.4, 0.8), rng.uniform(0.4, 0.8), rng.uniform(0.4, 0.9)
    gap = rng.uniform(0.4, 0.8)
    if rng.random() < 0.5:
        x0 = x.max() + gap
    else:
        x0 = x.min() - gap - w
    y0 = rng.uniform(y.min(), max(y.min(), scene.wall - d - 0.1))
    return (float(x0), float(y0), float(x0 + w), float(y0 + d), float(h))


def background(scene: Scene, T: np.ndarray, camera) -> tuple[np.ndarray, np.ndarray]:
    """(depth (H, W) m, labels (H, W) uint8) of the floor, the wall and the box, by exact ray
    intersection; 0 / LABEL_NONE where a ray hits nothing."""
    H, W = camera.height, camera.width
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    d_cam = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], axis=-1)
    R = T[:3, :3]
    C = -R.T @ T[:3, 3]
    d = d_cam @ R                                            # world directions, camera z = 1
    best = np.full((H, W), np.inf)
    label = np.zeros((H, W), np.uint8)

    def take(t, lab):
        nonlocal best
        hit = (t > 1e-6) & (t < best)
        best = np.where(hit, t, best)
        label[hit] = lab

    with np.errstate(divide="ignore", invalid="ignore"):
        take(-C[2] / d[..., 2], LABEL_FLOOR)                 # z = 0
        origin, right, fwd = ground_frame(scene)
        n = np.array([fwd[0], fwd[1], 0.0])                  # wall: (p - origin) . fwd = wall
        t_wall = (scene.wall - (C[:2] - origin) @ fwd) / (d @ n)
        take(t_wall, LABEL_WALL)
        if scene.box is not None:
            x0, y0, x1, y1, h = scene.box
            # slab test in the ground frame (right, fwd, up)
            o = np.array([(C[:2] - origin) @ right, (C[:2] - origin) @ fwd, C[2]])
            dl = np.stack([d[..., :2] @ right, d[..., :2] @ fwd, d[..., 2]], axis=-1)
            lo, hi = np.array([x0, y0, 0.0]), np.array([x1, y1, h])
            ta, tb = (lo - o) / dl, (hi - o) / dl
            tmin = np.nanmax(np.minimum(ta, tb), axis=-1)
            tmax = np.nanmin(np.maximum(ta, tb), axis=-1)
            t_box = np.where(tmax >= np.maximum(tmin, 0.0), tmin, np.inf)
            take(t_box, LABEL_BOX)
    depth = np.where(np.isfinite(best), best, 0.0)          # t along d, whose camera z is 1
    return depth, label
