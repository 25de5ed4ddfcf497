import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest

from volspring import shapes
from volspring.geometry.mesh import (
    Mesh,
    MeshError,
    TimeSeriesWriter,
    check,
    check_report,
    load,
    merge_vertices,
    refine_region,
    repair,
    save,
)


def tetra() -> Mesh:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return Mesh(v, f)


@pytest.fixture
def sphere() -> Mesh:
    return shapes.icosphere(2, radius=1.0)


def raises_with(mesh, *words):
    with pytest.raises(MeshError) as exc:
        check(mesh)
    msg = str(exc.value)
    for w in words:
        assert w in msg, msg
    return msg


# ---------------------------------------------------------------- properties
def test_properties():
    m = tetra()
    assert m.n_vertices == 4 and m.n_faces == 4
    assert m.volume == pytest.approx(1 / 6)
    assert m.area == pytest.approx(1.5 + np.sqrt(3) / 2)
    np.testing.assert_array_equal(m.edges, [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
    np.testing.assert_allclose(m.face_normals[0], [0, 0, -1])
    np.testing.assert_allclose(m.bounds, [[0, 0, 0], [1, 1, 1]])
    assert m.vertices.dtype == np.float64 and m.faces.dtype == np.int64
    check(m)


def test_copy_translated_scaled():
    m = tetra()
    c = m.copy()
    c.vertices[0, 0] = 5
    assert m.vertices[0, 0] == 0
    t = m.translated([1, 2, 3])
    np.testing.assert_allclose(t.vertices, m.vertices + [1, 2, 3])
    assert t.volume == pytest.approx(m.volume)
    s = m.scaled(2.0)
    assert s.volume == pytest.approx(8 * m.volume)
    mirrored = m.scaled([-1, 1, 1])
    assert mirrored.volume == pytest.approx(m.volume)  # faces reversed: still outward
    check(mirrored)


def test_bad_shapes_rejected():
    with pytest.raises(MeshError, match="shape"):
        Mesh(np.zeros((4, 2)), [[0, 1, 2]])
    with pytest.raises(MeshError, match="triangles"):
        Mesh(np.zeros((4, 3)), [[0, 1, 2, 3]])


# ---------------------------------------------------------------- check: one bad mesh each
def test_good_meshes_pass(sphere):
    assert check(sphere) is None
    assert check_report(sphere) == []


def test_open(sphere):
    m = Mesh(sphere.vertices, sphere.faces[1:])
    a, b, c = sphere.faces[0]
    msg = raises_with(m, "open boundary", "3 edges")
    assert f"({min(a, b)}, {max(a, b)})" in msg or f"({min(b, c)}, {max(b, c)})" in msg


def test_non_manifold_edge(sphere):
    # a fin: an extra face on an existing edge, to a new vertex
    v = np.vstack([sphere.vertices, [[3.0, 3.0, 3.0]]])
    a, b, _ = sphere.faces[0]
    f = np.vstack([sphere.faces, [[a, b, len(v) - 1]]])
    raises_with(Mesh(v, f), "non-manifold edges", f"({min(a, b)}, {max(a, b)})")


def test_non_manifold_vertex():
    # two tetrahedra touching at one vertex
    t = tetra()
    v = np.vstack([t.vertices, -t.vertices[1:]])
    f2 = t.faces.copy()
    f2 = np.where(f2 == 0, 0, f2 + 3)[:, ::-1]  # mirrored copy sharing vertex 0, reversed
    m = Mesh(v, np.vstack([t.faces, f2]))
    raises_with(m, "non-manifold vertices", "vertices 0")


def test_inconsistent_orientation(sphere):
    f = sphere.faces.copy()
    f[7] = f[7, ::-1]
    raises_with(Mesh(sphere.vertices, f), "inconsistent orientation", "faces", "repair")


def test_inward(sphere):
    raises_with(Mesh(sphere.vertices, sphere.faces[:, ::-1]), "inward orientation", "negative", "repair")


def test_degenerate_repeated_index(sphere):
    f = np.vstack([sphere.faces, [[0, 0, 1]]])
    raises_with(Mesh(sphere.vertices, f), "degenerate faces", "repeated", str(len(f) - 1))


def test_degenerate_zero_area():
    t = tetra()
    # a zero-area face at a new vertex on edge 0-1, splitting the two faces next to it
    v = np.vstack([t.vertices, [[0.5, 0, 0]]])
    f = np.array([[0, 2, 4], [4, 2, 1], [0, 4, 3], [4, 1, 3], [0, 3, 2], [1, 2, 3], [0, 4, 1]])
    msg = raises_with(Mesh(v, f), "degenerate faces", "zero or near-zero area", "6")
    assert "repair" in msg


def test_duplicate_faces(sphere):
    f = np.vstack([sphere.faces, sphere.faces[5][[1, 2, 0]]])
    raises_with(Mesh(sphere.vertices, f), "duplicate faces", f"(5, {len(f) - 1})")


def test_nan(sphere):
    v = sphere.vertices.copy()
    v[3, 1] = np.nan
    v[9, 0] = np.inf
    raises_with(Mesh(v, sphere.faces), "non-finite", "3, 9")


def test_out_of_range(sphere):
    f = sphere.faces.copy()
    f[4, 2] = sphere.n_vertices
    f[6, 0] = -1
    raises_with(Mesh(sphere.vertices, f), "out of range", "faces 4:", "6:")


def test_unreferenced(sphere):
    v = np.vstack([sphere.vertices, [[9.0, 9.0, 9.0]]])
    raises_with(Mesh(v, sphere.faces), "unreferenced vertices", str(len(v) - 1))


def test_two_components(sphere):
    other = sphere.translated([5, 0, 0])
    m = Mesh(np.vstack([sphere.vertices, other.vertices]),
             np.vstack([sphere.faces, other.faces + sphere.n_vertices]))
    raises_with(m, "more than one connected component", "2 separate pieces")


def test_report_lists_all_problems(sphere):
    f = sphere.faces.copy()
    f[7] = f[7, ::-1]
    f = np.vstack([f, f[3]])
    v = np.vstack([sphere.vertices, [[9.0, 9.0, 9.0]]])
    report = check_report(Mesh(v, f))
    kinds = " ".join(report)
    for w in ("duplicate faces", "unreferenced", "inconsistent orientation"):
        assert w in kinds
    with pytest.raises(MeshError, match="problems with the mesh"):
        check(Mesh(v, f))


# ---------------------------------------------------------------- repair
def test_repair_flipped_faces(sphere):
    f = sphere.faces.copy()
    rng = np.random.default_rng(1)
    flip = rng.random(len(f)) < 0.3
    f[flip] = f[flip][:, ::-1]
    r = repair(Mesh(sphere.vertices, f))
    check(r)
    assert r.volume == pytest.approx(sphere.volume)
    r2 = repair(Mesh(sphere.vertices, sphere.faces[:, ::-1]))
    assert r2.volume == pytest.approx(sphere.volume)


def test_repair_soup(sphere):
    # every face with its own three vertices, like an STL file
    soup = Mesh(sphere.vertices[sphere.faces.ravel()], np.arange(3 * sphere.n_faces).reshape(-1, 3))
    msg = raises_with(soup, "open boundary", "same position", "repair")
    assert "merge" in msg
    r = repair(soup)
    check(r)
    assert r.n_vertices == sphere.n_vertices
    assert r.volume == pytest.approx(sphere.volume)


def test_repair_drops_degenerate_duplicate_unreferenced(sphere):
    v = np.vstack([sphere.vertices, [[9.0, 9.0, 9.0]]])
    f = np.vstack([sphere.faces, [[0, 0, 1]], sphere.faces[2][[2, 0, 1]]])
    r = repair(Mesh(v, f))
    check(r)
    assert r.n_vertices == sphere.n_vertices and r.n_faces == sphere.n_faces


def test_repair_fills_triangle_hole(sphere):
    r = repair(Mesh(sphere.vertices, sphere.faces[1:]))
    check(r)
    assert r.n_faces == sphere.n_faces
    assert r.volume == pytest.approx(sphere.volume)


def test_repair_refuses_open_and_non_manifold(sphere):
    # a large hole: remove all faces around vertex 0
    keep = ~np.any(sphere.faces == 0, axis=1)
    keep &= ~np.any(np.isin(sphere.faces, sphere.faces[~keep].ravel()), axis=1)
    with pytest.raises(MeshError, match="cannot repair: open boundary"):
        repair(Mesh(sphere.vertices, sphere.faces[keep]))
    v = np.vstack([sphere.vertices, [[3.0, 3.0, 3.0]]])
    a, b, _ = sphere.faces[0]
    with pytest.raises(MeshError, match="cannot repair: non-manifold"):
        repair(Mesh(v, np.vstack([sphere.faces, [[a, b, len(v) - 1]]])))
    bad = sphere.vertices.copy()
    bad[0] = np.nan
    with pytest.raises(MeshError, match="non-finite"):
        repair(Mesh(bad, sphere.faces))


def test_merge_vertices_tolerance():
    t = tetra()
    v = np.vstack([t.vertices, t.vertices[:1] + 1e-12])
    m = merge_vertices(Mesh(v, np.vstack([t.faces, [[4, 1, 2]]])))
    assert m.n_vertices == 4
    assert m.faces[-1].tolist() == [0, 1, 2]


# ---------------------------------------------------------------- I/O
@pytest.mark.parametrize("ext", ["obj", "stl", "ply", "off", "vtu"])
def test_round_trip(tmp_path, ext):
    m = shapes.cube(4)
    path = tmp_path / f"cube.{ext}"
    save(m, path)
    if ext == "vtu":
        r = meshio.read(path)
        assert len(r.points) == m.n_vertices
        return
    back = load(path)
    assert back.n_vertices == m.n_vertices  # STL: merged back to shared vertices
    assert back.n_faces == m.n_faces
    assert back.volume == pytest.approx(m.volume, rel=1e-6)  # STL stores float32


def test_stl_ascii_and_binary(tmp_path):
    m = shapes.icosphere(2, radius=0.05)
    for binary in (True, False):
        p = tmp_path / f"s{int(binary)}.stl"
        save(m, p, binary=binary)
        back = load(p)
        assert back.n_vertices == m.n_vertices
        assert back.volume == pytest.approx(m.volume, rel=1e-5)


def test_load_quads_obj(tmp_path):
    p = tmp_path / "quad_cube.obj"
    lines = [f"v {x} {y} {z}" for x in (0, 1) for y in (0, 1) for z in (0, 1)]
    # vertex i = 4x + 2y + z, 1-based; quads counter-clockwise seen from outside
    quads = [(1, 2, 4, 3), (5, 7, 8, 6), (1, 5, 6, 2), (3, 4, 8, 7), (1, 3, 7, 5), (2, 6, 8, 4)]
    lines += ["f " + " ".join(map(str, q)) for q in quads]
    p.write_text("\n".join(lines) + "\n")
    m = load(p)
    assert m.n_faces == 12 and m.n_vertices == 8
    assert m.volume == pytest.approx(1.0)


def test_load_checks_and_hints(tmp_path, sphere):
    p = tmp_path / "inward.obj"
    save(Mesh(sphere.vertices, sphere.faces[:, ::-1]), p)
    with pytest.raises(MeshError, match="inward orientation") as exc:
        load(p)
    assert "repair with volspring.repair" in str(exc.value)
    m = load(p, check=False)
    assert m.volume < 0
    check(repair(m))


def test_load_errors(tmp_path):
    with pytest.raises(MeshError, match=r"unknown extension.*\.obj"):
        load(tmp_path / "x.xyz")
    with pytest.raises(MeshError, match="no such file"):
        load(tmp_path / "missing.stl")
    bad = tmp_path / "bad.ply"
    bad.write_text("this is not a ply file\n")
    with pytest.raises(MeshError, match="cannot read") as exc:
        load(bad)
    assert str(bad) in str(exc.value) and ".off" in str(exc.value)


def test_save_point_data(tmp_path):
    m = shapes.cube(3)
    disp = np.tile([0.0, 0.0, 0.001], (m.n_vertices, 1))
    p = tmp_path / "d.vtu"
    save(m, p, point_data={"displacement": disp, "pressure": np.arange(m.n_vertices, dtype=float)})
    r = meshio.read(p)
    np.testing.assert_allclose(r.point_data["displacement"], disp)
    np.testing.assert_allclose(r.point_data["pressure"], np.arange(m.n_vertices))
    save(m, tmp_path / "d.ply", point_data={"displacement": disp})
    r = meshio.read(tmp_path / "d.ply")
    np.testing.assert_allclose(r.point_data["displacement_z"], 0.001)
    with pytest.warns(UserWarning, match="cannot store point data"):
        save(m, tmp_path / "d.stl", point_data={"displacement": disp})
    with pytest.raises(MeshError, match="expected"):
        save(m, p, point_data={"bad": np.zeros(3)})


def test_time_series_pvd(tmp_path):
    m = shapes.cube(3)
    times = [0.0, 0.01, 0.02]
    with TimeSeriesWriter(tmp_path / "run.pvd", m) as w:
        for k, t in enumerate(times):
            x = m.vertices + [0, 0, 0.001 * k]
            w.write(t, x, {"speed": np.full(m.n_vertices, float(k))})
    assert w.path.suffix == ".pvd" and w.format == "pvd"
    root = ET.parse(w.path).getroot()
    assert root.get("type") == "Collection"
    ds = root.find("Collection").findall("DataSet")
    assert [float(d.get("timestep")) for d in ds] == times
    for k, d in enumerate(ds):
        r = meshio.read(w.path.parent / d.get("file"))
        np.testing.assert_allclose(r.points, m.vertices + [0, 0, 0.001 * k])
        np.testing.assert_allclose(r.point_data["speed"], k)
        np.testing.assert_allclose(r.point_data["displacement"][:, 2], 0.001 * k)
        assert r.cells_dict["triangle"].shape == m.faces.shape


def test_time_series_xdmf_or_fallback(tmp_path):
    m = shapes.cube(2)
    try:
        import h5py  # noqa: F401

        have_h5py = True
    except ImportError:
        have_h5py = False
    if have_h5py:
        w = TimeSeriesWriter(tmp_path / "run.xdmf", m)
    else:
        with pytest.warns(UserWarning, match="h5py"):
            w = TimeSeriesWriter(tmp_path / "run.xdmf", m)
    with w:
        w.write(0.0)
        w.write(0.5, m.vertices * 1.01)
    if have_h5py:
        assert w.format == "xdmf"
        with meshio.xdmf.TimeSeriesReader(str(w.path)) as r:
            points, cells = r.read_points_cells()
            assert r.num_steps == 2
            t, pd, _ = r.read_data(1)
            assert t == 0.5
            np.testing.assert_allclose(pd["displacement"], m.vertices * 0.01)
    else:
        assert w.format == "pvd" and w.path.exists()


# ---------------------------------------------------------------- refinement
def test_refine_region_flat(sphere):
    center = sphere.vertices[0]
    r = refine_region(sphere, center, 0.5)
    check(r)
    assert r.volume == pytest.approx(sphere.volume, rel=1e-12)
    assert r.area == pytest.approx(sphere.area, rel=1e-12)
    np.testing.assert_array_equal(r.vertices[: sphere.n_vertices], sphere.vertices)
    near = lambda m: np.sum(np.linalg.norm(m.vertices - center, axis=1) < 0.5)  # noqa: E731
    assert near(r) > 2 * near(sphere)
    far = lambda m: np.sum(np.linalg.norm(m.vertices - center, axis=1) > 1.0)  # noqa: E731
    assert far(r) == far(sphere)


def test_refine_region_projected(sphere):
    r = refine_region(sphere, [1, 0, 0], 0.6, project=lambda p: p / np.linalg.norm(p, axis=1, keepdims=True))
    check(r)
    np.testing.assert_allclose(np.linalg.norm(r.vertices, axis=1), 1.0, rtol=1e-12)
    assert r.volume > sphere.volume  # closer to the true sphere


def test_refine_region_cube_repeated():
    m = shapes.cube(4, size=0.1)
    for _ in range(3):
        m = refine_region(m, [0.05, 0.0, 0.0], 0.03)
        check(m)
    assert m.volume == pytest.approx(0.1 ** 3, rel=1e-12)
    assert m.n_vertices > shapes.cube(4).n_vertices
    empty = refine_region(m, [10, 10, 10], 0.01)
    assert empty.n_vertices == m.n_vertices


def test_refine_faces_two_split_edges():
    from volspring.geometry.mesh import _half_edges, refine_faces

    m = shapes.cube(4, size=0.1)
    # pick two faces that are not neighbours but share a neighbour: that
    # neighbour gets two split edges (the 1-to-3 case)
    e = np.sort(_half_edges(m.faces), axis=1).reshape(-1, 3, 2)
    edge_sets = [set(map(tuple, x.tolist())) for x in e]
    target = None
    for t in range(m.n_faces):
        nbrs = [g for g in range(m.n_faces) if g != t and edge_sets[g] & edge_sets[t]]
        if len(nbrs) == 3:
            target = (t, nbrs[0], nbrs[1])
            break
    t, a, b = target
    r = refine_faces(m, [a, b])
    check(r)
    split = {*edge_sets[a], *edge_sets[b]}
    n_marked = np.array([len(es & split) for es in edge_sets])
    assert n_marked[t] == 2
    # red faces: 1 -> 4; a face with k split edges: 1 -> 1 + k
    others = np.ones(m.n_faces, dtype=bool)
    others[[a, b]] = False
    assert r.n_faces == m.n_faces + 2 * 3 + n_marked[others].sum()
    assert r.volume == pytest.approx(m.volume, rel=1e-12)
    # face t is now three faces: its two split edges each gained a midpoint
    assert r.n_vertices == m.n_vertices + len(split)
    mask = np.zeros(m.n_faces, dtype=bool)
    mask[[a, b]] = True
    r2 = refine_faces(m, mask)
    np.testing.assert_array_equal(r2.faces, r.faces)


def _latin1_obj(tmp_path):
    """A valid OBJ whose comment is not UTF-8 (volspring's OBJ reader reads
    bytes; meshio refuses it; the trimesh fallback guesses the encoding with
    charset_normalizer)."""
    p = tmp_path / "latin1.obj"
    save(shapes.cube(n=2), tmp_path / "plain.obj")
    p.write_bytes(b"# caf\xe9 \xff\n" + (tmp_path / "plain.obj").read_bytes())
    return p


def test_a_non_utf8_obj_loads_through_the_fallback_reader(tmp_path):
    m = load(_latin1_obj(tmp_path))
    assert m.n_vertices == 26


def test_a_missing_reader_dependency_is_named_with_the_fix(tmp_path, monkeypatch):
    import sys

    from volspring.geometry import mesh as mesh_module

    def no_obj_reader(path):
        raise RuntimeError("off")  # so the fallbacks read the file

    monkeypatch.setattr(mesh_module, "_read_obj", no_obj_reader)
    monkeypatch.setitem(sys.modules, "charset_normalizer", None)
    with pytest.raises(MeshError) as exc:
        load(_latin1_obj(tmp_path))
    msg = str(exc.value)
    assert "'charset_normalizer'" in msg and "pip install charset-normalizer" in msg, msg
