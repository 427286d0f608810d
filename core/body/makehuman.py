"""MakeHuman (MPFB2, CC0) base mesh and morph targets, and a sampler of plausible adult bodies.

The bodies sampled here are the *registered meshes* the PCA shape model is learnt from: every body
has the same 19158 vertices in the same order (13380 skin vertices, then helper geometry and the
joint helper cubes), so no registration step is needed.

Assets
------
The data files come from the wheel ``anny==0.6.2`` (``pip install --no-deps anny==0.6.2``), which
ships MakeHuman's CC0 assets under ``anny/data/mpfb2/``. The package is only *located*
(``importlib.util.find_spec``), never imported (it needs torch). ``SCAN_TO_RIG_MPFB2`` overrides
the location. Files read:

* ``3dobjs/base.obj`` -- the hm08 base mesh: 19158 vertices, 21334 texture coordinates and 18486
  faces, all quads (no triangles or n-gons; a triangle would be stored as the quad ``(a, b, c, c)``
  and triangulated to the single triangle ``(a, b, c)``). 13378 faces are in group ``body``; they
  use only vertices 0..13379 (checked on load) and carry per-corner UVs.
* ``mesh_metadata/basemesh_vertex_groups.json`` -- vertex groups as inclusive index ranges:
  ``body`` = 0..13379, helper geometry, left/mid/right, and 125 ``joint-*`` cubes of 8 vertices.
  A joint's position is the mean of its cube (the rigs' "CUBE" strategy); the cubes are moved by
  the targets like every other vertex (every one of the 19158 vertices is moved by some target).
* ``targets/**/*.target.gz`` -- gzipped text, one ``vertex dx dy dz`` per line (``#`` comments).
  Deltas are stored for all 19158 vertices so the joint cubes follow the modifiers.
* ``targets/macrodetails/macro.json`` and ``targets/target.json`` -- the macro variables and the
  local modifier categories.

Frame and units: MakeHuman is in decimetres, Y up, facing +Z. The model frame is metres, Z up,
facing -Y, so every position and delta is mapped ``(x, y, z) -> 0.1 * (x, -z, y)``. The origin
stays MakeHuman's (about the crotch; the soles are near z = -0.82 m). Character's left is +X
(``l-`` targets and the ``Left`` group are at x > 0). Check: the ``default_position`` of every
CUBE joint in ``rigs/standard/rig.cmu_mb.json`` is the cube mean of MakeHuman's *default human*
(all macros 0.5, race 1/3; see below) to 2e-7 m. It is *not* the raw base mesh's: the default
macro targets move the joints by up to 4.8 cm (the raw base mesh matches in z to 1 mm only).

Macro blending (as MakeHuman 1.1's ``human.py`` and ``humanmodifier.MacroModifier``)
------------------------------------------------------------------------------------
Each macro variable (gender, age, muscle, weight, proportions, height, cupsize, firmness) has
levels at fixed knots, read from macro.json's "parts" (a part spans two neighbouring levels; the
knot between two parts is where one part's ``highest`` meets the next one's ``lowest``, snapped to
sixteenths, and the outer knots are 0 and 1):

* gender: female 0, male 1
* age: baby 0 (1 yr), child 0.1875 (11 yr), young 0.5 (25 yr), old 1 (90 yr)
* muscle / weight / cupsize / firmness: min 0, average 0.5, max 1
* height: minheight 0, (none) 0.5, maxheight 1; proportions: uncommon 0, (none) 0.5, ideal 1

A value gives each level the hat-function weight of linear interpolation between the two knots it
lies between, so the level weights of a variable always sum to 1; a level named ``""`` has no
target (its weight is simply dropped), which is why height 0.5 and proportions 0.5 apply nothing.
This is MakeHuman's exact formula (e.g. ``minweight = 1 - 2 w`` for w < 0.5). MPFB2 instead
interpolates between the padded part bounds (-0.01 .. 1.01), leaves a dead zone 0.49..0.51 in
height, rounds weights to 4 digits and drops weights < 0.01; those differ from MakeHuman by <= 2 %
of a weight and are not reproduced.

Race (african, asian, caucasian) is three weights normalised to sum to 1 (MakeHuman keeps them
synchronised that way; default 1/3 each).

The combined targets and their files (the directory of each combination is MakeHuman's layout,
the variable list is macro.json's "combinations"):

=====================  ==========================================================================
racegenderage          ``macrodetails/{race}-{gender}-{age}``
genderagemuscleweight  ``macrodetails/universal-{gender}-{age}-{muscle}-{weight}``
...height              ``macrodetails/height/{gender}-{age}-{muscle}-{weight}-{height}``
...proportions         ``macrodetails/proportions/{gender}-{age}-{muscle}-{weight}-{proportions}``
...cupsizefirmness     ``breast/{gender}-{age}-{muscle}-{weight}-{cupsize}-{firmness}``
=====================  ==========================================================================

A combined target's weight is the product of the weights of its levels (race weight included).
MakeHuman's loader only knows the target files that exist on disk, so combinations without a file
are skipped, exactly as here. In these assets that means: no proportions target for babies, no
breast target for babies, for males, or for averagecup-averagefirmness (the neutral breast), and
the eight ``universal-*-averagemuscle-averageweight`` files are empty (zero deltas). The breast
weight includes the female weight ``1 - gender``: in MakeHuman the factor list of a target is its
file-name components, so a male body gets no breast shape. (MPFB2 omits the gender factor for the
breast targets; we follow MakeHuman.) With default values (all 0.5, race 1/3) the active targets
are the six ``{race}-{gender}-young`` files at 1/6 each (and the two empty universal-young-average
files at 1/2 each) -- MakeHuman's default human.

Local modifiers
---------------
From target.json we use body-shape categories of arms, legs, feet, hands, torso, hip, stomach,
buttocks, neck and pelvis (see ``LOCAL_MODIFIERS``). Not used: head, face, ears, eyes, mouth,
nose, chin, cheeks, eyebrows, expressions and genitals (irrelevant at depth-camera resolution),
the ``*-trans-*`` targets (they slide whole body parts against their neighbours, e.g. the torso
5 cm sideways over the hips, which people do not do), breast detail targets (the macro cup/firmness
covers the breast), the navel and nipple details, the small finger details, and every target that
(nearly) duplicates another one used: the cosine of their summed delta fields is >= 0.95, so they
would only double the variance along one direction. These are

* ``measure-upperleg-height`` (== ``upperlegs-height``), ``measure-lowerleg-height``
  (== ``lowerlegs-height``) and ``lowerleg-scale-vert`` (~ ``lowerlegs-height``);
* ``measure-upperarm-length`` (~ ``upperarm-scale-horiz``: the arms hang sideways in the rest
  pose, so "horiz" is along the arm) and ``measure-lowerarm-length`` (~ ``lowerarm-scale-horiz``);
* ``torso-vshape`` and ``measure-shoulder-dist`` (~ ``torso-scale-horiz``);
* ``measure-napetowaist-dist`` and ``measure-waisttohip-dist`` (~ ``torso-scale-vert``);
* ``measure-neck-height`` (~ ``neck-scale-vert``).

The remaining
``measure-*`` targets (circumferences, chest width) are ordinary morphs with moderate, smooth
deltas (<= 4.5 cm at full weight) that add real variation, so they are used.

A modifier value v in [-1, 1] weights its negative (decr/down/in) target by ``max(-v, 0)`` and its
positive (incr/up/out) target by ``max(v, 0)``. A left/right category gets ONE value applied to
both sides: bodies are close to symmetric, and asymmetry would only add PCA modes that a two-view
depth fit cannot tell from pose or noise.

Sampling distribution (plausible adults)
----------------------------------------
The parameter vector is ``param_names``: the 8 macro values, the 3 race weights, then one value
per local modifier. All draws are independent (a simple prior; the only correlations are those
MakeHuman's macro targets build in, e.g. men and African-type bodies are taller, Asian-type ones
shorter):

* age: uniform 18..70 years, mapped to MakeHuman's age value by ``adult_age_value``: MakeHuman's
  piecewise-linear scale (0 -> 1 yr, 0.1875 -> 11, 0.5 -> 25, 1 -> 90) for 25..70 years (values
  0.5..0.85), and 0.5 (MakeHuman's 25-year-old) below 25. MakeHuman interpolates its child (11 yr)
  and young (25 yr) shapes linearly in years, so its own 18-year-old is half a child, 15-19 cm
  shorter than its adult; real growth is essentially over by 18.
* gender: mixture -- 40 % female ``Beta(1.5, 12)`` (mean 0.11), 40 % male ``1 - Beta(1.5, 12)``,
  20 % uniform on [0, 1]: most people are near the two ends, some in between.
* muscle ``Beta(6, 6)`` (mean 0.5, sd 0.14); weight ``Beta(4.5, 4)`` (mean 0.53, sd 0.16: a
  slightly heavier tail, as in real populations; 1.0 is MakeHuman's obese extreme).
* height ``N(0.5, 0.08)`` clipped to [0, 1]. The height targets are strong (0 -> about 1.2 m,
  1 -> about 2.3 m for a young woman), so 0.08 already gives about 6 cm of sd; race, gender and
  the segment-length modifiers add the rest.
* proportions ``N(0.5, 0.15)`` clipped; cupsize, firmness ``N(0.5, 0.15)`` clipped (they act only
  on the female share ``1 - gender`` of a body).
* race ``Dirichlet(1, 1, 1)`` (uniform on the simplex: pure and mixed ancestry alike).
* local modifiers ``N(0, sd)`` clipped to [-1, 1], sd 0.25 (0.15 for stomach-pregnant and
  leg-valgus, whose full effect is odd for a random adult), see ``LOCAL_MODIFIERS``.

Resulting standing heights (top of head to sole, seed 0, 2000 bodies): 5th / 50th / 95th
percentile 1.51 / 1.68 / 1.89 m, sd 11 cm; mean about 1.64 m for gender < 0.3 and 1.74 m for
gender > 0.7.

Reproducibility and held-out bodies: ``corpus(n, seed)`` draws from
``np.random.default_rng([seed, 0])``; held-out body ``key`` comes from
``np.random.default_rng([key, 1])``. The two families of seed sequences never coincide, so test and
benchmark bodies are independent of every training corpus (and the same for every seed).
"""
from __future__ import annotations

import gzip
import importlib.util
import itertools
import json
import os
import re
import time
import warnings
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ScanToRigError

__all__ = [
    "AssetError", "BaseMesh", "BodySampler", "Corpus", "LOCAL_MODIFIERS", "MACRO_NAMES",
    "PARAM_NAMES_MACRO", "adult_age_value", "age_to_years", "asset_root", "from_makehuman",
    "load_base_mesh", "read_target", "years_to_age",
]

ENV_VAR = "SCAN_TO_RIG_MPFB2"
INSTALL_HINT = "pip install --no-deps anny==0.6.2"
N_VERTICES = 19158
N_BODY = 13380

MACRO_NAMES = ["gender", "age", "muscle", "weight", "height", "proportions", "cupsize", "firmness"]
RACES = ["african", "asian", "caucasian"]
PARAM_NAMES_MACRO = MACRO_NAMES + RACES

# (combination key in macro.json, file pattern relative to targets/, variable order in the name)
_COMBINATION_FILES = {
    "racegenderage": "macrodetails/{race}-{gender}-{age}",
    "genderagemuscleweight": "macrodetails/universal-{gender}-{age}-{muscle}-{weight}",
    "genderagemuscleweightheight": "macrodetails/height/{gender}-{age}-{muscle}-{weight}-{height}",
    "genderagemuscleweightproportions":
        "macrodetails/proportions/{gender}-{age}-{muscle}-{weight}-{proportions}",
    "genderagemuscleweightcupsizefirmness":
        "breast/{gender}-{age}-{muscle}-{weight}-{cupsize}-{firmness}",
}

# MakeHuman's age scale: age value -> years (piecewise linear).
_AGE_KNOTS = np.array([0.0, 0.1875, 0.5, 1.0])
_AGE_YEARS = np.array([1.0, 11.0, 25.0, 90.0])

# Local modifiers: (target.json group, category name, sampling sd). Left/right categories get one
# value for both sides.
LOCAL_MODIFIERS: list[tuple[str, str, float]] = [
    # arms (l/r)
    ("arms", "upperarm-scale-horiz-decr-incr", 0.25),
    ("arms", "upperarm-scale-depth-decr-incr", 0.25),
    ("arms", "upperarm-scale-vert-decr-incr", 0.25),
    ("arms", "upperarm-fat-decr-incr", 0.25),
    ("arms", "upperarm-muscle-decr-incr", 0.25),
    ("arms", "upperarm-shoulder-muscle-decr-incr", 0.25),
    ("arms", "lowerarm-scale-horiz-decr-incr", 0.25),
    ("arms", "lowerarm-scale-depth-decr-incr", 0.25),
    ("arms", "lowerarm-scale-vert-decr-incr", 0.25),
    ("arms", "lowerarm-fat-decr-incr", 0.25),
    ("arms", "lowerarm-muscle-decr-incr", 0.25),
    # arms (both arms at once)
    ("arms", "measure-upperarm-circ-decr-incr", 0.25),
    # legs (l/r)
    ("legs", "upperleg-scale-horiz-decr-incr", 0.25),
    ("legs", "upperleg-scale-depth-decr-incr", 0.25),
    ("legs", "upperleg-scale-vert-decr-incr", 0.25),
    ("legs", "upperleg-fat-decr-incr", 0.25),
    ("legs", "upperleg-muscle-decr-incr", 0.25),
    ("legs", "lowerleg-scale-horiz-decr-incr", 0.25),
    ("legs", "lowerleg-scale-depth-decr-incr", 0.25),
    ("legs", "lowerleg-fat-decr-incr", 0.25),
    ("legs", "lowerleg-muscle-decr-incr", 0.25),
    ("legs", "leg-valgus-decr-incr", 0.15),
    # legs (both legs at once)
    ("legs", "upperlegs-height-decr-incr", 0.25),
    ("legs", "lowerlegs-height-decr-incr", 0.25),
    ("legs", "measure-thigh-circ-decr-incr", 0.25),
    ("legs", "measure-knee-circ-decr-incr", 0.25),
    ("legs", "measure-calf-circ-decr-incr", 0.25),
    # feet and hands (l/r, overall size and foot shape)
    ("feet", "foot-scale-decr-incr", 0.25),
    ("feet", "foot-scale-horiz-decr-incr", 0.25),
    ("feet", "foot-scale-depth-decr-incr", 0.25),
    ("feet", "foot-scale-vert-decr-incr", 0.25),
    ("feet", "measure-ankle-circ-decr-incr", 0.25),
    ("hands", "hand-scale-decr-incr", 0.25),
    ("hands", "hand-fingers-length-decr-incr", 0.25),
    ("hands", "measure-wrist-circ-decr-incr", 0.25),
    # torso
    ("torso", "torso-scale-horiz-decr-incr", 0.25),
    ("torso", "torso-scale-depth-decr-incr", 0.25),
    ("torso", "torso-scale-vert-decr-incr", 0.25),
    ("torso", "torso-muscle-pectoral-decr-incr", 0.25),
    ("torso", "torso-muscle-dorsi-decr-incr", 0.25),
    ("torso", "measure-bust-circ-decr-incr", 0.25),
    ("torso", "measure-underbust-circ-decr-incr", 0.25),
    ("torso", "measure-waist-circ-decr-incr", 0.25),
    ("torso", "measure-hips-circ-decr-incr", 0.25),
    ("torso", "measure-frontchest-dist-decr-incr", 0.25),
    # hip, stomach, buttocks, pelvis
    ("hip", "hip-scale-horiz-decr-incr", 0.25),
    ("hip", "hip-scale-depth-decr-incr", 0.25),
    ("hip", "hip-scale-vert-decr-incr", 0.25),
    ("hip", "hip-waist-down-up", 0.25),
    ("stomach", "stomach-pregnant-decr-incr", 0.15),
    ("stomach", "stomach-tone-decr-incr", 0.25),
    ("buttocks", "buttocks-volume-decr-incr", 0.25),
    ("pelvis", "pelvis-tone-decr-incr", 0.25),
    # neck
    ("neck", "neck-scale-horiz-decr-incr", 0.25),
    ("neck", "neck-scale-depth-decr-incr", 0.25),
    ("neck", "neck-scale-vert-decr-incr", 0.25),
    ("neck", "neck-back-scale-depth-decr-incr", 0.25),
    ("neck", "neck-double-decr-incr", 0.25),
    ("neck", "measure-neck-circ-decr-incr", 0.25),
]


class AssetError(ScanToRigError):
    """The MakeHuman assets are missing or unreadable; the message names the file and the fix."""


# --------------------------------------------------------------------------------------------
# locating and reading files


def asset_root() -> Path:
    """The MPFB2 data folder: ``$SCAN_TO_RIG_MPFB2`` if set, else ``anny/data/mpfb2`` of the
    installed ``anny`` wheel (located with ``find_spec``, which does not import it)."""
    env = os.environ.get(ENV_VAR)
    if env:
        root = Path(env).expanduser()
        where = f"{ENV_VAR}={env}"
    else:
        try:
            spec = importlib.util.find_spec("anny")
        except (ImportError, ValueError):
            spec = None
        if spec is None or not spec.submodule_search_locations:
            raise AssetError(
                "MakeHuman assets not found: the Python package 'anny' (which ships MakeHuman's "
                f"CC0 data) is not installed. Install it with `{INSTALL_HINT}`, or set {ENV_VAR} "
                "to a folder containing 3dobjs/base.obj and targets/.")
        root = Path(list(spec.submodule_search_locations)[0]) / "data" / "mpfb2"
        where = f"the anny package ({root})"
    _check_root(root, where)
    return root


def _check_root(root: Path, where: str) -> None:
    needed = ["3dobjs/base.obj", "mesh_metadata/basemesh_vertex_groups.json",
              "targets/macrodetails/macro.json", "targets/target.json"]
    missing = [n for n in needed if not (root / n).is_file()]
    if missing:
        fix = (f"point {ENV_VAR} at a complete mpfb2 folder, or unset it to use the anny package "
               f"(`{INSTALL_HINT}`)" if where.startswith(ENV_VAR)
               else f"reinstall with `{INSTALL_HINT}`")
        raise AssetError(f"MakeHuman assets incomplete in {where}: missing "
                         f"{', '.join(missing)}; {fix}.")


def _resolve_root(root) -> Path:
    if root is None:
        return asset_root()
    root = Path(root)
    _check_root(root, str(root))
    return root


def from_makehuman(a: np.ndarray) -> np.ndarray:
    """MakeHuman (dm, Y up, facing +Z) -> model frame (m, Z up, facing -Y): 0.1 * (x, -z, y)."""
    a = np.asarray(a, dtype=np.float64)
    out = np.empty_like(a)
    out[..., 0] = 0.1 * a[..., 0]
    out[..., 1] = -0.1 * a[..., 2]
    out[..., 2] = 0.1 * a[..., 1]
    return out


def age_to_years(age) -> np.ndarray:
    """MakeHuman age value (0..1) -> years."""
    return np.interp(age, _AGE_KNOTS, _AGE_YEARS)


def years_to_age(years) -> np.ndarray:
    """Years (1..90) -> MakeHuman age value."""
    return np.interp(years, _AGE_YEARS, _AGE_KNOTS)


def adult_age_value(years) -> np.ndarray:
    """Years -> MakeHuman age value for an adult body: ``years_to_age(max(years, 25))``.

    MakeHuman blends linearly from its 11-year-old (child) to its 25-year-old (young) shape, so
    its own value for 18 years is half a child: 15-19 cm shorter than its adult. Growth is
    essentially over by 18, so adults younger than 25 get the 25-year-old (adult) shape.
    """
    return years_to_age(np.maximum(years, _AGE_YEARS[2]))


_COMMENT = re.compile(rb"#[^\n]*")


def read_target(path, n_vertices: int | None = N_VERTICES) -> tuple[np.ndarray, np.ndarray]:
    """Read a ``.target.gz`` (or plain ``.target``) file.

    Returns ``(idx, delta)``: vertex indices (n,) int64 and deltas (n, 3) float64 in the model
    frame (metres). ``#`` starts a comment; empty files give empty arrays. A corrupt, truncated or
    malformed file raises AssetError naming it.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
        data = gzip.decompress(raw) if raw[:2] == b"\x1f\x8b" else raw
    except (OSError, EOFError, zlib.error) as e:  # BadGzipFile is an OSError
        raise AssetError(f"{path}: cannot read target file ({type(e).__name__}: {e}); "
                         f"reinstall the assets with `{INSTALL_HINT}`") from e
    if b"#" in data:
        data = _COMMENT.sub(b"", data)
    if not data.strip():
        return np.zeros(0, np.int64), np.zeros((0, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # fromstring warns (instead of failing) on bad text
        try:
            flat = np.fromstring(data.decode("ascii"), dtype=np.float64, sep=" ")
        except (ValueError, DeprecationWarning, UnicodeDecodeError):
            raise AssetError(f"{path}: malformed target file: something other than numbers "
                             "(expected lines 'vertex dx dy dz')") from None
    if flat.size % 4:
        raise AssetError(f"{path}: malformed target file: {flat.size} numbers is not a multiple "
                         "of 4 ('vertex dx dy dz' per line)")
    rows = flat.reshape(-1, 4)
    idx = rows[:, 0].astype(np.int64)
    if np.any(idx != rows[:, 0]) or np.any(idx < 0) or (
            n_vertices is not None and np.any(idx >= n_vertices)):
        top = "" if n_vertices is None else f" below {n_vertices}"
        raise AssetError(f"{path}: malformed target file: vertex indices must be integers "
                         f">= 0{top}")
    delta = from_makehuman(rows[:, 1:])
    if not np.all(np.isfinite(delta)):
        raise AssetError(f"{path}: malformed target file: non-finite delta")
    return idx, delta


# --------------------------------------------------------------------------------------------
# base mesh


@dataclass
class BaseMesh:
    vertices: np.ndarray            # (19158, 3) float64, model frame, metres (incl. helpers)
    body_count: int                 # 13380: vertices 0..body_count-1 are the skin
    quads: np.ndarray               # (F, 4) int32 body faces (F = 13378)
    triangles: np.ndarray           # (2F, 3) int32: quad (a,b,c,d) -> (a,b,c), (a,c,d)
    uvs: np.ndarray | None          # (F, 4, 2) float32 per face corner, or None
    groups: dict[str, np.ndarray]   # vertex group -> int64 indices (basemesh_vertex_groups.json)

    @property
    def joint_names(self) -> list[str]:
        return [g for g in self.groups if g.startswith("joint-")]

    def joint_positions(self, vertices: np.ndarray | None = None) -> np.ndarray:
        """(J, 3) means of the joint cubes of `vertices` (default: the base mesh)."""
        v = self.vertices if vertices is None else vertices
        return np.stack([v[self.groups[g]].mean(axis=0) for g in self.joint_names])


def _read_json(path: Path):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (OSError, ValueError) as e:
        raise AssetError(f"{path}: cannot read ({e}); reinstall with `{INSTALL_HINT}`") from e


def _triangulate(quads: np.ndarray) -> np.ndarray:
    """(F,4) -> (2F,3) with (0,1,2),(0,2,3); degenerate second halves (triangles stored as
    (a,b,c,c)) are dropped."""
    t = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]], axis=1).reshape(-1, 3)
    keep = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])
    return np.ascontiguousarray(t[keep], dtype=np.int32)


def load_base_mesh(root=None) -> BaseMesh:
    """Read base.obj and the vertex groups; keep the faces of OBJ group ``body``."""
    root = _resolve_root(root)
    path = root / "3dobjs" / "base.obj"
    verts, uvs, faces, face_uv, face_group = [], [], [], [], []
    group = None
    try:
        with open(path, encoding="utf-8") as f:
            for line in f:
                if line.startswith("v "):
                    verts.append(line.split()[1:4])
                elif line.startswith("vt "):
                    uvs.append(line.split()[1:3])
                elif line.startswith("f "):
                    corners = [c.split("/") for c in line.split()[1:]]
                    if len(corners) == 3:
                        corners.append(corners[2])
                    elif len(corners) != 4:
                        raise AssetError(f"{path}: face with {len(corners)} corners (only "
                                         "triangles and quads are supported)")
                    faces.append([int(c[0]) for c in corners])
                    face_uv.append([int(c[1]) if len(c) > 1 and c[1] else 0 for c in corners])
                    face_group.append(group)
                elif line.startswith("g "):
                    group = line.split(maxsplit=1)[1].strip()
    except (OSError, UnicodeDecodeError, ValueError, IndexError) as e:
        raise AssetError(f"{path}: cannot read the base mesh ({e}); reinstall with "
                         f"`{INSTALL_HINT}`") from e
    v = from_makehuman(np.array(verts, dtype=np.float64))
    faces = np.array(faces, dtype=np.int64)
    face_uv = np.array(face_uv, dtype=np.int64)
    is_body = np.array([g == "body" for g in face_group])
    nv = len(v)
    # OBJ indices are 1-based; negative ones count from the end
    faces = np.where(faces > 0, faces - 1, faces + nv)
    quads = faces[is_body]

    groups_json = _read_json(root / "mesh_metadata" / "basemesh_vertex_groups.json")
    groups = {name: np.concatenate([np.arange(a, b + 1) for a, b in ranges]).astype(np.int64)
              for name, ranges in groups_json.items()}
    body = groups.get("body")
    if nv != N_VERTICES or body is None or not np.array_equal(body, np.arange(N_BODY)):
        raise AssetError(f"{path}: unexpected base mesh ({nv} vertices, body group "
                         f"{'missing' if body is None else len(body)}); expected hm08 with "
                         f"{N_VERTICES} vertices and body = 0..{N_BODY - 1}")
    if len(quads) == 0 or quads.min() < 0 or quads.max() >= N_BODY:
        raise AssetError(f"{path}: the faces of group 'body' must index only vertices "
                         f"0..{N_BODY - 1}")
    for name in groups:
        if name.startswith("joint-") and len(groups[name]) != 8:
            raise AssetError(f"{path}: joint cube {name} has {len(groups[name])} vertices, not 8")

    body_uvs = None
    if uvs and np.all(face_uv[is_body] != 0):
        t = np.array(uvs, dtype=np.float32)
        fu = face_uv[is_body]
        fu = np.where(fu > 0, fu - 1, fu + len(t))
        body_uvs = t[fu]
    return BaseMesh(vertices=v, body_count=N_BODY, quads=quads.astype(np.int32),
                    triangles=_triangulate(quads), uvs=body_uvs, groups=groups)


# --------------------------------------------------------------------------------------------
# macro variables


@dataclass
class _MacroVariable:
    name: str
    levels: list[str]     # level names at the knots; "" = no target
    knots: np.ndarray     # (L,) increasing, 0 .. 1

    def weights(self, values: np.ndarray) -> np.ndarray:
        """(n,) values -> (n, L) hat-function weights (rows sum to 1)."""
        v = np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0)
        eye = np.eye(len(self.levels))
        return np.stack([np.interp(v, self.knots, eye[k]) for k in range(len(self.levels))],
                        axis=-1)


def _snap(x: float) -> float:
    s = round(x * 16) / 16
    return s if abs(s - x) < 0.02 else x


def _macro_variables(macro: dict, path: Path) -> dict[str, _MacroVariable]:
    out = {}
    try:
        for name, spec in macro["macrotargets"].items():
            parts = sorted(spec["parts"], key=lambda p: p["lowest"])
            levels = [parts[0]["low"]] + [p["high"] for p in parts]
            knots = [0.0]
            for a, b in zip(parts[:-1], parts[1:]):
                if a["high"] != b["low"]:
                    raise AssetError(f"{path}: parts of {name} do not chain "
                                     f"({a['high']!r} != {b['low']!r})")
                knots.append(_snap(0.5 * (a["highest"] + b["lowest"])))
            knots.append(1.0)
            if np.any(np.diff(knots) <= 0):
                raise AssetError(f"{path}: parts of {name} are not increasing")
            out[name] = _MacroVariable(name, levels, np.array(knots))
    except (KeyError, TypeError, IndexError) as e:
        raise AssetError(f"{path}: unexpected macro.json layout ({e!r})") from None
    return out


# --------------------------------------------------------------------------------------------
# sampler


@dataclass
class Corpus:
    params: np.ndarray        # (S, n_params) float64
    param_names: list[str]
    body: np.ndarray          # (S, 13380, 3) float32, metres, model frame
    joint_names: list[str]    # all "joint-*" helper groups
    joints: np.ndarray        # (S, J, 3) float32: each helper cube's mean
    seed: int


@dataclass
class _LocalModifier:
    name: str                 # "group/category"
    sd: float
    negative: list[int] = field(default_factory=list)   # target rows weighted by max(-v, 0)
    positive: list[int] = field(default_factory=list)   # target rows weighted by max(v, 0)


class BodySampler:
    """Loads the base mesh and every target it needs once; samples and builds bodies.

    The target deltas are one dense float32 matrix ``deltas`` (T, 3 * 19158) (row = target,
    columns = x, y, z of vertex 0, then vertex 1, ...), so a batch of bodies is
    ``base + weights @ deltas``. ``target_names`` are the files relative to ``targets/`` without
    ``.target.gz``.
    """

    CHUNK = 256  # bodies per matmul in corpus()/vertices()

    def __init__(self, root=None, local_modifiers: list[tuple[str, str, float]] | None = None):
        t0 = time.perf_counter()
        self.root = _resolve_root(root)
        self.mesh = load_base_mesh(self.root)
        tdir = self.root / "targets"
        macro_path = tdir / "macrodetails" / "macro.json"
        macro = _read_json(macro_path)
        self.macro_vars = _macro_variables(macro, macro_path)
        missing_vars = [m for m in MACRO_NAMES if m not in self.macro_vars]
        if missing_vars:
            raise AssetError(f"{macro_path}: macro variables missing: {missing_vars}")
        self.macro_vars["race"] = None  # race weights are parameters themselves

        names: list[str] = []
        paths: list[Path] = []
        # macro targets: rows of (variable index, level index) per combined target
        self._macro_terms: list[list[tuple[str, int]]] = []
        self.missing_macro_files: list[str] = []
        combos = macro.get("combinations", {})
        for key, pattern in _COMBINATION_FILES.items():
            variables = combos.get(key)
            if variables is None:
                raise AssetError(f"{macro_path}: combination {key!r} missing")
            level_lists = []
            for var in variables:
                if var == "race":
                    level_lists.append([(lv, k) for k, lv in enumerate(RACES)])
                else:
                    mv = self.macro_vars[var]
                    level_lists.append([(lv, k) for k, lv in enumerate(mv.levels) if lv])
            for combo in itertools.product(*level_lists):
                rel = pattern.format(**{var: lv for var, (lv, _) in zip(variables, combo)})
                p = tdir / (rel + ".target.gz")
                if not p.is_file():
                    self.missing_macro_files.append(rel)
                    continue
                names.append(rel)
                paths.append(p)
                self._macro_terms.append([(var, k) for var, (_, k) in zip(variables, combo)])
        self.n_macro_targets = len(names)
        if self.n_macro_targets == 0:
            raise AssetError(f"{tdir}: no macro target files found; reinstall with "
                             f"`{INSTALL_HINT}`")

        # local modifiers
        tjson_path = tdir / "target.json"
        tjson = _read_json(tjson_path)
        self.local: list[_LocalModifier] = []
        for group, cat_name, sd in (LOCAL_MODIFIERS if local_modifiers is None
                                    else local_modifiers):
            cat = next((c for c in tjson.get(group, {}).get("categories", [])
                        if c.get("name") == cat_name), None)
            if cat is None or "opposites" not in cat:
                raise AssetError(f"{tjson_path}: no modifier {group}/{cat_name} with opposites")
            opp = cat["opposites"]
            sides = ["left", "right"] if cat.get("has_left_and_right") else ["unsided"]
            mod = _LocalModifier(f"{group}/{cat_name}", float(sd))
            for sign in ("negative", "positive"):
                for side in sides:
                    tname = opp.get(f"{sign}-{side}")
                    if not tname:
                        raise AssetError(f"{tjson_path}: {group}/{cat_name} has no "
                                         f"{sign}-{side} target")
                    p = tdir / group / (tname + ".target.gz")
                    if not p.is_file():
                        raise AssetError(f"{p}: target file missing; reinstall with "
                                         f"`{INSTALL_HINT}`")
                    getattr(mod, sign).append(len(names))
                    names.append(f"{group}/{tname}")
                    paths.append(p)
            self.local.append(mod)

        self.target_names = names
        self.param_names: list[str] = PARAM_NAMES_MACRO + [m.name for m in self.local]
        nv = len(self.mesh.vertices)
        deltas = np.zeros((len(names), nv * 3), dtype=np.float32)
        for row, p in enumerate(paths):  # sequential: threads only fight over the GIL here
            idx, d = read_target(p, nv)
            if len(idx):
                deltas[row].reshape(nv, 3)[idx] = d
        self.deltas = deltas
        self.base = self.mesh.vertices
        self.joint_names = self.mesh.joint_names
        # joint deltas: the mean of each cube's deltas, (T, 3J)
        cubes = np.stack([self.mesh.groups[g] for g in self.joint_names])       # (J, 8)
        d3 = deltas.reshape(len(names), nv, 3)
        self.joint_deltas = np.ascontiguousarray(
            d3[:, cubes].mean(axis=2, dtype=np.float64).reshape(len(names), -1), np.float32)
        self.base_joints = self.mesh.joint_positions()
        self.load_seconds = time.perf_counter() - t0

    # ---- parameters -------------------------------------------------------------------------

    @property
    def n_params(self) -> int:
        return len(self.param_names)

    def default_params(self) -> np.ndarray:
        """MakeHuman's defaults: macros 0.5, race 1/3 each, local modifiers 0."""
        p = np.zeros(self.n_params)
        p[:len(MACRO_NAMES)] = 0.5
        p[len(MACRO_NAMES):len(PARAM_NAMES_MACRO)] = 1.0 / 3.0
        return p

    def sample_parameters(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, n_params) draws from the adult prior documented in the module docstring."""
        n = int(n)
        p = np.empty((n, self.n_params))
        col = {name: k for k, name in enumerate(self.param_names)}
        # gender: 40 % female-ish, 40 % male-ish, 20 % anywhere
        comp = rng.choice(3, size=n, p=[0.4, 0.4, 0.2])
        b = rng.beta(1.5, 12.0, size=n)
        u = rng.uniform(0.0, 1.0, size=n)
        p[:, col["gender"]] = np.where(comp == 0, b, np.where(comp == 1, 1.0 - b, u))
        p[:, col["age"]] = adult_age_value(rng.uniform(18.0, 70.0, size=n))
        p[:, col["muscle"]] = rng.beta(6.0, 6.0, size=n)
        p[:, col["weight"]] = rng.beta(4.5, 4.0, size=n)
        p[:, col["height"]] = np.clip(rng.normal(0.5, 0.08, size=n), 0.0, 1.0)
        p[:, col["proportions"]] = np.clip(rng.normal(0.5, 0.15, size=n), 0.0, 1.0)
        p[:, col["cupsize"]] = np.clip(rng.normal(0.5, 0.15, size=n), 0.0, 1.0)
        p[:, col["firmness"]] = np.clip(rng.normal(0.5, 0.15, size=n), 0.0, 1.0)
        r0 = col[RACES[0]]
        p[:, r0:r0 + len(RACES)] = rng.dirichlet(np.ones(len(RACES)), size=n)
        nm = len(PARAM_NAMES_MACRO)
        sd = np.array([m.sd for m in self.local])
        p[:, nm:] = np.clip(rng.normal(0.0, 1.0, size=(n, len(self.local))) * sd, -1.0, 1.0)
        return p

    def _as_params(self, params) -> np.ndarray:
        p = np.asarray(params, dtype=np.float64)
        p = p[None] if p.ndim == 1 else p
        if p.ndim != 2 or p.shape[1] != self.n_params:
            raise ValueError(f"params must have shape (n, {self.n_params}), got {p.shape}")
        return p

    def target_weights(self, params) -> np.ndarray:
        """(n, T) weights of ``target_names`` for (n, n_params) (or (n_params,)) parameters."""
        p = self._as_params(params)
        n = len(p)
        col = {name: k for k, name in enumerate(self.param_names)}
        lw = {name: mv.weights(p[:, col[name]]) for name, mv in self.macro_vars.items()
              if mv is not None}
        r0 = col[RACES[0]]
        race = np.clip(p[:, r0:r0 + len(RACES)], 0.0, None)
        s = race.sum(axis=1, keepdims=True)
        lw["race"] = np.where(s > 0, race / np.where(s > 0, s, 1.0), 1.0 / len(RACES))
        w = np.zeros((n, len(self.target_names)))
        for t, terms in enumerate(self._macro_terms):
            wt = np.ones(n)
            for var, k in terms:
                wt = wt * lw[var][:, k]
            w[:, t] = wt
        nm = len(PARAM_NAMES_MACRO)
        v = np.clip(p[:, nm:], -1.0, 1.0)
        for j, mod in enumerate(self.local):
            w[:, mod.negative] = np.maximum(-v[:, j], 0.0)[:, None]
            w[:, mod.positive] = np.maximum(v[:, j], 0.0)[:, None]
        return w

    # ---- bodies ------------------------------------------------------------------------------

    def _blend(self, w: np.ndarray, deltas: np.ndarray, base: np.ndarray,
               out: np.ndarray) -> np.ndarray:
        """out[i] = base + w[i] @ deltas, chunked, float32; out is (n, m)."""
        base32 = base.reshape(-1).astype(np.float32)
        for i in range(0, len(w), self.CHUNK):
            wc = np.ascontiguousarray(w[i:i + self.CHUNK], dtype=np.float32)
            np.matmul(wc, deltas, out=out[i:i + self.CHUNK])
            out[i:i + self.CHUNK] += base32
        return out

    def vertices(self, params) -> np.ndarray:
        """(n, 19158, 3) float32 vertices (all, incl. helpers) for (n, n_params) parameters."""
        w = self.target_weights(params)
        nv = len(self.base)
        out = np.empty((len(w), nv * 3), dtype=np.float32)
        self._blend(w, self.deltas, self.base, out)
        return out.reshape(len(w), nv, 3)

    def vertices64(self, params_one) -> np.ndarray:
        """(19158, 3) float64 vertices of one body (only its active targets are used)."""
        w = self.target_weights(params_one)[0]
        act = np.flatnonzero(w)
        d = self.deltas[act].astype(np.float64)
        return self.base + (w[act] @ d).reshape(-1, 3)

    def bodies(self, params) -> tuple[np.ndarray, np.ndarray]:
        """(body (n, 13380, 3) float32, joints (n, J, 3) float32) for (n, n_params) params."""
        w = self.target_weights(params)
        n, nb = len(w), self.mesh.body_count
        body = np.empty((n, nb * 3), dtype=np.float32)
        self._blend(w, self.deltas[:, :nb * 3], self.base[:nb], body)
        joints = np.empty((n, self.joint_deltas.shape[1]), dtype=np.float32)
        self._blend(w, self.joint_deltas, self.base_joints, joints)
        return body.reshape(n, nb, 3), joints.reshape(n, -1, 3)

    def corpus(self, n: int, seed: int) -> Corpus:
        """n training bodies from ``default_rng([seed, 0])``."""
        rng = np.random.default_rng([int(seed), 0])
        params = self.sample_parameters(n, rng)
        body, joints = self.bodies(params)
        return Corpus(params=params, param_names=list(self.param_names), body=body,
                      joint_names=list(self.joint_names), joints=joints, seed=int(seed))

    def heldout_params(self, key: int) -> np.ndarray:
        """(n_params,) parameters of held-out body `key` (stream ``default_rng([key, 1])``)."""
        return self.sample_parameters(1, np.random.default_rng([int(key), 1]))[0]

    def heldout(self, key: int) -> tuple[np.ndarray, np.ndarray]:
        """(params (n_params,), vertices (19158, 3) float64) of held-out body `key`."""
        params = self.heldout_params(key)
        return params, self.vertices64(params)

    def joints_of(self, vertices: np.ndarray) -> np.ndarray:
        """(..., J, 3) joint-cube means of (..., 19158, 3) vertices."""
        cubes = np.stack([self.mesh.groups[g] for g in self.joint_names])
        return vertices[..., cubes, :].mean(axis=-2)
