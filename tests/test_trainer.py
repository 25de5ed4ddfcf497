"""The palpation trainer's cases and scores (no server, no browser)."""
import json

import numpy as np
import pytest

import volspring as vs
from volspring.apps import trainer as T
from volspring.apps.trainer.surface import _closest_on_triangles, closest_points, inside


def _case(lumps, shape="dome", E=3000.0):
    return dict(format=T.CASE_FORMAT, version=T.CASE_VERSION, shape=shape, material=dict(E=E, nu=0.45),
                lumps=lumps)


# ---------------------------------------------------------------- surface geometry

def test_closest_points_match_a_brute_force_over_every_triangle():
    mesh = vs.shapes.breast()
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    rng = np.random.default_rng(3)
    P = rng.uniform(V.min(0) - 0.01, V.max(0) + 0.01, size=(40, 3))
    d, q = closest_points(P, V, F)
    for p, dk in zip(P, d):
        all_q = _closest_on_triangles(np.broadcast_to(p, (len(F), 3)), V[F[:, 0]], V[F[:, 1]], V[F[:, 2]])
        assert dk == pytest.approx(np.linalg.norm(all_q - p, axis=1).min(), abs=1e-12)
    assert np.allclose(np.linalg.norm(q - P, axis=1), d)


def test_inside_and_distance_on_a_sphere():
    R = 0.05
    mesh = vs.shapes.icosphere(subdivisions=4, radius=R)
    rng = np.random.default_rng(1)
    P = rng.uniform(-0.07, 0.07, size=(200, 3))
    r = np.linalg.norm(P, axis=1)
    keep = np.abs(r - R) > 2e-3  # the polyhedron lies within its chord sag (0.3 mm here) of the sphere
    assert np.array_equal(inside(P[keep], mesh.vertices, mesh.faces), r[keep] < R)
    d, _ = closest_points(P[keep], mesh.vertices, mesh.faces)
    assert np.allclose(d, np.abs(r[keep] - R), atol=4e-4)


# ---------------------------------------------------------------- random cases

@pytest.mark.parametrize("shape", ["anatomical", "dome"])
def test_random_cases_keep_their_promises(shape):
    mesh, fixed = T.shape_mesh(shape)
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    skin = T.case.palpable_faces(F, fixed)
    for seed in range(2):
        c = T.random_case(seed, shape=shape)
        assert 1 <= len(c["lumps"]) <= 3 and c["seed"] == seed
        T.validate_case(json.loads(json.dumps(c)), geometry=True)
        centers = np.array([l["center"] for l in c["lumps"]])
        radii = np.array([l["radius"] for l in c["lumps"]])
        depth = closest_points(centers, V, skin)[0] - radii
        wall = closest_points(centers, V, F)[0] - radii
        assert np.all(inside(centers, V, F))
        assert np.all((depth >= T.DEPTH_RANGE[0] - 1e-5) & (depth <= T.DEPTH_RANGE[1] + 1e-5)), depth
        assert np.all(wall >= T.placement.WALL_CLEARANCE - 1e-5), wall
        assert np.all((radii >= T.RADIUS_RANGE[0]) & (radii <= T.RADIUS_RANGE[1]))
        ratio = np.array([l["E"] for l in c["lumps"]]) / c["material"]["E"]
        assert np.all((ratio >= 3.0 - 1e-3) & (ratio <= 10.0 + 1e-3)), ratio
        got = [x["depth_m"] for x in T.lump_depths(c)]
        assert np.allclose(got, depth, atol=1e-4)  # centres are rounded to 0.01 mm
    assert T.random_case(1, shape=shape) == c  # seeded: the same seed, the same case
    assert T.random_case(2, shape=shape) != c


def test_too_many_lumps_is_a_clear_error():
    with pytest.raises(T.CaseError, match="no room"):
        T.random_case(0, n_lumps=8, shape="dome")


# ---------------------------------------------------------------- validation

@pytest.mark.parametrize("change, words", [
    (dict(format="other"), "not a volspring case"),
    (dict(version=2), "version 2 is not supported"),
    (dict(shape="cube"), "'shape' must be"),
    (dict(material={"E": -3}), "material.E"),
    (dict(material={"E": 3000, "nu": 0.5}), "material.nu"),
    (dict(lumps=[]), "1 to 8 lumps"),
    (dict(lumps=[{"center": [0, 0], "radius": 0.01, "E": 1e4}]), "lumps\\[0\\].center"),
    (dict(lumps=[{"center": [0, 0, 0.03], "radius": 0.0, "E": 1e4}]), "lumps\\[0\\].radius"),
    (dict(lumps=[{"center": [0, 0, 0.03], "radius": 0.01}]), "needs 'E'"),
    (dict(lumps=[{"center": [0, 0, "x"], "radius": 0.01, "E": 1e4}]), "must be a number"),
    (dict(seed=-1), "'seed'"),
    (dict(extra=1), "unknown case fields"),
])
def test_bad_cases_say_what_is_wrong(change, words):
    c = _case([{"center": [0, 0, 0.03], "radius": 0.01, "E": 1e4}])
    c.update(change)
    with pytest.raises(T.CaseError, match=words):
        T.validate_case(c)


def test_geometry_check_refuses_lumps_outside_or_overlapping():
    with pytest.raises(T.CaseError, match="reaches .* out of the tissue"):
        T.validate_case(_case([{"center": [0, 0, 0.06], "radius": 0.01, "E": 1e4}]), geometry=True)
    with pytest.raises(T.CaseError, match="outside the tissue"):
        T.validate_case(_case([{"center": [0, 0, 0.2], "radius": 0.01, "E": 1e4}]), geometry=True)
    with pytest.raises(T.CaseError, match="overlap"):
        T.validate_case(_case([{"center": [0, 0, 0.03], "radius": 0.01, "E": 1e4},
                               {"center": [0.015, 0, 0.03], "radius": 0.01, "E": 1e4}]), geometry=True)
    ok = T.validate_case(_case([{"center": [0, 0, 0.03], "radius": [0.01, 0.008, 0.006], "E": 1e4}]),
                         geometry=True)
    assert ok["lumps"][0]["radius"] == [0.01, 0.008, 0.006]


def test_save_and_load_round_trip(tmp_path):
    c = T.random_case(5)
    p = T.save_case(c, tmp_path / "case.json")
    assert T.load_case(p) == c
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(T.CaseError, match="is not JSON"):
        T.load_case(tmp_path / "bad.json")


# ---------------------------------------------------------------- scoring

def _two_lumps():
    c = _case([{"center": [0.0, 0.0, 0.03], "radius": 0.01, "E": 1e4},
               {"center": [0.04, 0.0, 0.02], "radius": 0.005, "E": 1e4}])
    surface = [[0.0, 0.0, 0.065], [0.05, 0.0, 0.04]]
    return c, surface


def test_marks_on_the_lumps_are_hits_with_their_distance():
    c, s = _two_lumps()
    marks = [[0.0, 0.003, 0.065], [0.05, 0.004, 0.04]]
    r = T.score_marks(c, marks, s, depths=[0.02, 0.015], time_s=42.0, peak_force_N=1.5)
    assert (r["hits"], r["misses"], r["false_marks"]) == (2, 0, 0)
    assert r["mean_error_m"] == pytest.approx(0.0035) and r["max_error_m"] == pytest.approx(0.004)
    assert r["time_s"] == 42.0 and r["peak_force_N"] == 1.5
    assert [l["mark"] for l in r["lumps"]] == [0, 1]


def test_the_reach_is_radius_plus_tolerance():
    c, s = _two_lumps()
    reach = 0.005 + T.HIT_TOLERANCE  # the second lump
    inside_reach = T.score_marks(c, [[0.05 + reach - 1e-4, 0.0, 0.04]], s)
    outside_reach = T.score_marks(c, [[0.05 + reach + 1e-4, 0.0, 0.04]], s)
    assert inside_reach["hits"] == 1 and inside_reach["lumps"][1]["found"]
    assert (outside_reach["hits"], outside_reach["misses"], outside_reach["false_marks"]) == (0, 2, 1)


def test_each_lump_counts_once_and_pairing_maximises_hits():
    c, s = _two_lumps()
    twice = T.score_marks(c, [[0.0, 0.0, 0.065], [0.0, 0.002, 0.065]], s)
    assert (twice["hits"], twice["misses"], twice["false_marks"]) == (1, 1, 1)
    # skin points 30 mm apart on x, reaches 20 mm (lump 0) and 15 mm (lump 1):
    # mark A (x = 18 mm) is nearer lump 1 but within lump 0's reach, mark B
    # (x = 40 mm) reaches only lump 1; greedy nearest pairing would give one
    # hit (A-1, then B finds nothing), the best pairing two (A-0, B-1)
    s = [[0.0, 0.0, 0.0], [0.03, 0.0, 0.0]]
    r = T.score_marks(c, [[0.018, 0.0, 0.0], [0.04, 0.0, 0.0]], s)
    assert r["hits"] == 2 and r["lumps"][0]["mark"] == 0 and r["lumps"][1]["mark"] == 1
    assert r["mean_error_m"] == pytest.approx(0.014)


def test_no_marks_scores_all_misses():
    c, s = _two_lumps()
    r = T.score_marks(c, [], s)
    assert (r["hits"], r["misses"], r["false_marks"], r["mean_error_m"]) == (0, 2, 0, None)


# ---------------------------------------------------------------- the anatomical shape

def test_anatomical_breast_is_a_closed_surface_no_larger_than_the_dome():
    a, d = vs.shapes.breast_anatomical(), vs.shapes.breast()
    vs.check(a)
    assert len(a.vertices) <= len(d.vertices)
    top = np.asarray(a.vertices)[:, 2].max() - np.asarray(d.vertices)[:, 2].max()
    assert top == pytest.approx(0.005, abs=1e-9)  # the nipple stands on the apex
    areola = vs.shapes.areola_nodes(a)
    assert 20 < areola.sum() < 200 and not np.any(areola & vs.shapes.base_nodes(a))


# ---------------------------------------------------------------- the force to feel a lump

def test_a_shallow_stiff_lump_is_felt_and_no_lump_is_not():
    from volspring.apps.trainer.feel import FEEL_THRESHOLD, force_to_feel
    m = vs.shapes.cube(n=8, size=0.05)
    z = np.asarray(m.vertices)[:, 2]
    plain = vs.Model(m, vs.Material(3000.0, 0.45, 0.5), fixed=z < z.min() + 1e-6)
    top = (0.0, 0.0, 0.025)
    shallow = plain.with_inclusions([vs.Inclusion((0.0, 0.0, 0.012), 0.006, 30000.0)])
    r = force_to_feel(shallow, plain, top)
    assert r["felt"] and r["needed_N"] == r["rows"][-1]["force_with_N"]
    assert r["rows"][-1]["ratio"] >= 1 + FEEL_THRESHOLD
    same = force_to_feel(plain, plain, top)
    assert not same["felt"] and same["needed_N"] is None
    assert [row["ratio"] for row in same["rows"]] == [1.0, 1.0, 1.0]
