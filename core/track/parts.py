"""Per-pixel body parts from one depth image: a randomized decision forest over depth-invariant
depth-difference features (Shotton et al., *Real-time human pose recognition in parts from single
depth images*, CVPR 2011), the part labels it predicts, the forest file, and per-part 3D
proposals by mean shift.

Parts (`PART_NAMES`, 20): each skin vertex takes the part of its dominant `cmu_mb` bone
(`BONE_PART`); the trunk's parts are split into left and right at the body's mid-plane (x = 0
of the rest mesh, model frame: the person's left is +X), so every part but the head and neck has
a side. A rendered pixel takes the part of its visible face (`face_parts`).

Features: for a person pixel x with depth d(x) (metres),

    f(x; u, v) = d(x + f_px * u / d(x)) - d(x + f_px * v / d(x))

with offsets u, v in metres on the image plane at 1 m (pixel offset = focal length in pixels *
offset / depth, rounded), so the same forest serves any camera's intrinsics and any distance.
A probe outside the image, or on a pixel that is not the person's, reads `background` metres
(a large constant, as in the paper). A node sends a pixel left when f <= threshold.

The forest file (`.npz`, no pickle; format `scan_to_rig.parts_forest`, version 1): N nodes of
T trees concatenated, L leaves, P parts:

| array | shape, dtype | meaning |
|---|---|---|
| `format_name`, `format_version`, `provenance` | 0-d str / int / str | format tag; JSON provenance (training config, data, timings, accuracy on training) |
| `part_names` | (P,) str | the parts, in label order |
| `background` | 0-d f32 | depth (m) a probe off the person reads |
| `roots` | (T,) int32 | each tree's root node |
| `offsets` | (N, 4) f32 | u_x, u_y, v_x, v_y (m at 1 m); unused (0) at leaves |
| `thresholds` | (N,) f32 | split threshold (m); f <= threshold goes left |
| `left`, `right` | (N,) int32 | child nodes (always after their parent), -1 at leaves |
| `leaf` | (N,) int32 | row of `distributions` at leaves, -1 at split nodes |
| `distributions` | (L, P) f32 | each leaf's part probabilities (rows sum to 1) |

`predict_parts` labels the person pixels of a frame (numba kernel in `core.track.parts_numba`
when numba is available, else the batched numpy path here); `part_proposals` turns the
probabilities into one 3D point per part, camera frame, by weighted mean shift.
"""
from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.files import atomic_path

FORMAT_NAME = "scan_to_rig.parts_forest"
FORMAT_VERSION = 1
DEFAULT_FOREST = Path(__file__).resolve().parents[1] / "data" / "parts_forest.npz"
BACKGROUND = 10.0           # m: what a probe off the person reads

SIDED = ("shoulder", "upper_arm", "forearm", "hand", "thigh", "shin", "foot")
PART_NAMES: tuple[str, ...] = (
    ("head", "neck", "torso_upper_left", "torso_upper_right", "torso_lower_left", "torso_lower_right")
    + tuple(f"{p}_left" for p in SIDED) + tuple(f"{p}_right" for p in SIDED))
N_PARTS = len(PART_NAMES)

# cmu_mb bone -> part; "torso_upper" / "torso_lower" get their side from the vertex's x.
BONE_PART = {
    "Head": "head", "Neck": "neck", "Neck1": "neck",
    "Spine1": "torso_upper", "Spine": "torso_upper", "LowerBack": "torso_lower", "Hips": "torso_lower",
    "LHipJoint": "torso_lower_left", "RHipJoint": "torso_lower_right",
}
for _side, _s in (("left", "Left"), ("right", "Right")):
    BONE_PART.update({
        f"{_s}Shoulder": f"shoulder_{_side}", f"{_s}Arm": f"upper_arm_{_side}",
        f"{_s}ForeArm": f"forearm_{_side}", f"{_s}Hand": f"hand_{_side}",
        f"{_s}FingerBase": f"hand_{_side}", f"{_s}HandFinger1": f"hand_{_side}",
        f"{_s[0]}Thumb": f"hand_{_side}",
        f"{_s}UpLeg": f"thigh_{_side}", f"{_s}Leg": f"shin_{_side}",
        f"{_s}Foot": f"foot_{_side}", f"{_s}ToeBase": f"foot_{_side}",
    })

# The joint (cmu_mb bone head) each part's proposal is compared with and seeds: the joint at the
# part's far end where there is one (hand, foot, head), else the joint the part turns about.
PART_JOINT = {
    "head": "Head", "neck": "Neck", "torso_upper_left": "Spine1", "torso_upper_right": "Spine1",
    "torso_lower_left": "Hips", "torso_lower_right": "Hips",
    **{f"{p}_{side}": f"{s}{b}" for side, s in (("left", "Left"), ("right", "Right"))
       for p, b in (("shoulder", "Shoulder"), ("upper_arm", "Arm"), ("forearm", "ForeArm"), ("hand", "Hand"),
                    ("thigh", "UpLeg"), ("shin", "Leg"), ("foot", "Foot"))},
}


# --------------------------------------------------------------------------------------------
# labels


def bone_parts(bone_names) -> np.ndarray:
    """Part index (B,) of each bone, -2 for a mid-line trunk bone (its side comes from x), -1 for
    a bone no part takes (never for cmu_mb)."""
    out = np.full(len(bone_names), -1, dtype=np.int64)
    for b, name in enumerate(bone_names):
        part = BONE_PART.get(name)
        if part in ("torso_upper", "torso_lower"):
            out[b] = -2 - (part == "torso_lower")
        elif part is not None:
            out[b] = PART_NAMES.index(part)
    return out


def vertex_parts(weights, bone_names, rest_x: np.ndarray) -> np.ndarray:
    """Part (P,) int16 of each vertex: that of its dominant bone in the skin weights (P, B) (dense
    or scipy sparse), trunk parts split by the sign of the rest-mesh x (P,) m (model frame: +X is
    the person's left)."""
    w = weights.toarray() if hasattr(weights, "toarray") else np.asarray(weights)
    bp = bone_parts(bone_names)
    dom = np.argmax(w, axis=1)
    part = bp[dom]
    left = np.asarray(rest_x) >= 0
    for code, stem in ((-2, "torso_upper"), (-3, "torso_lower")):
        sel = part == code
        part[sel] = np.where(left[sel], PART_NAMES.index(f"{stem}_left"), PART_NAMES.index(f"{stem}_right"))
    if (part < 0).any():
        raise ValueError(f"{int((part < 0).sum())} vertices have a dominant bone with no part")
    return part.astype(np.int16)


def face_parts(faces: np.ndarray, vparts: np.ndarray) -> np.ndarray:
    """Part (F,) int16 of each face (F, k) of vertex indices: the part most of its vertices have
    (ties: the lowest part index)."""
    faces = np.asarray(faces, dtype=np.int64)
    counts = np.zeros((len(faces), N_PARTS), dtype=np.int32)
    for k in range(faces.shape[1]):
        np.add.at(counts, (np.arange(len(faces)), vparts[faces[:, k]]), 1)
    return np.argmax(counts, axis=1).astype(np.int16)


def model_triangle_parts(model) -> np.ndarray:
    """Part (F,) of each of the body model's triangles, from its skin weights and mean rest mesh."""
    return face_parts(model.triangles, vertex_parts(model.weights, model.bone_names, model.mean[:, 0]))


def label_image(face_index: np.ndarray, triangle_parts: np.ndarray) -> np.ndarray:
    """Part labels (H, W) int16 of a rendered frame from the rasterizer's face index (H, W) (the
    body's triangles first, scene triangles after them): -1 where no body face is visible."""
    face_index = np.asarray(face_index)
    out = np.full(face_index.shape, -1, dtype=np.int16)
    body = (face_index >= 0) & (face_index < len(triangle_parts))
    out[body] = triangle_parts[face_index[body]]
    return out


# --------------------------------------------------------------------------------------------
# features


def person_depth(depth: np.ndarray, mask: np.ndarray, background: float = BACKGROUND) -> np.ndarray:
    """Depth (H, W) float32 m of the person's pixels (mask & depth > 0), `background` elsewhere:
    what the features probe."""
    depth = np.asarray(depth, dtype=np.float32)
    return np.where(np.asarray(mask, dtype=bool) & (depth > 0), depth, np.float32(background)).astype(np.float32)


def features(dp: np.ndarray, rows: np.ndarray, cols: np.ndarray, offsets: np.ndarray, fx: float, fy: float,
             background: float = BACKGROUND) -> np.ndarray:
    """Feature values (n, K) float32 m of pixels (rows, cols) (n,) of a person depth `dp` (H, W)
    (`person_depth`) for offset pairs (K, 4) (u_x, u_y, v_x, v_y, m at 1 m)."""
    H, W = dp.shape
    d = dp[rows, cols].astype(np.float32)[:, None]
    fxd, fyd = np.float32(fx) / d, np.float32(fy) / d      # float32 as in the inference paths
    offsets = np.asarray(offsets, dtype=np.float32)
    out = np.empty((len(rows), len(offsets)), dtype=np.float32)
    probes = []
    for a, b in ((0, 1), (2, 3)):
        c = cols[:, None] + np.rint(offsets[None, :, a] * fxd).astype(np.int64)
        r = rows[:, None] + np.rint(offsets[None, :, b] * fyd).astype(np.int64)
        inside = (r >= 0) & (r < H) & (c >= 0) & (c < W)
        val = np.full(c.shape, np.float32(background), dtype=np.float32)
        val[inside] = dp[r[inside], c[inside]]
        probes.append(val)
    np.subtract(probes[0], probes[1], out=out)
    return out


# --------------------------------------------------------------------------------------------
# the forest


@dataclass(frozen=True)
class Forest:
    """A part forest (see the module docstring for the arrays' meaning and shapes)."""

    part_names: tuple[str, ...]
    background: float
    roots: np.ndarray
    offsets: np.ndarray
    thresholds: np.ndarray
    left: np.ndarray
    right: np.ndarray
    leaf: np.ndarray
    distributions: np.ndarray
    provenance: dict

    @property
    def n_trees(self) -> int:
        return len(self.roots)

    @property
    def n_parts(self) -> int:
        return len(self.part_names)

    def depth(self) -> int:
        """Levels of the deepest tree (a lone leaf is 1); computed once."""
        if "_depth" not in self.__dict__:
            frontier, levels = np.asarray(self.roots), 0
            while len(frontier) and levels <= len(self.left):     # load_forest checks the trees are acyclic
                levels += 1
                split = frontier[self.left[frontier] >= 0]
                frontier = np.concatenate([self.left[split], self.right[split]])
            object.__setattr__(self, "_depth", levels)
        return self.__dict__["_depth"]


def save_forest(forest: Forest, path) -> Path:
    """Write the forest as a compressed `.npz` (no pickle), atomically."""
    arrays = {
        "format_name": np.array(FORMAT_NAME), "format_version": np.array(FORMAT_VERSION),
        "provenance": np.array(json.dumps(forest.provenance, sort_keys=True)),
        "part_names": np.array(forest.part_names), "background": np.array(forest.background, dtype=np.float32),
        "roots": forest.roots.astype(np.int32), "offsets": forest.offsets.astype(np.float32),
        "thresholds": forest.thresholds.astype(np.float32), "left": forest.left.astype(np.int32),
        "right": forest.right.astype(np.int32), "leaf": forest.leaf.astype(np.int32),
        "distributions": forest.distributions.astype(np.float32),
    }
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:       # a file object stops savez from appending another ".npz"
            np.savez_compressed(f, **arrays)
    return Path(path)


_ARRAYS = {"format_name": ("U", 0), "format_version": ("i", 0), "provenance": ("U", 0), "part_names": ("U", 1),
           "background": ("f", 0), "roots": ("i", 1), "offsets": ("f", 2), "thresholds": ("f", 1),
           "left": ("i", 1), "right": ("i", 1), "leaf": ("i", 1), "distributions": ("f", 2)}


def load_forest(path=None) -> Forest:
    """Read and check a forest file (default: the shipped one). Never unpickles. A missing,
    damaged or inconsistent file raises InputError naming the file and the problem."""
    path = Path(path) if path is not None else DEFAULT_FOREST

    def bad(problem):
        return InputError(path, f"not a usable body-part forest: {problem}")

    if not path.is_file():
        raise InputError(path, "body-part forest file not found (rebuild it with `python -m core train-parts`)")
    try:
        with np.load(path, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as e:
        raise bad(f"cannot read it as an .npz ({type(e).__name__}: {e})") from e
    for k, (kind, ndim) in _ARRAYS.items():
        if k not in a:
            raise bad(f"array {k!r} is missing")
        if a[k].dtype.kind != kind or a[k].ndim != ndim:
            raise bad(f"array {k!r} has dtype {a[k].dtype} and {a[k].ndim} dimensions, expected kind {kind!r}, "
                      f"{ndim} dimensions")
    if str(a["format_name"]) != FORMAT_NAME:
        raise bad(f"format {str(a['format_name'])!r}, expected {FORMAT_NAME!r}")
    if int(a["format_version"]) != FORMAT_VERSION:
        raise bad(f"format version {int(a['format_version'])}, this build reads version {FORMAT_VERSION}")
    N = len(a["thresholds"])
    P = len(a["part_names"])
    L = len(a["distributions"])
    if a["offsets"].shape != (N, 4) or any(len(a[k]) != N for k in ("left", "right", "leaf")):
        raise bad(f"node arrays disagree in length (thresholds {N}, offsets {a['offsets'].shape}, "
                  f"left {len(a['left'])}, right {len(a['right'])}, leaf {len(a['leaf'])})")
    if a["distributions"].shape[1:] != (P,):
        raise bad(f"distributions have shape {a['distributions'].shape}, expected (leaves, {P})")
    for k in ("offsets", "thresholds", "distributions", "background"):
        if not np.all(np.isfinite(a[k])):
            raise bad(f"array {k!r} holds NaN or infinite values")
    left, right, leaf, roots = a["left"], a["right"], a["leaf"], a["roots"]
    idx = np.arange(N)
    is_leaf = left < 0
    if len(roots) == 0 or np.any((roots < 0) | (roots >= N)):
        raise bad("tree roots are missing or out of range")
    if np.any(is_leaf != (right < 0)) or np.any(is_leaf != (leaf >= 0)):
        raise bad("leaves and split nodes are inconsistent (left, right, leaf)")
    if np.any(leaf[is_leaf] >= L) or np.any((left[~is_leaf] <= idx[~is_leaf]) | (left[~is_leaf] >= N)
                                            | (right[~is_leaf] <= idx[~is_leaf]) | (right[~is_leaf] >= N)):
        raise bad("a child or leaf index is out of range (children must follow their parent)")
    dist = a["distributions"]
    if np.any(dist < 0) or np.any(np.abs(dist.sum(axis=1) - 1) > 1e-3):
        raise bad("leaf distributions are not probabilities (non-negative, rows summing to 1)")
    try:
        provenance = json.loads(str(a["provenance"]))
    except json.JSONDecodeError as e:
        raise bad(f"provenance is not JSON ({e})") from e
    return Forest(part_names=tuple(str(s) for s in a["part_names"]), background=float(a["background"]),
                  roots=roots.astype(np.int32), offsets=np.ascontiguousarray(a["offsets"], dtype=np.float32),
                  thresholds=a["thresholds"].astype(np.float32), left=left.astype(np.int32),
                  right=right.astype(np.int32), leaf=leaf.astype(np.int32),
                  distributions=np.ascontiguousarray(dist, dtype=np.float32), provenance=provenance)


_SHIPPED: dict = {}


def shipped_forest() -> Forest:
    """The shipped forest (`load_forest()`), read once per process while its file stays the same
    (path, size and modification time): each tracker needs it, and a process that makes many
    trackers (the add-on, the benches) would otherwise read and check the whole file for each.
    The arrays are shared: read them, never write them."""
    st = DEFAULT_FOREST.stat() if DEFAULT_FOREST.is_file() else None
    key = None if st is None else (st.st_size, st.st_mtime_ns)
    hit = _SHIPPED.get("forest")
    if hit is None or key is None or hit[0] != key:
        _SHIPPED["forest"] = hit = (key, load_forest())
    return hit[1]


# --------------------------------------------------------------------------------------------
# inference


def _descent_tables(forest: Forest) -> tuple:
    """(left, right) (N,) int32 with each leaf its own child (a pixel at a leaf stays there), and
    each node's offsets split as (u_x, u_y, v_x, v_y) (N,) float32 arrays: computed once per
    forest, for `_predict_numpy`."""
    if "_descent" not in forest.__dict__:
        leaf = forest.left < 0
        self_idx = np.arange(len(forest.left), dtype=np.int32)
        tables = (np.where(leaf, self_idx, forest.left), np.where(leaf, self_idx, forest.right),
                  *(np.ascontiguousarray(forest.offsets[:, i]) for i in range(4)))
        object.__setattr__(forest, "_descent", tables)
    return forest.__dict__["_descent"]


def _predict_numpy(forest: Forest, dp: np.ndarray, rows: np.ndarray, cols: np.ndarray, fx: float,
                   fy: float) -> np.ndarray:
    """Part probabilities (n, P) float32 of pixels (rows, cols): all pixels descend one level
    of all trees at once per step (n x T descents side by side; a leaf is its own child), as
    many steps as the deepest tree. The image gets a one-pixel border reading `background`, and
    every probe is clamped onto it: a probe outside the image reads the background, as in the
    numba kernel."""
    H, W = dp.shape
    n, T = len(rows), forest.n_trees
    left, right, ux, uy, vx, vy = _descent_tables(forest)
    bg = np.float32(forest.background)
    padded = np.full((H + 2, W + 2), bg, dtype=np.float32)
    padded[1:-1, 1:-1] = dp
    flat = padded.ravel()
    d = dp[rows, cols].astype(np.float32)
    # each pixel once per tree, tree-major: descent t * n + i is pixel i in tree t
    fxd, fyd = np.tile(np.float32(fx) / d, T), np.tile(np.float32(fy) / d, T)
    r0, c0 = np.tile(rows + 1, T), np.tile(cols + 1, T)          # in the padded image
    node = np.repeat(forest.roots, n).astype(np.int32)
    for _ in range(forest.depth() - 1):
        vals = []
        for ox, oy in ((ux, uy), (vx, vy)):
            c = np.clip(c0 + np.rint(ox[node] * fxd).astype(np.int64), 0, W + 1)
            r = np.clip(r0 + np.rint(oy[node] * fyd).astype(np.int64), 0, H + 1)
            vals.append(flat[r * (W + 2) + c])
        node = np.where(vals[0] - vals[1] <= forest.thresholds[node], left[node], right[node])
    leaves = forest.leaf[node].reshape(T, n)
    acc = np.zeros((n, forest.n_parts), dtype=np.float32)
    for t in range(T):                               # the trees in order, as the numba kernel adds them
        acc += forest.distributions[leaves[t]]
    return acc * (np.float32(1.0) / np.float32(forest.n_trees))     # as the numba kernel: the same bits


@dataclass(frozen=True)
class PartLabels:
    """A frame's parts: labels (H, W) int16 (-1 off the person), the person pixels rows, cols
    (n,), their depth z (n,) m and part probabilities probs (n, P)."""

    labels: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    z: np.ndarray
    probs: np.ndarray


def predict_pixels(forest: Forest, dp: np.ndarray, rows: np.ndarray, cols: np.ndarray, camera,
                   backend: str = "auto") -> np.ndarray:
    """Part probabilities (n, P) float32 of the pixels (rows, cols) (n,) of a person depth dp (H, W)
    (`person_depth`) seen by `camera`: only these pixels descend the trees (the tracker labels
    its sample of the person, not every pixel). backend as `predict_parts`."""
    from . import parts_numba

    if backend not in ("auto", "numba", "numpy"):
        raise ValueError(f"backend must be 'auto', 'numba' or 'numpy', got {backend!r}")
    if backend == "numba" and not parts_numba.AVAILABLE:
        raise ValueError("numba is not available for the part forest")
    rows, cols = np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)
    if backend == "numpy" or not parts_numba.AVAILABLE:
        return _predict_numpy(forest, dp, rows, cols, camera.fx, camera.fy)
    return parts_numba.predict(forest, dp, rows, cols, camera.fx, camera.fy)


def predict_parts(forest: Forest, depth: np.ndarray, mask: np.ndarray, camera, backend: str = "auto") -> PartLabels:
    """Label the person pixels (mask & depth > 0) of a depth image (H, W) m seen by `camera`
    (a `core.io.camera.Camera`). backend: "numba", "numpy" or "auto" (numba when available);
    both give the same labels up to float rounding at thresholds."""
    dp = person_depth(depth, mask, forest.background)
    rows, cols = np.nonzero(dp < forest.background)
    rows, cols = rows.astype(np.int64), cols.astype(np.int64)
    probs = predict_pixels(forest, dp, rows, cols, camera, backend)
    labels = np.full(dp.shape, -1, dtype=np.int16)
    if len(rows):
        labels[rows, cols] = np.argmax(probs, axis=1)
    return PartLabels(labels=labels, rows=rows, cols=cols, z=dp[rows, cols].astype(np.float64), probs=probs)


# --------------------------------------------------------------------------------------------
# per-part proposals


def part_proposals(parts: PartLabels, camera, bandwidth: float = 0.065, min_prob: float = 0.14,
                   push_back: float = 0.039, max_points: int = 400, seeds: int = 24,
                   iterations: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """One 3D proposal per part (P, 3) m, camera frame (NaN where no pixel supports the part),
    and its confidence (P,) (the summed weight within `bandwidth` of the mode, m^2).

    Shotton et al. sec. 4: each person pixel, back-projected to 3D, is weighted by its part
    probability times z^2 (its surface area); pixels with probability below `min_prob` are left
    out; weighted mean shift with a Gaussian kernel of `bandwidth` m over up to `max_points` of
    them (a deterministic stride), from `seeds` of them, finds the modes; the densest wins and is
    pushed `push_back` m along its viewing ray into the body (the surface is seen, the joint lies
    behind it)."""
    P = parts.probs.shape[1] if parts.probs.ndim == 2 else N_PARTS
    out = np.full((P, 3), np.nan)
    conf = np.zeros(P)
    if len(parts.z) == 0:
        return out, conf
    x = (parts.cols - camera.cx) / camera.fx * parts.z
    y = (parts.rows - camera.cy) / camera.fy * parts.z
    pts = np.stack([x, y, parts.z], axis=1)
    inv = -0.5 / bandwidth ** 2

    def density(m, q, wq):                       # (S, N) kernel weights of points q around modes m
        return np.exp(inv * ((m[:, None, :] - q[None, :, :]) ** 2).sum(-1)) * wq[None, :]

    for p in range(P):
        w = parts.probs[:, p].astype(np.float64)
        sel = np.flatnonzero(w >= min_prob)
        if len(sel) == 0:
            continue
        scale = len(sel) / min(len(sel), max_points)       # a subsample stands for all of them
        if len(sel) > max_points:
            sel = sel[np.linspace(0, len(sel) - 1, max_points).astype(np.int64)]
        q, wq = pts[sel], w[sel] * parts.z[sel] ** 2
        m = q[np.linspace(0, len(q) - 1, min(seeds, len(q))).astype(np.int64)]
        for _ in range(iterations):
            k = density(m, q, wq)
            m = (k @ q) / np.maximum(k.sum(1, keepdims=True), 1e-300)
        best = int(np.argmax(density(m, q, wq).sum(1)))
        near = ((q - m[best]) ** 2).sum(1) <= bandwidth ** 2
        out[p] = m[best] + push_back * m[best] / np.linalg.norm(m[best])
        conf[p] = float(wq[near].sum()) * scale
    return out, conf


def labels_to_parts(labels: np.ndarray, depth: np.ndarray) -> PartLabels:
    """PartLabels of a label image (H, W) (part index, -1 off the person) and its depth (H, W) m,
    with one-hot probabilities: for `part_proposals` from labels alone (the truth's, or any)."""
    labels = np.asarray(labels)
    rows, cols = np.nonzero((labels >= 0) & (np.asarray(depth) > 0))
    probs = np.zeros((len(rows), N_PARTS), dtype=np.float32)
    probs[np.arange(len(rows)), labels[rows, cols]] = 1.0
    return PartLabels(labels=np.where(labels >= 0, labels, -1).astype(np.int16), rows=rows.astype(np.int64),
                      cols=cols.astype(np.int64), z=np.asarray(depth, dtype=np.float64)[rows, cols], probs=probs)
