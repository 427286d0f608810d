"""Bone maps: which bone of someone else's armature is which bone of our `cmu_mb` rig, detected
from the bone names alone (no bpy; names in, a map out).

Conventions known (`CONVENTIONS`, tried in this order; the best score wins, a tie goes to the
first):
- `cmu`: MakeHuman's `cmu_mb` rig and the CMU MotionBuilder BVH conversion (our own names;
  LeftHandIndex1 for our LeftHandFinger1);
- `mixamo`: Adobe Mixamo (`mixamorig:Hips`, `Spine`, `Spine1`, `Spine2`, `LeftUpLeg`,
  `LeftHandIndex1`, ...): no pelvis offset bones and one neck bone;
- `unreal`: the Unreal Engine 4 mannequin, which MakeHuman's `game_engine` rig copies (`pelvis`,
  `spine_01`..`spine_03`, `clavicle_l`, `upperarm_l`, `lowerarm_l`, `thigh_l`, `calf_l`,
  `ball_l`, ...); UE5's `neck_02` is used when present;
- `rigify`: the Rigify meta-rig and the deform (`DEF-`) and original (`ORG-`) bones of a
  generated Rigify rig (`spine` .. `spine.006`, `shoulder.L`, `upper_arm.L`, `forearm.L`,
  `thigh.L`, `shin.L`, `toe.L`, `f_index.01.L`, ...).

Name normalization (`normalize_bone_name`): a namespace up to the last ':' or '|' is dropped
(`mixamorig:`, `Armature|`), and a Rigify layer prefix (`DEF-`, `ORG-`, `MCH-`); the side is read
from a suffix (`.L`, `_l`, `-R`, ` Left`, with a trailing Blender duplicate number such as `.001`
kept in the key) or a prefix (`Left`, `Right`, `L`/`R` before a capital letter, `l_`, `L_`); what is
left is lower-cased with every non-alphanumeric character removed. Two names of one convention
that differ only in their side spelling (`thigh_l`, `thigh.L`, `Thigh_L`) give the same key.

When several of the armature's bones give the same key (a generated Rigify rig holds `DEF-thigh.L`,
`ORG-thigh.L` and the meta-rig's `thigh.L` may be there too), the deform bone is taken: `DEF-`
first, then no prefix, then `ORG-`, then `MCH-`, then the order of the names.

The score of a convention is the fraction of its table's bones found (0..1); bones a convention
marks optional (UE5's second neck bone) do not count. `detect_bone_map` returns the best
convention's map with every convention's score.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

from ..errors import InputError

# our cmu_mb bones that other conventions have too, left side and middle; the right side mirrors
# the left (see _mirror)
_TABLES: dict[str, dict[str, tuple[str, ...]]] = {
    "cmu": {
        "Hips": ("Hips",), "LHipJoint": ("LHipJoint",), "LeftUpLeg": ("LeftUpLeg",), "LeftLeg": ("LeftLeg",),
        "LeftFoot": ("LeftFoot",), "LeftToeBase": ("LeftToeBase",), "LowerBack": ("LowerBack",),
        "Spine": ("Spine",), "Spine1": ("Spine1",), "LeftShoulder": ("LeftShoulder",), "LeftArm": ("LeftArm",),
        "LeftForeArm": ("LeftForeArm",), "LeftHand": ("LeftHand",), "LThumb": ("LThumb",),
        "LeftFingerBase": ("LeftFingerBase",), "LeftHandFinger1": ("LeftHandFinger1", "LeftHandIndex1"),
        "Neck": ("Neck",), "Neck1": ("Neck1",), "Head": ("Head",),
    },
    "mixamo": {
        "Hips": ("Hips",), "LeftUpLeg": ("LeftUpLeg",), "LeftLeg": ("LeftLeg",), "LeftFoot": ("LeftFoot",),
        "LeftToeBase": ("LeftToeBase",), "LowerBack": ("Spine",), "Spine": ("Spine1",), "Spine1": ("Spine2",),
        "LeftShoulder": ("LeftShoulder",), "LeftArm": ("LeftArm",), "LeftForeArm": ("LeftForeArm",),
        "LeftHand": ("LeftHand",), "LThumb": ("LeftHandThumb1",), "LeftHandFinger1": ("LeftHandIndex1",),
        "Neck": ("Neck",), "Head": ("Head",),
    },
    "unreal": {
        "Hips": ("pelvis",), "LeftUpLeg": ("thigh_l",), "LeftLeg": ("calf_l",), "LeftFoot": ("foot_l",),
        "LeftToeBase": ("ball_l",), "LowerBack": ("spine_01",), "Spine": ("spine_02",), "Spine1": ("spine_03",),
        "LeftShoulder": ("clavicle_l",), "LeftArm": ("upperarm_l",), "LeftForeArm": ("lowerarm_l",),
        "LeftHand": ("hand_l",), "LThumb": ("thumb_01_l",), "LeftHandFinger1": ("index_01_l",),
        "Neck": ("neck_01",), "Neck1": ("neck_02",), "Head": ("head",),
    },
    "rigify": {
        "Hips": ("spine",), "LeftUpLeg": ("thigh.L",), "LeftLeg": ("shin.L",), "LeftFoot": ("foot.L",),
        "LeftToeBase": ("toe.L",), "LowerBack": ("spine.001",), "Spine": ("spine.002",), "Spine1": ("spine.003",),
        "LeftShoulder": ("shoulder.L",), "LeftArm": ("upper_arm.L",), "LeftForeArm": ("forearm.L",),
        "LeftHand": ("hand.L",), "LThumb": ("thumb.01.L",), "LeftFingerBase": ("palm.01.L",),
        "LeftHandFinger1": ("f_index.01.L",), "Neck": ("spine.004",), "Neck1": ("spine.005",),
        "Head": ("spine.006",),
    },
}
_OPTIONAL = {"unreal": {"Neck1"}}
CONVENTIONS = tuple(_TABLES)

_NAMESPACE = re.compile(r"^.*[:|]")
_LAYER = re.compile(r"^(DEF|ORG|MCH)[-_.]")
_LAYER_RANK = {"DEF": 0, "": 1, "ORG": 2, "MCH": 3}
_SIDE_SUFFIX = re.compile(r"(?:[._\- ])(L|R|l|r|Left|Right|left|right|LEFT|RIGHT)((?:\.\d+)?)$")
_SIDE_PREFIX = [re.compile(p) for p in (r"^(Left|Right|left|right|LEFT|RIGHT)(?=[A-Z0-9_.\- ]|$)",
                                        r"^(L|R)(?=[A-Z])", r"^(l|r|L|R)[_.\- ]")]


def _side(token: str) -> str:
    return "L" if token[0] in "Ll" else "R"


def _split(name: str) -> tuple[str, str, str]:
    """(layer prefix, side 'L'/'R'/'', key) of one bone name (see the module docstring)."""
    rest = _NAMESPACE.sub("", name.strip())
    layer = ""
    m = _LAYER.match(rest)
    if m:
        layer, rest = m.group(1), rest[m.end():]
    side = ""
    m = _SIDE_SUFFIX.search(rest)
    if m:
        side, rest = _side(m.group(1)), rest[:m.start()] + m.group(2)
    else:
        for p in _SIDE_PREFIX:
            m = p.match(rest)
            if m:
                side, rest = _side(m.group(1)), rest[m.end():]
                break
    key = re.sub(r"[^0-9a-z]", "", rest.lower())
    return layer, side, key


def normalize_bone_name(name: str) -> tuple[str, str]:
    """(side, key) of a bone name: side 'L', 'R' or '' (the middle), key lower-case alphanumerics
    without namespace, Rigify layer prefix and side marker. 'mixamorig:LeftUpLeg' -> ('L', 'upleg'),
    'thigh_l' -> ('L', 'thigh'), 'DEF-upper_arm.L.001' -> ('L', 'upperarm001')."""
    _, side, key = _split(name)
    return side, key


def _mirror(ours: str) -> str | None:
    """Our right-side bone for a left-side one (None for the middle bones)."""
    for left, right in (("Left", "Right"), ("LThumb", "RThumb"), ("LHipJoint", "RHipJoint")):
        if ours.startswith(left):
            return right + ours[len(left):]
    return None


def _mirror_name(name: str) -> str:
    """A left-side bone name spelled for the right side the way it spells the left."""
    if "Left" in name:
        return name.replace("Left", "Right")
    if len(name) > 1 and name[0] == "L" and name[1].isupper():
        return "R" + name[1:]
    for left, right in (("_l", "_r"), (".L", ".R"), ("_L", "_R")):
        if name.endswith(left):
            return name[:-len(left)] + right
    raise ValueError(f"no side in {name!r}")


def native_names(convention: str) -> dict[str, str]:
    """{our bone: the convention's own name of it} (its first spelling), both sides: what an
    armature of that convention calls our bones (e.g. mixamo: LowerBack -> 'Spine')."""
    if convention not in _TABLES:
        raise InputError(None, f"unknown bone-name convention {convention!r} ({', '.join(CONVENTIONS)})")
    out = {}
    for ours, theirs in _TABLES[convention].items():
        out[ours] = theirs[0]
        right = _mirror(ours)
        if right is not None:
            out[right] = _mirror_name(theirs[0])
    return out


def convention_table(convention: str) -> dict[str, tuple[tuple[str, str], ...]]:
    """{our bone: its candidate (side, key) pairs, in order} of a convention, both sides."""
    if convention not in _TABLES:
        raise InputError(None, f"unknown bone-name convention {convention!r} ({', '.join(CONVENTIONS)})")
    out = {}
    for ours, theirs in _TABLES[convention].items():
        keys = tuple(normalize_bone_name(t) for t in theirs)
        out[ours] = keys
        right = _mirror(ours)
        if right is not None:
            out[right] = tuple(("R" if s == "L" else s, k) for s, k in keys)
    return out


@dataclass(frozen=True)
class BoneMap:
    """A detected map. convention: the convention whose table matched best; pairs: {our bone:
    their bone name}, our bones in the table's order; score: the fraction (0..1) of that
    convention's bones found; scores: every convention's score; unmatched: our bones of the
    table that the armature does not have."""

    convention: str
    pairs: dict[str, str]
    score: float
    scores: dict[str, float] = field(default_factory=dict)
    unmatched: tuple[str, ...] = ()


def match_convention(names, convention: str) -> BoneMap:
    """The map of `names` (their bone names, any order) under one convention."""
    names = [str(n) for n in names]
    by_key: dict[tuple[str, str], str] = {}
    rank: dict[tuple[str, str], tuple[int, int]] = {}
    for i, n in enumerate(names):
        layer, side, key = _split(n)
        r = (_LAYER_RANK[layer], i)
        k = (side, key)
        if k not in rank or r < rank[k]:
            by_key[k], rank[k] = n, r
    table = convention_table(convention)
    optional = {b for o in _OPTIONAL.get(convention, ()) for b in (o, _mirror(o)) if b}
    pairs, unmatched, counted, found = {}, [], 0, 0
    for ours, keys in table.items():
        hit = next((by_key[k] for k in keys if k in by_key), None)
        if hit is not None:
            pairs[ours] = hit
        else:
            unmatched.append(ours)
        if ours not in optional:
            counted += 1
            found += hit is not None
    return BoneMap(convention, pairs, found / counted if counted else 0.0, {}, tuple(unmatched))


def detect_bone_map(names, conventions=CONVENTIONS) -> BoneMap:
    """The best map of `names` (their armature's bone names) onto our cmu_mb bones over
    `conventions`: the highest score, a tie going to the earlier convention. Each of their bones
    is used once (a map never sends two of our bones to one of theirs)."""
    names = list(names)
    if len(set(names)) != len(names):
        raise InputError(None, "the armature's bone names are not unique")
    maps = [match_convention(names, c) for c in conventions]
    scores = {m.convention: m.score for m in maps}
    best = max(maps, key=lambda m: m.score)              # max keeps the first of equal scores
    return BoneMap(best.convention, best.pairs, best.score, scores, best.unmatched)


def check_bone_map(pairs: dict, ours, theirs, source=None) -> dict[str, str]:
    """`pairs` {our bone: their bone} checked against the two armatures' bone names (`ours`,
    `theirs`): every name must exist, no bone of theirs may be used twice, and the map must not be
    empty; InputError naming the problem otherwise. Empty target names are dropped."""
    ours, theirs = set(ours), set(theirs)
    pairs = {str(a): str(b) for a, b in pairs.items() if str(b)}
    if not pairs:
        raise InputError(source, "the bone map is empty: no bone of ours is mapped onto the armature")
    bad = sorted(a for a in pairs if a not in ours)
    if bad:
        raise InputError(source, f"the bone map names bones the rig does not have: {', '.join(bad)}")
    bad = sorted({b for b in pairs.values() if b not in theirs})
    if bad:
        raise InputError(source, f"the bone map names bones the target armature does not have: {', '.join(bad)}")
    seen: dict[str, str] = {}
    for a, b in pairs.items():
        if b in seen:
            raise InputError(source, f"the bone map sends both {seen[b]} and {a} to {b}")
        seen[b] = a
    return pairs
