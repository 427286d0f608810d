"""Bone maps from bone names (core/body/bonemap.py): each convention is recognized on MakeHuman's
own rig files of it (the anny assets: mixamo, game_engine = Unreal mannequin, Rigify human,
cmu_mb), and the limbs it maps sit on the same MakeHuman joint cubes as ours; side spellings,
namespaces, Rigify's generated layers and UE5's extra bones are read; bad maps are refused."""
from __future__ import annotations

import json

import pytest

from core.body.bonemap import (CONVENTIONS, check_bone_map, detect_bone_map, match_convention, native_names,
                               normalize_bone_name)
from core.errors import InputError

# limb bones of ours whose joints every convention places at MakeHuman's joint cubes
LIMBS = [f"{s}{b}" for s in ("Left", "Right") for b in ("UpLeg", "Leg", "Foot", "Arm", "ForeArm", "Hand")]


@pytest.fixture(scope="module")
def rig_files():
    from core.body import makehuman

    try:
        root = makehuman.asset_root()
    except makehuman.AssetError as e:
        pytest.skip(f"MakeHuman assets not installed: {e}")

    def bones(rel):
        d = json.loads((root / "rigs" / rel).read_text())
        return d.get("bones", d)

    return {"cmu": bones("standard/rig.cmu_mb.json"), "mixamo": bones("standard/rig.mixamo.json"),
            "unreal": bones("standard/rig.game_engine.json"), "rigify": bones("rigify/rig.human.json")}


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_each_makehuman_rig_is_recognized_and_its_limbs_sit_on_our_joints(rig_files, convention):
    theirs = rig_files[convention]
    m = detect_bone_map(list(theirs))
    assert m.convention == convention, m.scores
    assert m.score == 1.0, m.unmatched
    # the runner-up is far behind (measured: 0.81 for cmu_mb under the Mixamo table, the closest)
    assert sorted(m.scores.values())[-2] < 0.85, m.scores
    ours = rig_files["cmu"]
    for bone in LIMBS:
        assert theirs[m.pairs[bone]]["head"].get("cube_name") == ours[bone]["head"]["cube_name"], bone
    assert len(set(m.pairs.values())) == len(m.pairs)                 # one bone of theirs each


@pytest.mark.parametrize("name, side, key", [
    ("mixamorig:LeftUpLeg", "L", "upleg"), ("mixamorig1:RightHandIndex1", "R", "handindex1"),
    ("thigh_l", "L", "thigh"), ("Thigh_L", "L", "thigh"), ("thigh.R", "R", "thigh"), ("thigh-L", "L", "thigh"),
    ("DEF-upper_arm.L.001", "L", "upperarm001"), ("ORG-spine.003", "", "spine003"), ("LThumb", "L", "thumb"),
    ("LowerBack", "", "lowerback"), ("l_hand", "L", "hand"), ("Armature|pelvis", "", "pelvis"),
    ("Hand Left", "L", "hand"), ("Root", "", "root"),
])
def test_names_normalize_to_side_and_key(name, side, key):
    assert normalize_bone_name(name) == (side, key)


def test_a_generated_rigify_rig_maps_its_deform_bones():
    meta = ["spine", "spine.001", "spine.002", "spine.003", "spine.004", "spine.005", "spine.006"]
    limbs = ["thigh", "shin", "foot", "toe", "shoulder", "upper_arm", "forearm", "hand", "thumb.01",
             "palm.01", "f_index.01"]
    names = ["root", "torso", "MCH-WGT-hips"]
    for layer in ("ORG-", "MCH-", "DEF-", ""):             # the deform bones are not listed first
        names += [layer + b for b in meta] + [f"{layer}{b}.{s}" for b in limbs for s in "LR"]
    names += ["DEF-upper_arm.L.001", "upper_arm_fk.L", "upper_arm_ik.L", "thigh_parent.R"]
    m = detect_bone_map(names)
    assert m.convention == "rigify" and m.score == 1.0
    assert all(v.startswith("DEF-") for v in m.pairs.values()), m.pairs
    assert m.pairs["LeftArm"] == "DEF-upper_arm.L" and m.pairs["Head"] == "DEF-spine.006"


def test_ue5_mannequin_names_and_other_side_spellings():
    ue5 = ["root", "pelvis", "spine_01", "spine_02", "spine_03", "spine_04", "spine_05", "neck_01", "neck_02", "head"]
    ue5 += [f"{b}_{s}" for b in ("clavicle", "upperarm", "lowerarm", "hand", "thigh", "calf", "foot", "ball",
                                 "thumb_01", "index_01", "upperarm_twist_01", "calf_twist_01", "ik_foot")
            for s in "lr"]
    m = detect_bone_map(ue5)
    assert m.convention == "unreal" and m.score == 1.0 and m.pairs["Neck1"] == "neck_02"
    assert m.pairs["RightForeArm"] == "lowerarm_r" and m.pairs["Hips"] == "pelvis"
    # the same rig with Blender-style sides maps to the same bones
    blender = [n[:-2] + (".L" if n.endswith("_l") else ".R") if n[-2:] in ("_l", "_r") else n for n in ue5]
    m2 = detect_bone_map(blender)
    assert m2.convention == "unreal"
    assert {k: normalize_bone_name(v) for k, v in m2.pairs.items()} == \
           {k: normalize_bone_name(v) for k, v in m.pairs.items()}


def test_mixamo_with_a_numbered_namespace_and_no_fingers():
    body = ["Hips", "Spine", "Spine1", "Spine2", "Neck", "Head", "HeadTop_End"]
    body += [f"{s}{b}" for s in ("Left", "Right") for b in ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg",
                                                             "Foot", "ToeBase", "Toe_End")]
    m = detect_bone_map([f"mixamorig2:{n}" for n in body])
    assert m.convention == "mixamo"
    assert set(m.unmatched) == {"LThumb", "RThumb", "LeftHandFinger1", "RightHandFinger1"}
    assert m.score == pytest.approx(22 / 26)        # 26 bones in the table, 4 missing
    assert m.pairs["LowerBack"] == "mixamorig2:Spine" and m.pairs["Spine1"] == "mixamorig2:Spine2"


def test_an_armature_of_no_known_convention_scores_low():
    m = detect_bone_map(["Bone", "Bone.001", "Bone.002", "tail_1", "tail_2", "wing.L", "wing.R"])
    assert m.score < 0.2, m.scores


def test_duplicate_names_and_bad_maps_are_refused():
    with pytest.raises(InputError, match="not unique"):
        detect_bone_map(["Hips", "Hips"])
    with pytest.raises(InputError, match="unknown bone-name convention"):
        match_convention(["Hips"], "biped")
    ours, theirs = ["Hips", "LeftArm", "RightArm"], ["pelvis", "upperarm_l"]
    assert check_bone_map({"Hips": "pelvis", "LeftArm": "upperarm_l", "RightArm": ""}, ours, theirs) == \
           {"Hips": "pelvis", "LeftArm": "upperarm_l"}
    with pytest.raises(InputError, match="empty"):
        check_bone_map({"Hips": ""}, ours, theirs)
    with pytest.raises(InputError, match="target armature does not have: upperarm_r"):
        check_bone_map({"RightArm": "upperarm_r"}, ours, theirs)
    with pytest.raises(InputError, match="rig does not have: Tail"):
        check_bone_map({"Tail": "pelvis"}, ours, theirs)
    with pytest.raises(InputError, match="both LeftArm and RightArm to upperarm_l"):
        check_bone_map({"LeftArm": "upperarm_l", "RightArm": "upperarm_l"}, ours, theirs)


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_native_names_are_detected_as_their_convention(convention):
    names = native_names(convention)
    m = detect_bone_map(list(names.values()))
    assert m.convention == convention and m.score == 1.0 and m.pairs == names
