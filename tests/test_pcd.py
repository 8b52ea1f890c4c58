"""PCD as PCL and annotation tools write it (issue 12): padding fields ``_`` with any COUNT (0 included), COUNT > 1,
packed rgb, ascii / binary / binary_compressed, organised clouds with NaNs. Files are written here byte by byte
from the PCD v0.7 spec (and once with pypcd4 as an independent writer) and compared with the arrays they hold."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from robustcalib.data.io import read_pcd_fields, read_points
from robustcalib.errors import RobustCalibError

NP = {("F", 4): "<f4", ("F", 8): "<f8", ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("I", 2): "<i2"}


def write_pcd(path, spec, values: dict, encoding, width=None, height=1, pad_byte=0xAB):
    """``spec``: ``[(name, SIZE, TYPE, COUNT)]``; ``values``: name -> ``(N,)`` or ``(N, COUNT)`` for the real fields
    (padding ``_`` is filled with ``pad_byte``). Binary records are packed (no alignment), as PCL writes them."""
    n = len(next(iter(values.values())))
    width = width or n // height
    header = ("# .PCD v0.7\nVERSION 0.7\n" + "".join(
        f"{k} {' '.join(str(s[i]) for s in spec)}\n" for k, i in (("FIELDS", 0), ("SIZE", 1), ("TYPE", 2), ("COUNT", 3)))
        + f"WIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {encoding}\n")

    def column(name, size, typ, count):  # (N, count) array of the field's numpy type
        dt = NP[(typ, size)] if (typ, size) in NP else f"u{size}"
        if name == "_":
            return np.frombuffer(bytes([pad_byte]) * (n * size * count), dt).reshape(n, count)
        return np.asarray(values[name]).astype(dt).reshape(n, count)

    cols = [column(*s) for s in spec]
    if encoding == "ascii":
        lines = []
        for i in range(n):
            parts = []
            for (name, size, typ, count), c in zip(spec, cols):
                if name in ("rgb",):  # PCL writes a float rgb as the integer of its bits
                    parts += [str(int(v)) for v in c[i].view(np.uint32)]
                else:
                    parts += [repr(float(v)) if typ == "F" else str(int(v)) for v in c[i]]
            lines.append(" ".join(parts))
        body = ("\n".join(lines) + "\n").encode()
    elif encoding == "binary":
        body = b"".join(b"".join(c[i].tobytes() for c in cols) for i in range(n))
    else:
        import lzf

        raw = b"".join(np.ascontiguousarray(c).tobytes() for c in cols)  # one block per field
        comp = lzf.compress(raw, 2 * len(raw) + 64)  # None without room when incompressible
        body = np.array([len(comp), len(raw)], "<u4").tobytes() + comp
    path.write_bytes(header.encode() + body)
    return path


ISSUE_SPEC = [("x", 4, "F", 1), ("y", 4, "F", 1), ("z", 4, "F", 1), ("_", 1, "U", 4), ("intensity", 4, "F", 1),
              ("_", 1, "U", 0), ("timestamp", 8, "F", 1), ("_", 1, "U", 6), ("ring", 2, "U", 1), ("_", 1, "U", 12)]


def issue_values(n=7, seed=0):
    rng = np.random.default_rng(seed)
    return {"x": rng.normal(size=n) * 20, "y": rng.normal(size=n) * 20, "z": rng.normal(size=n),
            "intensity": rng.uniform(0, 255, n), "timestamp": 1.7e9 + rng.uniform(0, 0.1, n),
            "ring": rng.integers(0, 128, n)}


@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
def test_issue_header_count_zero(tmp_path, encoding):
    """Exactly ``FIELDS x y z _ intensity _ timestamp _ ring _`` / ``COUNT 1 1 1 4 1 0 1 6 1 12``: 48-byte records,
    the COUNT-0 padding takes no bytes; x y z intensity timestamp ring come back, the padding does not."""
    vals = issue_values()
    p = write_pcd(tmp_path / "rig3.pcd", ISSUE_SPEC, vals, encoding)
    if encoding == "binary":
        assert len(p.read_bytes().split(b"DATA binary\n", 1)[1]) == 7 * 48
    got = read_pcd_fields(p)
    assert list(got) == ["x", "y", "z", "intensity", "timestamp", "ring"]
    for k in ("x", "y", "z", "intensity"):
        np.testing.assert_array_equal(got[k], vals[k].astype(np.float32))
    np.testing.assert_array_equal(got["timestamp"], vals["timestamp"])
    np.testing.assert_array_equal(got["ring"], vals["ring"].astype(np.uint16))
    pts = read_points(p, intensity_scale=1 / 255)
    np.testing.assert_allclose(pts, np.c_[vals["x"], vals["y"], vals["z"], vals["intensity"] / 255].astype(np.float32),
                               rtol=1e-6)


def test_count_zero_ignores_its_size_and_type(tmp_path):
    """A COUNT-0 field takes no bytes whatever SIZE/TYPE it declares (PCL: offset += COUNT x SIZE)."""
    spec = [("x", 4, "F", 1), ("_", 8, "F", 0), ("y", 4, "F", 1), ("z", 4, "F", 1), ("_", 4, "U", 0),
            ("intensity", 2, "U", 1)]
    vals = {"x": [1.0, 2.0], "y": [3.0, 4.0], "z": [5.0, 6.0], "intensity": [7, 65535]}
    for enc in ("binary", "binary_compressed", "ascii"):
        got = read_pcd_fields(write_pcd(tmp_path / f"{enc}.pcd", spec, vals, enc))
        assert got["intensity"].dtype == np.uint16 and got["intensity"].tolist() == [7, 65535]
        assert got["y"].tolist() == [3.0, 4.0] and got["z"].tolist() == [5.0, 6.0]


@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
def test_count_above_one_and_packed_rgb(tmp_path, encoding):
    n = 5
    rng = np.random.default_rng(3)
    rgb8 = rng.integers(0, 256, (n, 3)).astype(np.uint32)
    packed = ((rgb8[:, 0] << 16) | (rgb8[:, 1] << 8) | rgb8[:, 2]).astype(np.uint32).view(np.float32)
    normal = rng.normal(size=(n, 3))
    vals = {"x": rng.normal(size=n), "y": rng.normal(size=n), "z": rng.normal(size=n), "rgb": packed,
            "normal": normal, "intensity": rng.uniform(0, 1, n)}
    spec = [("x", 4, "F", 1), ("y", 4, "F", 1), ("z", 4, "F", 1), ("rgb", 4, "F", 1), ("normal", 4, "F", 3),
            ("_", 1, "U", 2), ("intensity", 4, "F", 1)]
    got = read_pcd_fields(write_pcd(tmp_path / "c.pcd", spec, vals, encoding))
    assert got["normal"].shape == (n, 3)
    np.testing.assert_array_equal(got["normal"], normal.astype(np.float32))
    np.testing.assert_array_equal(got["rgb"], rgb8.astype(np.uint8))
    np.testing.assert_array_equal(read_points(tmp_path / "c.pcd")[:, 3], vals["intensity"].astype(np.float32))


@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
def test_organised_cloud_with_nans(tmp_path, encoding):
    """HEIGHT 2 x WIDTH 3 with two NaN returns: read row by row, the NaN points dropped with a count."""
    x = np.arange(6, dtype=float) + 1
    x[[1, 4]] = np.nan
    vals = {"x": x, "y": -x, "z": np.full(6, 0.5), "intensity": np.arange(6) / 10}
    spec = [("x", 4, "F", 1), ("y", 4, "F", 1), ("z", 4, "F", 1), ("intensity", 4, "F", 1)]
    p = write_pcd(tmp_path / "org.pcd", spec, vals, encoding, width=3, height=2)
    assert read_pcd_fields(p)["x"].shape == (6,)
    with pytest.warns(UserWarning, match="dropped 2 points"):
        pts = read_points(p)
    np.testing.assert_array_equal(pts[:, 0], [1, 3, 4, 6])
    np.testing.assert_allclose(pts[:, 3], [0, 0.2, 0.3, 0.5], rtol=1e-6)


def test_pypcd4_written_file(tmp_path):
    """An independent writer (pypcd4, binary_compressed, mixed types) reads back equal."""
    from pypcd4 import Encoding, PointCloud

    rng = np.random.default_rng(5)
    n = 50
    cols = [rng.normal(size=n).astype(np.float32) for _ in range(3)] + [
        rng.uniform(0, 255, n).astype(np.float32), rng.integers(0, 64, n).astype(np.uint16), rng.uniform(0, 1, n)]
    pc = PointCloud.from_points(cols, ("x", "y", "z", "intensity", "ring", "timestamp"),
                                (np.float32, np.float32, np.float32, np.float32, np.uint16, np.float64))
    for enc in (Encoding.BINARY_COMPRESSED, Encoding.BINARY, Encoding.ASCII):
        pc.save(tmp_path / f"{enc.value}.pcd", encoding=enc)
        got = read_pcd_fields(tmp_path / f"{enc.value}.pcd")
        for name, c in zip(("x", "y", "z", "intensity", "ring", "timestamp"), cols):
            np.testing.assert_allclose(got[name], c, rtol=1e-9 if enc != Encoding.ASCII else 1e-6)


def expect_error(path, needle):
    with pytest.raises(RobustCalibError) as exc, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        read_points(path)
    msg = str(exc.value)
    assert needle in msg and str(path) in msg and "\n" not in msg, msg


def test_bad_pcd_files(tmp_path):
    vals = issue_values(4)
    p = write_pcd(tmp_path / "t.pcd", ISSUE_SPEC, vals, "binary")
    p.write_bytes(p.read_bytes()[:-5])
    expect_error(p, "expected 4 points x 48 bytes (truncated file?)")
    p = write_pcd(tmp_path / "c.pcd", ISSUE_SPEC, vals, "binary_compressed")
    p.write_bytes(p.read_bytes()[:-5])
    expect_error(p, "binary_compressed sizes do not match")
    p = write_pcd(tmp_path / "a.pcd", ISSUE_SPEC, vals, "ascii")
    p.write_bytes(p.read_bytes()[:-20])
    expect_error(p, "PCD ascii data has")
    text = write_pcd(tmp_path / "h.pcd", ISSUE_SPEC, vals, "binary").read_bytes()
    (tmp_path / "h.pcd").write_bytes(text.replace(b"COUNT 1 1 1 4 1 0 1 6 1 12", b"COUNT 1 1 1 4 1 0 1 6 1"))
    expect_error(tmp_path / "h.pcd", "10 FIELDS but 10 SIZE, 10 TYPE and 9 COUNT")
    (tmp_path / "s.pcd").write_bytes(text.replace(b"SIZE 4 4 4", b"SIZE 3 4 4"))
    expect_error(tmp_path / "s.pcd", "field 'x' has unsupported TYPE F SIZE 3")
