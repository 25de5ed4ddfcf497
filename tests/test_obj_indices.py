"""OBJ files with relative (negative) indices, out-of-range indices and
non-finite vertices (issue 9, item 14): relative indices are read as OBJ
defines them (-1 is the last vertex so far), the others are a MeshError
naming the file and the face or vertex, never an IndexError or SciPy's
message."""
import numpy as np
import pytest

import volspring as vs
from volspring import MeshError

TET_V = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
TET_F = [(1, 3, 2), (1, 2, 4), (1, 4, 3), (2, 3, 4)]  # outward, 1-based


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_relative_indices_count_back_from_the_last_vertex_so_far(tmp_path):
    ref = vs.load(_write(tmp_path, "abs.obj", TET_V + "".join(f"f {a} {b} {c}\n" for a, b, c in TET_F)))
    rel = vs.load(_write(tmp_path, "rel.obj", TET_V + "".join(f"f {a - 5} {b - 5} {c - 5}\n" for a, b, c in TET_F)))
    np.testing.assert_array_equal(rel.faces, ref.faces)
    assert rel.volume == pytest.approx(1 / 6)


def test_relative_indices_interleaved_with_vertices_and_slashes(tmp_path):
    # Each face refers back to vertices given just before it; more vertices
    # follow, so "-1" is not the file's last vertex. A quad, v/vt/vn corners.
    text = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
            "f -4/1/1 -1/1/1 -2/1/1 -3/1/1\n"          # the bottom quad, facing -z
            "v 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n"
            "f -4 -3 -2 -1\n"                            # the top quad, facing +z
            "f 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n")
    m = vs.load(_write(tmp_path, "cube.obj", text))
    assert m.n_vertices == 8 and m.n_faces == 12
    assert m.volume == pytest.approx(1.0)


@pytest.mark.parametrize("bad, face, line", [("9", 2, 6), ("-9", 2, 6), ("0", 2, 6)])
def test_out_of_range_index_names_the_file_and_face(tmp_path, bad, face, line):
    faces = [" ".join(map(str, f)) for f in TET_F]
    faces[1] = f"1 2 {bad}"
    p = _write(tmp_path, "oor.obj", TET_V + "".join(f"f {f}\n" for f in faces))
    with pytest.raises(MeshError) as e:
        vs.load(p)
    msg = str(e.value)
    assert "oor.obj" in msg and f"face {face} (line {line})" in msg, msg


def test_a_relative_index_before_enough_vertices_is_refused(tmp_path):
    p = _write(tmp_path, "early.obj", "v 0 0 0\nv 1 0 0\nf 1 2 -3\n")
    with pytest.raises(MeshError, match=r"early\.obj.*face 1 \(line 3\).*relative index -3"):
        vs.load(p)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_non_finite_vertex_names_the_file_and_vertex(tmp_path, value):
    p = _write(tmp_path, "nan.obj", TET_V.replace("v 0 1 0", f"v 0 {value} 0")
               + "".join(f"f {a} {b} {c}\n" for a, b, c in TET_F))
    with pytest.raises(MeshError) as e:
        vs.load(p)
    msg = str(e.value)
    assert "nan.obj" in msg and "vertex 3 (line 3)" in msg and "non-finite" in msg, msg
    assert "data must be finite" not in msg


def test_non_finite_vertex_in_another_format_names_the_vertex(tmp_path):
    off = tmp_path / "nan.off"
    off.write_text("OFF\n4 4 0\n0 0 0\n1 0 0\n0 nan 0\n0 0 1\n"
                   + "".join(f"3 {a - 1} {b - 1} {c - 1}\n" for a, b, c in TET_F))
    with pytest.raises(MeshError) as e:
        vs.load(off)
    msg = str(e.value)
    assert "nan.off" in msg and "vertex 2" in msg, msg


def test_a_malformed_line_is_a_mesh_error(tmp_path):
    with pytest.raises(MeshError, match=r"bad\.obj.*line 2"):
        vs.load(_write(tmp_path, "bad.obj", "v 0 0 0\nv 1 zero 0\n"))
    with pytest.raises(MeshError, match=r"bad2\.obj.*line 5.*x"):
        vs.load(_write(tmp_path, "bad2.obj", TET_V + "f 1 2 x\n"))
