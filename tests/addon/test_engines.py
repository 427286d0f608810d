"""Engine presets of Export (addon/engines.py): Unity FBX (metres, Y up, scale 1), Unreal FBX
(centimetres, a root bone, the armature node named Armature) and glTF for the web (the skinned
mesh a root node). Each is re-imported in Blender: the joints within 1 mm of the rig, the frame
count and rate intact; the GLB passes the Khronos validator with no warning and, skinned the way
a glTF viewer does it (numpy, from the file alone), moves as the rig does."""
from __future__ import annotations

import json
import struct

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from gltf_validator import issues, validate_gltf  # noqa: E402
from repo_package import repo_module  # noqa: E402
from support import random_pose  # noqa: E402
from ui_standins import evaluated_vertices  # noqa: E402

rig = repo_module("addon.rig")
animation = repo_module("addon.animation")
engines = repo_module("addon.engines")

FPS = 30.0
N = 10
SAMPLED = (1, 6, 10)
FILES = {"UNITY": "unity.fbx", "UNREAL": "unreal.fbx", "GLTF_WEB": "web.glb"}


@pytest.fixture(scope="module")
def motion(model):
    rng = np.random.default_rng(23)
    shape = rng.normal(0, 1.0, model.n_components) * np.sqrt(model.variances)
    poses = np.array([random_pose(model, rng, 0.4) for _ in range(N)])
    poses[:, :3] += np.linspace([0, 0, 0], [0.5, -0.3, 0.05], N)
    return shape, poses


def animated_scene(model, motion):
    shape, poses = motion
    bpy.ops.wm.read_factory_settings(use_empty=True)
    built = rig.build_person_rig(model, shape, None, name="Runner")
    animation.apply_motion(built.armature, model, poses, np.arange(N) / FPS, FPS, {"source": "test"})
    return built


def scene_state():
    sc = bpy.context.scene
    return (sorted(bpy.data.objects.keys()), sorted(bpy.data.actions.keys()), sorted(bpy.data.meshes.keys()),
            sorted(bpy.data.armatures.keys()), sorted(bpy.data.collections.keys()),
            sc.unit_settings.scale_length, sc.unit_settings.system)


@pytest.fixture(scope="module")
def exported(registered, model, motion, tmp_path_factory):
    d = tmp_path_factory.mktemp("engines")
    animated_scene(model, motion)
    before = scene_state()
    paths = {}
    for key, name in FILES.items():
        paths[key] = d / name
        assert bpy.ops.scan_to_rig.export(preset=key, filepath=str(paths[key])) == {"FINISHED"}
        assert scene_state() == before, key              # copies gone, names and units back
    return paths


def reimport(path):
    """A fresh scene at 24 fps with the file imported: (armature, skinned mesh)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.render.fps = 24
    if path.suffix == ".glb":
        bpy.context.scene.render.fps = int(FPS)          # glTF keeps seconds, not a frame rate
        bpy.ops.import_scene.gltf(filepath=str(path), merge_vertices=True)
    else:
        bpy.ops.import_scene.fbx(filepath=str(path), anim_offset=0.0)
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    meshes = [o for o in bpy.data.objects if o.type == "MESH" and o.vertex_groups]
    assert len(arms) == 1 and len(meshes) == 1, [o.name for o in bpy.data.objects]
    return arms[0], meshes[0]


@pytest.mark.parametrize("key", list(FILES))
def test_preset_reimports_with_the_rig_and_its_motion(exported, model, motion, key):
    from scipy.spatial import cKDTree

    shape, poses = motion
    arm, body = reimport(exported[key])
    names = [b.name for b in arm.data.bones]
    if key == "UNREAL":
        assert names[0] == "root" and arm.data.bones["Hips"].parent.name == "root" and arm.name == "Armature"
        names = names[1:]
    assert names == list(model.bone_names)
    # the frame count and rate: FBX carries the rate (the importer sets the scene's 24 to 30)
    assert bpy.context.scene.render.fps / bpy.context.scene.render.fps_base == pytest.approx(FPS)
    assert tuple(round(x, 6) for x in arm.animation_data.action.frame_range) == (1.0, float(N))
    joint_err, mesh_err = [], []
    for f in SAMPLED:
        bpy.context.scene.frame_set(f)
        # the importer undoes the file's unit (Unreal: the armature object at scale 0.01)
        M = np.array(arm.matrix_world)
        heads = np.array([arm.pose.bones[n].head for n in model.bone_names]) @ M[:3, :3].T + M[:3, 3]
        joint_err.append(1000 * np.abs(heads - model.posed_joints(shape, poses[f - 1])).max())
        core = model.pose(shape, poses[f - 1]).vertices
        mesh_err.append(1000 * np.percentile(cKDTree(evaluated_vertices(body)).query(core)[0], 99))
    print(f"{key}: joints max {max(joint_err):.4f} mm; posed mesh 99th percentile {max(mesh_err):.2f} mm")
    # measured: joints 0.0113 mm (Unity: data turned Y up in float32), 0.0020 (Unreal), 0.0013
    # (glTF); FBX meshes 0.01 mm
    assert max(joint_err) < 1.0
    # glTF keeps the 4 largest weights per vertex (measured 3.4 mm at the 99th percentile)
    assert max(mesh_err) < (1.0 if key != "GLTF_WEB" else 5.0)


def fbx_header(path):
    """(GlobalSettings properties, {model name: (type, Lcl Rotation, Lcl Scaling, Lcl Translation)})
    read with Blender's own FBX parser."""
    from io_scene_fbx import parse_fbx

    root, _ = parse_fbx.parse(str(path))

    def find(el, name):
        return [c for c in el.elems if c.id == name]

    def props(el):
        p70 = find(el, b"Properties70")
        return {p.props[0].decode(): list(p.props[4:]) for p in (p70[0].elems if p70 else [])}

    settings = props(find(root, b"GlobalSettings")[0])
    models = {}
    for m in find(find(root, b"Objects")[0], b"Model"):
        p = props(m)
        models[m.props[1].split(b"\x00")[0].decode()] = (m.props[2].decode(), p.get("Lcl Rotation"),
                                                         p.get("Lcl Scaling"), p.get("Lcl Translation"))
    return settings, models


def test_unity_fbx_is_in_metres_y_up_at_scale_1(exported):
    settings, models = fbx_header(exported["UNITY"])
    assert settings["UpAxis"] == [1] and settings["UpAxisSign"] == [1]
    assert settings["UnitScaleFactor"] == pytest.approx([100.0])         # 1 unit = 100 cm
    assert settings["CustomFrameRate"] == pytest.approx([FPS])
    for name, (kind, rot, scale, _) in models.items():
        assert scale is None or scale == pytest.approx([1, 1, 1], abs=1e-6), name
    # no -90 deg on the armature and mesh nodes (the generic FBX has it on both)
    for name in ("Runner rig", "Runner"):
        rot = models[name][1]
        assert rot is None or rot == pytest.approx([0, 0, 0], abs=1e-4), (name, rot)


def test_unreal_fbx_is_in_centimetres_with_a_root_bone(exported, model, motion):
    settings, models = fbx_header(exported["UNREAL"])
    assert settings["UnitScaleFactor"] == pytest.approx([1.0])           # 1 unit = 1 cm
    assert settings["UpAxis"] == [1]
    assert "Armature" in models and "Runner rig" not in models
    for name, (kind, rot, scale, _) in models.items():
        assert scale is None or scale == pytest.approx([1, 1, 1], abs=1e-6), name
    # the geometry is in centimetres: the body's height, 100 times
    from io_scene_fbx import parse_fbx

    root, _ = parse_fbx.parse(str(exported["UNREAL"]))
    objects = next(c for c in root.elems if c.id == b"Objects")
    geometry = next(c for c in objects.elems if c.id == b"Geometry")
    verts = np.array(next(c for c in geometry.elems if c.id == b"Vertices").props[0]).reshape(-1, 3)
    rest = model.rest_vertices(motion[0])
    assert np.ptp(verts, axis=0).max() == pytest.approx(100 * np.ptp(rest[:, 2]), rel=1e-4)
    # the root bone sits at the floor: its translation in the armature node (whose frame is
    # Blender's, Z up, turned Y up by the node's rotation) is the rest mesh's lowest point
    assert models["root"][3][2] == pytest.approx(100 * rest[:, 2].min(), abs=0.1)


# --- the GLB as a glTF viewer sees it ------------------------------------------------------------

def glb(path):
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    binary = data[20 + n + 8:]
    return doc, binary


def accessor(doc, binary, i):
    a = doc["accessors"][i]
    view = doc["bufferViews"][a["bufferView"]]
    dtype = {5126: np.float32, 5123: np.uint16, 5121: np.uint8, 5125: np.uint32}[a["componentType"]]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[a["type"]]
    start = view.get("byteOffset", 0) + a.get("byteOffset", 0)
    stride = view.get("byteStride", 0) or width * np.dtype(dtype).itemsize
    raw = np.frombuffer(binary, np.uint8, count=stride * (a["count"] - 1) + width * np.dtype(dtype).itemsize,
                        offset=start)
    rows = np.lib.stride_tricks.as_strided(raw, (a["count"], width * np.dtype(dtype).itemsize), (stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(a["count"], width).astype(np.float64)


def trs(t, r, s):
    x, y, z, w = r
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R * np.asarray(s), t
    return M


def sample(times, values, t):
    """A LINEAR glTF sampler at time t (s); quaternions are renormalized (nlerp: exact at keys)."""
    i = int(np.clip(np.searchsorted(times, t), 1, len(times) - 1))
    u = float(np.clip((t - times[i - 1]) / (times[i] - times[i - 1]), 0, 1))
    v = (1 - u) * values[i - 1] + u * values[i]
    return v / np.linalg.norm(v) if len(v) == 4 else v


def viewer_pose(doc, binary, t: float) -> np.ndarray:
    """Skinned vertex positions (P, 3) at time `t` (s) of the first animation, computed as a
    glTF viewer does: the animated nodes' TRS, world matrices down the node tree, joint matrices
    = world(joint) @ inverseBindMatrix, linear blend by JOINTS_0 / WEIGHTS_0 (the mesh node's own
    transform ignored: glTF's rule for skinned meshes)."""
    nodes = doc["nodes"]
    local = {i: [np.array(n.get("translation", [0, 0, 0]), float), np.array(n.get("rotation", [0, 0, 0, 1]), float),
                 np.array(n.get("scale", [1, 1, 1]), float)] for i, n in enumerate(nodes)}
    anim = doc["animations"][0]
    for ch in anim["channels"]:
        sampler = anim["samplers"][ch["sampler"]]
        times = accessor(doc, binary, sampler["input"]).ravel()
        values = accessor(doc, binary, sampler["output"])
        local[ch["target"]["node"]][{"translation": 0, "rotation": 1, "scale": 2}[ch["target"]["path"]]] = \
            sample(times, values, t)
    world = {}

    def walk(i, parent):
        world[i] = parent @ trs(*local[i])
        for c in nodes[i].get("children", []):
            walk(c, world[i])

    for root in doc["scenes"][doc.get("scene", 0)]["nodes"]:
        walk(root, np.eye(4))
    mesh_node = next(n for n in nodes if "mesh" in n)
    skin = doc["skins"][mesh_node["skin"]]
    ibm = accessor(doc, binary, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
    joint_mats = np.array([world[j] for j in skin["joints"]]) @ ibm
    prim = doc["meshes"][mesh_node["mesh"]]["primitives"][0]
    pos = accessor(doc, binary, prim["attributes"]["POSITION"])
    joints = accessor(doc, binary, prim["attributes"]["JOINTS_0"]).astype(int)
    weights = accessor(doc, binary, prim["attributes"]["WEIGHTS_0"])
    blended = np.einsum("pk,pkij->pij", weights, joint_mats[joints])
    return np.einsum("pij,pj->pi", blended[:, :3, :3], pos) + blended[:, :3, 3]


def test_web_glb_passes_the_validator_without_warnings_and_moves_in_a_viewer(exported, model, motion):
    from scipy.spatial import cKDTree

    report = validate_gltf(exported["GLTF_WEB"])
    assert report["issues"]["numErrors"] == 0, issues(report)
    assert report["issues"]["numWarnings"] == 0, issues(report, 1)        # NODE_SKINNED_MESH_NON_ROOT gone
    doc, binary = glb(exported["GLTF_WEB"])
    mesh_nodes = [i for i, n in enumerate(doc["nodes"]) if "mesh" in n]
    assert len(mesh_nodes) == 1 and "skin" in doc["nodes"][mesh_nodes[0]]
    assert mesh_nodes[0] in doc["scenes"][0]["nodes"]                      # a root node
    assert not any(mesh_nodes[0] in n.get("children", []) for n in doc["nodes"])
    # the root's channels are keyed on every frame (constant ones are written with 2 keys)
    hips = next(i for i, n in enumerate(doc["nodes"]) if n.get("name") == "Hips")
    anim = doc["animations"][0]
    sampler = next(anim["samplers"][c["sampler"]] for c in anim["channels"] if c["target"]["node"] == hips)
    times = accessor(doc, binary, sampler["input"]).ravel()
    assert len(times) == N and np.diff(times) == pytest.approx(1 / FPS, abs=1e-6)
    shape, poses = motion
    yup = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]])                       # Blender Z up -> glTF Y up
    errs = []
    for k in (0, N // 2, N - 1):
        core = model.pose(shape, poses[k]).vertices @ yup.T
        errs.append(1000 * np.percentile(cKDTree(viewer_pose(doc, binary, times[k])).query(core)[0], 99))
    rest = 1000 * np.percentile(cKDTree(model.rest_vertices(shape) @ yup.T).query(
        model.pose(shape, poses[N - 1]).vertices @ yup.T)[0], 99)
    print(f"viewer skinning vs the rig: 99th percentile {max(errs):.2f} mm (rest vs last pose {rest:.0f} mm)")
    # measured 3.4 mm (4 weights per vertex), against 1080 mm if the mesh did not move
    assert max(errs) < 5.0 and rest > 50


def test_preset_and_format_must_agree(registered, model, motion, tmp_path):
    animated_scene(model, motion)
    before = scene_state()
    for kw, words in [(dict(preset="UNREAL", filepath=str(tmp_path / "a.glb")), "ends in '.glb' but the format is FBX"),
                      (dict(preset="UNREAL", format="GLB", filepath=str(tmp_path / "a.glb")), "writes FBX, not GLB"),
                      (dict(preset="GLTF_WEB", tpose=True, filepath=str(tmp_path / "a.glb")), "T-pose rest is an option")]:
        with pytest.raises(RuntimeError, match=words):
            bpy.ops.scan_to_rig.export(**kw)
        assert scene_state() == before
    assert list(tmp_path.iterdir()) == []


def test_batch_export_command_writes_a_preset_and_refuses_bad_options(registered, model, motion, tmp_path, capsys):
    batch = repo_module("addon.batch")
    animated_scene(model, motion)
    blend = tmp_path / "runner.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    out = tmp_path / "ue" / "runner.fbx"
    out.parent.mkdir()
    assert batch.main(["export", "--blend", str(blend), "--export", str(out), "--engine", "unreal"]) == 0
    printed = capsys.readouterr().out
    assert json.loads(printed[printed.rindex("\n{") + 1:])["exports"] == [str(out)]
    arm, _ = reimport(out)
    assert arm.data.bones[0].name == "root" and len(arm.data.bones) == model.n_bones + 1
    for argv, words in [(["--engine", "UNREAL", "--tpose"], "--tpose is an option of --engine UNITY"),
                        (["--engine", "GLTF_WEB"], "ends in '.fbx' but the format is GLB")]:
        bad = tmp_path / "bad" / "runner.fbx"
        assert batch.main(["export", "--blend", str(blend), "--export", str(bad), *argv]) == 2
        assert words in capsys.readouterr().err and not bad.parent.exists()


def test_presets_take_a_rig_with_other_bone_names(registered, model, motion, tmp_path):
    """A rig whose bones have the Unreal mannequin's names (as MakeHuman's game_engine rig):
    Unreal gets its root bone, Unity's T-pose finds the arms and legs through the bone map."""
    bonemap = repo_module("core.body.bonemap")
    shape, poses = motion
    built = animated_scene(model, motion)
    unreal = bonemap.native_names("unreal")
    for b in built.armature.data.bones:            # Blender renames the vertex groups and curves too
        b.name = unreal.get(b.name, b.name)
    names = [unreal.get(n, n) for n in model.bone_names]
    for key, tpose in (("UNREAL", False), ("UNITY", True)):
        path = tmp_path / f"{key}.fbx"
        assert bpy.ops.scan_to_rig.export(preset=key, tpose=tpose, filepath=str(path)) == {"FINISHED"}
    arm, _ = reimport(tmp_path / "UNREAL.fbx")
    assert [b.name for b in arm.data.bones][:2] == ["root", "pelvis"]
    arm, _ = reimport(tmp_path / "UNITY.fbx")
    M = np.array(arm.matrix_world)
    rest = {b.name: M[:3, :3] @ np.array(b.head_local) + M[:3, 3] for b in arm.data.bones}
    d = rest["hand_l"] - rest["upperarm_l"]
    assert d @ [1, 0, 0] / np.linalg.norm(d) > 0.9999                      # the T-pose found the arm
    err = 0.0
    for f in SAMPLED:
        bpy.context.scene.frame_set(f)
        heads = np.array([arm.pose.bones[n].head for n in names]) @ M[:3, :3].T + M[:3, 3]
        err = max(err, 1000 * np.abs(heads - model.posed_joints(shape, poses[f - 1])).max())
    assert err < 1.0


FINGERS = ("thumb", "index", "middle", "ring", "pinky")


@pytest.mark.parametrize("key, tpose", [("UNREAL", False), ("UNITY", False), ("UNITY", True)])
def test_presets_on_the_game_engine_rig(registered, model, motion, key, tpose, tmp_path):
    """MakeHuman's own game_engine rig (Unreal-mannequin names, its own `Root` bone) through the
    Unreal and Unity presets: no second root is added, and the re-imported joints follow the
    rig's own posed joints within 1 mm at every sampled frame (with Unity's T-pose rest: the body's
    joints; its finger joints within 3 mm)."""
    shape, poses = motion
    bpy.ops.wm.read_factory_settings(use_empty=True)
    built = rig.build_person_rig(model, shape, None, name="Runner", rig_name="game_engine")
    rig.apply_rig_motion(built.armature, model, poses, np.arange(N) / FPS, FPS, {"source": "test"})
    arm0 = built.armature
    names = [b.name for b in arm0.data.bones]
    fingers = np.array([n.startswith(FINGERS) for n in names])
    want = {}
    for f in SAMPLED:
        bpy.context.scene.frame_set(f)
        M = np.array(arm0.matrix_world)
        want[f] = np.array([arm0.pose.bones[n].head for n in names]) @ M[:3, :3].T + M[:3, 3]
    path = tmp_path / f"{key}.fbx"
    assert bpy.ops.scan_to_rig.export(preset=key, tpose=tpose, filepath=str(path)) == {"FINISHED"}
    arm, _ = reimport(path)
    assert sorted(b.name for b in arm.data.bones) == sorted(names)     # the rig's own Root, none added
    body_err = finger_err = 0.0
    for f in SAMPLED:
        bpy.context.scene.frame_set(f)
        M = np.array(arm.matrix_world)
        heads = np.array([arm.pose.bones[n].head for n in names]) @ M[:3, :3].T + M[:3, 3]
        e = 1000 * np.abs(heads - want[f]).max(1)
        body_err, finger_err = max(body_err, e[~fingers].max()), max(finger_err, e[fingers].max())
    print(f"game_engine {key} tpose={tpose}: body joints max {body_err:.4f} mm, fingers {finger_err:.4f} mm")
    # measured: Unreal 0.027 mm, Unity without T-pose 0.048 mm; Unity with the T-pose rest: body
    # 0.83 mm (at hand_l), fingers 2.2 mm (the error grows along the arm chain: a known gap)
    assert body_err < 1.0
    assert finger_err < (3.0 if tpose else 1.0)
