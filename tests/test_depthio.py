"""Depth images, point clouds and scans at the edge: round trips, and every bad input refused with
an InputError that names the file."""
from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from core.io.camera import Camera
from core.io.depth import Cloud, read_depth, read_point_cloud, read_scan, write_depth_png
from core.errors import InputError

CAM = Camera.preset("kinect1", 160, 120)


def _depth(h=120, w=160, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.8, 4.0, (h, w))
    d[rng.random((h, w)) < 0.1] = 0.0
    return d


def _refused(path, match, **kw):
    """read_depth(path) raises InputError naming the file, with `match` in the problem."""
    with pytest.raises(InputError, match=match) as e:
        read_depth(path, **kw)
    assert e.value.path == str(path) and str(path) in str(e.value)
    return e.value


# --- depth images ------------------------------------------------------------------------

def test_png_round_trip_in_millimetres(tmp_path):
    d = _depth()
    out = write_depth_png(tmp_path / "d.png", d)
    with Image.open(out) as img:
        assert img.mode == "I;16"
    back = read_depth(out, CAM)
    assert back.dtype == np.float64 and back.shape == d.shape
    assert np.all((back == 0) == (d == 0))
    assert np.abs(back - d).max() <= 0.0005 + 1e-12        # rounded to the millimetre
    assert not list(tmp_path.glob(".*"))                   # no temporary file left behind


def test_png_depth_scale_and_clipping(tmp_path):
    d = np.full((CAM.height, CAM.width), 2.0)
    d[0, 0], d[0, 1], d[0, 2], d[0, 3] = np.nan, -1.0, np.inf, 100.0
    out = write_depth_png(tmp_path / "d.png", d, depth_scale=0.0001)   # 0.1 mm units
    raw = np.array(Image.open(out))
    assert raw[0, 0] == raw[0, 1] == raw[0, 2] == 0 and raw[0, 3] == 65535 and raw[5, 5] == 20000
    cam = Camera(**{**CAM.__dict__, "depth_scale": 0.0001})
    back = read_depth(out, cam)
    assert back[5, 5] == pytest.approx(2.0) and back[0, 3] == pytest.approx(6.5535)


def test_npy_and_npz(tmp_path):
    d = _depth()
    np.save(tmp_path / "m.npy", d)                           # float: metres
    assert np.array_equal(read_depth(tmp_path / "m.npy", CAM), d)
    mm = np.rint(d * 1000).astype(np.uint16)                 # integer: depth units
    np.savez(tmp_path / "a.npz", depth=mm, other=np.zeros(3))
    assert np.allclose(read_depth(tmp_path / "a.npz", CAM), mm / 1000.0)
    np.savez(tmp_path / "b.npz", frame=d.astype(np.float32))  # a single array, any name
    assert np.allclose(read_depth(tmp_path / "b.npz"), d, atol=1e-6)
    d2 = d.copy()
    d2[3, 4] = np.nan
    np.save(tmp_path / "nan.npy", d2)
    assert read_depth(tmp_path / "nan.npy")[3, 4] == 0.0      # NaN: no reading


def test_missing_and_unsupported_files(tmp_path):
    _refused(tmp_path / "nope.png", "not found")
    (tmp_path / "d.tiff").write_bytes(b"II*\x00")
    _refused(tmp_path / "d.tiff", "unsupported depth image format")


def test_truncated_png(tmp_path):
    out = write_depth_png(tmp_path / "d.png", _depth())
    data = out.read_bytes()
    out.write_bytes(data[: len(data) // 2])
    _refused(out, "truncated or corrupt PNG")
    out.write_bytes(data[:20])
    _refused(out, "truncated or corrupt PNG")


def test_rgb_and_8bit_pngs_are_not_depth(tmp_path):
    Image.new("RGB", (CAM.width, CAM.height), (10, 20, 30)).save(tmp_path / "rgb.png")
    _refused(tmp_path / "rgb.png", "an RGB colour PNG, not a depth image: depth PNGs are 16-bit")
    Image.new("L", (CAM.width, CAM.height), 100).save(tmp_path / "grey.png")
    _refused(tmp_path / "grey.png", "8-bit grey PNG")
    Image.new("RGBA", (CAM.width, CAM.height)).save(tmp_path / "rgba.png")
    _refused(tmp_path / "rgba.png", "not a depth image")
    Image.new("P", (CAM.width, CAM.height)).save(tmp_path / "pal.png")
    _refused(tmp_path / "pal.png", "palette")


def test_wrong_kind_of_file_behind_the_extension(tmp_path):
    (tmp_path / "t.png").write_text("this is not an image\n")
    _refused(tmp_path / "t.png", "not a PNG file \\(it is a text file\\)")
    Image.new("L", (8, 8)).save(tmp_path / "j.png", format="JPEG")
    _refused(tmp_path / "j.png", "it is a JPEG image")
    (tmp_path / "x.npy").write_text("1 2 3\n")
    _refused(tmp_path / "x.npy", "not a readable NumPy file")
    (tmp_path / "x.npz").write_bytes(b"PK\x03\x04garbage")
    _refused(tmp_path / "x.npz", "not a readable NumPy file")
    np.save(tmp_path / "real.npy", _depth())
    (tmp_path / "y.png").write_bytes((tmp_path / "real.npy").read_bytes())
    _refused(tmp_path / "y.png", "it is a NumPy .npy array")


def test_size_must_match_the_intrinsics(tmp_path):
    write_depth_png(tmp_path / "d.png", _depth(100, 80))
    e = _refused(tmp_path / "d.png", "80x100 but the intrinsics are 160x120", camera=CAM)
    assert "width x height" in str(e)


def test_empty_nan_negative_and_not_2d(tmp_path):
    write_depth_png(tmp_path / "zeros.png", np.zeros((CAM.height, CAM.width)))
    _refused(tmp_path / "zeros.png", "no pixel has a reading")
    np.save(tmp_path / "nan.npy", np.full((10, 10), np.nan))
    _refused(tmp_path / "nan.npy", "every pixel is NaN")
    neg = _depth()
    neg[5, 5] = -0.3
    np.save(tmp_path / "neg.npy", neg)
    _refused(tmp_path / "neg.npy", "1 pixels have negative depth")
    np.save(tmp_path / "neg_int.npy", np.full((10, 10), -5, dtype=np.int16))
    _refused(tmp_path / "neg_int.npy", "negative depth")
    np.save(tmp_path / "cube.npy", np.ones((4, 10, 10)))
    _refused(tmp_path / "cube.npy", "2-D")
    np.save(tmp_path / "empty.npy", np.zeros((0, 10)))
    _refused(tmp_path / "empty.npy", "empty depth image")
    np.save(tmp_path / "bool.npy", np.ones((10, 10), bool))
    _refused(tmp_path / "bool.npy", "must be numbers")
    np.savez(tmp_path / "two.npz", a=np.ones((4, 4)), b=np.ones((4, 4)))
    _refused(tmp_path / "two.npz", "expected one named 'depth'")


def test_absurd_ranges_hint_at_wrong_units(tmp_path):
    np.save(tmp_path / "mm_as_float.npy", _depth() * 1000)     # millimetres stored as floats
    _refused(tmp_path / "mm_as_float.npy", "beyond 20 m.*probably wrong units")
    metres = np.rint(_depth()).astype(np.uint16)                     # metres stored as integers
    Image.fromarray(metres).save(tmp_path / "m.png")
    _refused(tmp_path / "m.png", "median depth is 0.00.*under 0.2 m: probably wrong units.*depth_scale",
             camera=CAM)


_MARKER = Path("/nonexistent")


def _side_effect(path):
    Path(path).write_text("unpickled!")
    return 0


class _Evil:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return _side_effect, (self.marker,)


def test_pickled_arrays_are_refused_without_unpickling(tmp_path):
    marker = tmp_path / "was_unpickled"
    arr = np.empty((2, 2), dtype=object)
    arr[:] = _Evil(marker)
    np.save(tmp_path / "evil.npy", arr, allow_pickle=True)
    np.savez(tmp_path / "evil.npz", depth=arr)
    # the files really do unpickle into the side effect when allowed (the test is meaningful)
    assert pickle.loads(pickle.dumps(_Evil(tmp_path / "probe"))) == 0 and (tmp_path / "probe").exists()
    _refused(tmp_path / "evil.npy", "refusing to unpickle")
    _refused(tmp_path / "evil.npz", "refusing to unpickle")
    assert not marker.exists()
    with pytest.raises(InputError, match="refusing to unpickle"):
        read_point_cloud(tmp_path / "evil.npy")
    assert not marker.exists()


# --- point clouds ------------------------------------------------------------------------

def _pcd(path, pts, fields=("x", "y", "z"), data="binary", width=None, height=1, points=None):
    """Write a PCD file by hand (float32 fields)."""
    n = len(pts)
    width = n if width is None else width
    head = (f"# .PCD v0.7\nVERSION 0.7\nFIELDS {' '.join(fields)}\nSIZE {' '.join('4' * len(fields))}\n"
            f"TYPE {' '.join('F' * len(fields))}\nCOUNT {' '.join('1' * len(fields))}\nWIDTH {width}\n"
            f"HEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n if points is None else points}\nDATA {data}\n")
    arr = np.asarray(pts, dtype=np.float32)
    if data == "ascii":
        body = "".join(" ".join(f"{v:.6g}" for v in row) + "\n" for row in arr).encode()
    else:
        body = arr.tobytes()
    Path(path).write_bytes(head.encode() + body)
    return Path(path)


def _pcd_compressed(path, pts, width, height, fields=("x", "y", "z")):
    pypcd4 = pytest.importorskip("pypcd4", reason="pypcd4 is not installed in this environment")
    pc = pypcd4.PointCloud.from_points(np.asarray(pts, np.float32), fields, [np.float32] * len(fields))
    pc.metadata = pc.metadata.derive(width=width, height=height)
    pc.save(str(path), encoding=pypcd4.Encoding.BINARY_COMPRESSED)
    assert b"DATA binary_compressed" in Path(path).read_bytes()[:300]   # (incompressible data falls back)
    return Path(path)


@pytest.fixture
def pts():
    rng = np.random.default_rng(1)
    return np.round(rng.uniform(-1, 3, (60, 3)), 1)      # compressible, for binary_compressed


@pytest.mark.parametrize("data", ["ascii", "binary"])
def test_pcd_unorganized(tmp_path, pts, data):
    pytest.importorskip("pypcd4")
    c = read_point_cloud(_pcd(tmp_path / "c.pcd", pts, data=data))
    assert c.grid is None and c.normals is None
    assert np.allclose(c.points, pts, atol=1e-5) and c.points.dtype == np.float64


def test_pcd_organized_binary_compressed_with_nans_and_normals(tmp_path, pts):
    p = np.concatenate([pts, np.tile([0, 0, -1.0], (60, 1))], axis=1)
    p[7, :3] = np.nan
    c = read_point_cloud(_pcd_compressed(tmp_path / "o.pcd", p, 10, 6,
                                         ("x", "y", "z", "normal_x", "normal_y", "normal_z")))
    assert c.grid == (6, 10) and c.points.shape == (60, 3)
    assert np.isnan(c.points[7]).all() and c.valid.sum() == 59
    assert np.allclose(c.normals, [0, 0, -1])
    P, valid = c.as_grid()
    assert P.shape == (6, 10, 3) and not valid[0, 7] and np.all(P[0, 7] == 0)
    assert np.allclose(P[2, 3], pts[23], atol=1e-5)               # row-major


def test_pcd_bad_files(tmp_path, pts):
    pytest.importorskip("pypcd4")
    good = _pcd(tmp_path / "g.pcd", pts).read_bytes()

    def refused(name, content, match):
        f = tmp_path / name
        f.write_bytes(content) if isinstance(content, bytes) else None
        with pytest.raises(InputError, match=match) as e:
            read_point_cloud(f)
        assert str(f) in str(e.value)

    refused("trunc.pcd", good[:-100], "truncated PCD: the header says 60 points")
    _pcd(tmp_path / "lies.pcd", pts, points=100, width=100)
    refused("lies.pcd", None, "truncated PCD: the header says 100 points")
    _pcd(tmp_path / "lies_ascii.pcd", pts, data="ascii", points=100, width=100)
    refused("lies_ascii.pcd", None, "header says 100 points, the data holds 60")
    _pcd(tmp_path / "wh.pcd", pts, width=7, height=3)
    refused("wh.pcd", None, "WIDTH x HEIGHT = 7 x 3 = 21 but POINTS 60")
    _pcd(tmp_path / "noxyz.pcd", pts, fields=("a", "b", "c"))
    refused("noxyz.pcd", None, "no x/y/z field \\(fields: a b c\\)")
    _pcd(tmp_path / "nan.pcd", np.full((5, 3), np.nan))
    refused("nan.pcd", None, "all 5 points are NaN")
    _pcd(tmp_path / "empty.pcd", np.zeros((0, 3)))
    refused("empty.pcd", None, "empty point cloud")
    refused("text.pcd", b"hello world\n", "not a PCD file")
    refused("bin.pcd", b"\x89PNG\r\n\x1a\n\x00\x00", "not a PCD file")
    comp = _pcd_compressed(tmp_path / "c.pcd", pts, 60, 1).read_bytes()
    refused("ctrunc.pcd", comp[:-40], "truncated PCD: compressed block")
    refused("cbad.pcd", comp[:-60] + b"\x00" * 60, "cannot read it as a PCD file|corrupt")
    refused("missing.pcd", None, "not found")


def test_ply_obj_npy_xyz_clouds(tmp_path, pts):
    import trimesh

    trimesh.PointCloud(pts).export(tmp_path / "c.ply")
    c = read_point_cloud(tmp_path / "c.ply")
    assert np.allclose(c.points, pts, atol=1e-6) and c.normals is None and c.grid is None
    head = ("ply\nformat ascii 1.0\nelement vertex 60\nproperty float x\nproperty float y\nproperty float z\n"
            "property float nx\nproperty float ny\nproperty float nz\nend_header\n")
    body = "".join(f"{a} {b} {c_} 0 1 0\n" for a, b, c_ in pts)
    (tmp_path / "n.ply").write_text(head + body)
    c = read_point_cloud(tmp_path / "n.ply")
    assert np.allclose(c.normals, [0, 1, 0])
    # OBJ point list (the PDT13 data set's unprojected views): only `v` lines, faces ignored
    (tmp_path / "v.obj").write_text("# pts\n" + "".join(f"v {a} {b} {c_} 0.5 0.5 0.5\n" for a, b, c_ in pts)
                                    + "f 1 2 3\n")
    c = read_point_cloud(tmp_path / "v.obj")
    assert np.allclose(c.points, pts) and c.normals is None
    np.save(tmp_path / "c.npy", pts)
    assert np.allclose(read_point_cloud(tmp_path / "c.npy").points, pts)
    np.save(tmp_path / "g.npy", pts.reshape(6, 10, 3))
    assert read_point_cloud(tmp_path / "g.npy").grid == (6, 10)
    (tmp_path / "c.xyz").write_text("".join(f"{a} {b} {c_}\n" for a, b, c_ in pts))
    assert np.allclose(read_point_cloud(tmp_path / "c.xyz").points, pts)
    (tmp_path / "n.xyz").write_text("".join(f"{a},{b},{c_},1,0,0\n" for a, b, c_ in pts))
    assert np.allclose(read_point_cloud(tmp_path / "n.xyz").normals, [1, 0, 0])
    # unorganized clouds drop non-finite rows
    q = pts.copy()
    q[3] = np.nan
    np.save(tmp_path / "q.npy", q)
    assert len(read_point_cloud(tmp_path / "q.npy").points) == 59


def test_cloud_bad_files(tmp_path):
    def refused(name, content, match):
        f = tmp_path / name
        f.write_bytes(content) if isinstance(content, bytes) else f.write_text(content)
        with pytest.raises(InputError, match=match) as e:
            read_point_cloud(f)
        assert str(f) in str(e.value)

    refused("t.ply", "ply\nformat ascii 1.0\nelement vertex 10\nproperty float x\nend_header\n1\n", "PLY")
    refused("x.ply", "not a ply", "not a PLY file")
    refused("e.obj", "# nothing\nvn 0 0 1\n", "no `v` lines")
    refused("m.obj", "v 1 2\n", "malformed v line 1")
    refused("b.xyz", "1 2 3\n4 5\n", "same column count")
    refused("s.xyz", "a b c\n", "not numbers")
    refused("e.xyz", "# only a comment\n", "empty point cloud")
    np.save(tmp_path / "w.npy", np.ones((5, 2)))
    with pytest.raises(InputError, match="must be \\(N, 3\\)"):
        read_point_cloud(tmp_path / "w.npy")
    refused("c.las", "x", "unsupported point cloud format")


def test_cloud_dataclass_as_grid_refuses_unorganized():
    with pytest.raises(ValueError):
        Cloud(np.zeros((3, 3))).as_grid()


# --- scans -------------------------------------------------------------------------------

def test_read_scan_mesh_and_cloud(tmp_path, pts):
    import trimesh

    box = trimesh.creation.box()
    box.export(tmp_path / "b.obj")
    v, f = read_scan(tmp_path / "b.obj")
    assert v.shape == (8, 3) and f.shape == (12, 3)
    box.export(tmp_path / "b.ply")
    v, f = read_scan(tmp_path / "b.ply")
    assert f is not None and len(f) == 12
    scene = trimesh.Scene()
    scene.add_geometry(box, transform=trimesh.transformations.translation_matrix([2.0, 0, 0]))
    scene.export(tmp_path / "s.glb")
    v, f = read_scan(tmp_path / "s.glb")                 # node transforms applied
    assert np.allclose(v.min(axis=0), [1.5, -0.5, -0.5]) and len(f) == 12
    (tmp_path / "p.obj").write_text("".join(f"v {a} {b} {c}\n" for a, b, c in pts))
    v, f = read_scan(tmp_path / "p.obj")
    assert f is None and np.allclose(v, pts)
    trimesh.PointCloud(pts).export(tmp_path / "p.ply")
    v, f = read_scan(tmp_path / "p.ply")
    assert f is None and len(v) == 60
    np.save(tmp_path / "p.npy", pts)
    v, f = read_scan(tmp_path / "p.npy")
    assert f is None and len(v) == 60
    with pytest.raises(InputError, match="not found"):
        read_scan(tmp_path / "none.glb")
    (tmp_path / "bad.glb").write_bytes(b"glTF garbage")
    with pytest.raises(InputError, match="bad.glb"):
        read_scan(tmp_path / "bad.glb")
    (tmp_path / "x.stl").write_text("solid")
    with pytest.raises(InputError, match="unsupported scan format"):
        read_scan(tmp_path / "x.stl")
