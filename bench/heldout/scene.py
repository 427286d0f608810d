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

The "wide" scene set (`SCENE_SETS`; `sample_extras`, drawn from a stream of its own so the
default set's draws stay as they were) adds, on top of the above: the person's heading over the
whole circle (the motion turned about the vertical through its first root position), in
TURN_SHARE of the scenes a slow extra turn during the clip (up to TURN_MAX deg per 150 frames,
added linearly: the path bends with it), in OTHER_SHARE of the scenes a second, static person
(another MakeHuman body in a frame of another clip: beside the path, behind it, or in front of
it off to one side, where it hides part of the tracked person at times; `place_other`), and
multipath for the time-of-flight noise (`corner_distance`, used by `noise.tof`).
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

LABEL_NONE, LABEL_BODY, LABEL_FLOOR, LABEL_WALL, LABEL_BOX, LABEL_OTHER = 0, 1, 2, 3, 4, 5

SCENE_SETS = ("default", "wide")
TURN_SHARE = 0.5             # share of the wide scenes in which the person turns during the clip
TURN_MAX = 90.0              # deg per 150 frames, either way
OTHER_SHARE = 0.5            # share of the wide scenes with a second person
OTHER_PLACES = ("beside", "behind", "front")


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


@dataclass
class Extras:
    """The wide set's additions to a scene (see the module docstring)."""
    heading: float           # deg, the motion turned counter-clockwise about the vertical
    turn: float              # deg, the extra turn over the whole clip (0: none)
    other: dict | None       # second person: clip, frame_u (its frame, a share of the clip's
    #                          used frames), place, heading (deg), gap and lateral (shares of
    #                          their ranges, `place_other`), body_seed; None: alone
    multipath: bool          # time-of-flight multipath near the floor

    def to_json(self) -> dict:
        return asdict(self)


def sample_extras(rng: np.random.Generator, n_frames: int, clip: str, clips) -> Extras:
    """The wide set's draws for a clip of `n_frames` frames; the second person's clip is one of
    `clips` other than `clip` (its frame is drawn later, `other["frame_u"]` in [0, 1))."""
    heading = float(rng.uniform(0.0, 360.0))
    turn = float(rng.uniform(-TURN_MAX, TURN_MAX) * n_frames / 150.0) if rng.random() < TURN_SHARE else 0.0
    other = None
    if rng.random() < OTHER_SHARE:
        pool = [c for c in clips if c != clip]
        other = {"clip": str(pool[int(rng.integers(len(pool)))]), "frame_u": float(rng.random()),
                 "place": OTHER_PLACES[int(rng.integers(len(OTHER_PLACES)))],
                 "heading": float(rng.uniform(0.0, 360.0)), "gap": float(rng.random()),
                 "lateral": float(rng.random()), "body_seed": int(rng.integers(2 ** 31))}
    return Extras(heading=heading, turn=turn, other=other, multipath=True)


def turn_yaws(extras: Extras, n_frames: int) -> np.ndarray:
    """(F,) rad: the yaw added to each frame, heading + turn * i / (F - 1)."""
    t = np.linspace(0.0, 1.0, n_frames) if n_frames > 1 else np.zeros(1)
    return np.radians(extras.heading + extras.turn * t)


def turn_path(root_path: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """(F, 3) root positions of a motion turned by (F,) yaws: the first stays, each horizontal
    step is turned by its frame's yaw (so a walk bends as the person turns); heights kept."""
    c, s = np.cos(yaws), np.sin(yaws)
    step = np.diff(root_path[:, :2], axis=0)
    rot = np.column_stack([c[1:] * step[:, 0] - s[1:] * step[:, 1], s[1:] * step[:, 0] + c[1:] * step[:, 1]])
    out = root_path.copy()
    out[1:, :2] = root_path[0, :2] + np.cumsum(rot, axis=0)
    return out


def place_other(scene: Scene, points: np.ndarray, other: dict) -> tuple[np.ndarray, float] | None:
    """(position (2,) m on the floor, heading deg) of the second person, or None when its place
    does not fit the scene. In the camera's ground frame (x right, y along the view), with the
    tracked person's joints `points` (N, 3) spanning x0..x1 and y0..y1:

    - beside: 0.6-1.0 m clear of the path sideways, level with its centre, on the side without the
      box (the box stands 0.4-0.8 m clear: a person there would stand in it);
    - behind: 0.3 m or more past the path's far end (and 0.35 m clear of the wall), within the
      path's width: seen around and through the tracked person;
    - front: 0.4-0.9 m nearer than the path's near end (and 1 m or more from the camera), its
      centre 0.15-0.35 m outside the ray past the path's edge on the side without the box: a
      body's half width covers the edge of the view of the path, so it hides part of the
      tracked person when they move to that side or reach out.
    """
    origin, right, fwd = ground_frame(scene)
    rel = points[:, :2] - origin
    x, y = rel @ right, rel @ fwd
    x0, x1, y0, y1 = x.min(), x.max(), y.min(), y.max()
    side = 1.0
    if scene.box is not None:
        side = -1.0 if scene.box[0] > x1 else 1.0         # away from the box
    g, lat = other["gap"], other["lateral"]
    place = other["place"]
    if place == "behind":
        room = scene.wall - 0.35 - (y1 + 0.3)
        if room < 0.0:
            return None
        along, across = y1 + 0.3 + g * min(room, 0.7), x0 + lat * (x1 - x0)
    elif place == "front":
        along = y0 - 0.4 - 0.5 * g
        if along < 1.0:
            return None
        tan = x / np.maximum(y, 1e-3)
        edge = tan.max() if side > 0 else tan.min()                 # the path edge's ray, seen
        across = edge * along + side * (0.15 + 0.2 * lat)
    else:
        along = 0.5 * (y0 + y1)
        across = (x1 + 0.6 + 0.4 * g) if side > 0 else (x0 - 0.6 - 0.4 * g)
    pos = origin + across * right + along * fwd
    return pos, float(other["heading"])


def corner_distance(scene: Scene, T: np.ndarray, camera, depth: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(H, W) m: how far each pixel's surface point is from the floor/wall corner's reflecting
    surface: its height above the floor, and for floor pixels their horizontal distance to the
    wall or the box (the nearest vertical surface standing on the floor). Inf where depth is 0."""
    H, W = depth.shape
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    d_cam = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], axis=-1)
    R = T[:3, :3]
    C = -R.T @ T[:3, 3]
    p = C + depth[..., None] * (d_cam @ R)                 # world points (camera z = depth)
    out = np.maximum(p[..., 2], 0.0)
    floor = labels == LABEL_FLOOR
    if floor.any():
        origin, right, fwd = ground_frame(scene)
        q = p[floor][:, :2] - origin
        dist = np.abs(scene.wall - q @ fwd)
        if scene.box is not None:
            x0, y0, x1, y1, _h = scene.box
            gx = np.maximum(np.maximum(x0 - q @ right, q @ right - x1), 0.0)
            gy = np.maximum(np.maximum(y0 - q @ fwd, q @ fwd - y1), 0.0)
            dist = np.minimum(dist, np.hypot(gx, gy))
        out[floor] = dist
    out[depth <= 0] = np.inf
    return out
