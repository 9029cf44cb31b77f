"""The six local features and the quality q: analytic cases, vectorisation, validation."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from graspsearch.features import PAPER_QUALITY, QualityParams, primary_features, quality
from graspsearch.mesh import Mesh
from graspsearch.objects import box, sphere
from graspsearch.result import FEATURE_NAMES

BOX = box(size=(0.06, 0.05, 0.07))  # cog at (0, 0, 3.5 cm), grid steps 6, 5 and 7 mm
SPHERE = sphere()  # radius 3 cm, centre (0, 0, 3 cm)


def _at(mesh, p):
    """Id of the vertex at point p (metres), which must exist."""
    d = np.linalg.norm(mesh.vertices - np.asarray(p), axis=1)
    k = int(np.argmin(d))
    assert d[k] < 1e-9, p
    return k


def test_opposite_box_face_centres_score_one():
    i, j = _at(BOX, (0, -0.025, 0.035)), _at(BOX, (0, 0.025, 0.035))
    q, primary, norm = quality(BOX, [i], [j], explain=True)
    assert q[0] > 0.9999
    for name in FEATURE_NAMES:
        assert primary[name][0] == pytest.approx(0.0, abs=1e-9), name
        assert norm[name][0] > 0.9999, name


def test_a_pair_on_one_face_scores_near_zero():
    i, j = _at(BOX, (0, -0.025, 0.035)), _at(BOX, (0.012, -0.025, 0.035))
    q, primary, _ = quality(BOX, [i], [j], PAPER_QUALITY, explain=True)
    assert q[0] < 1e-6
    # the normals are parallel, both at 90 deg to the contact line
    assert primary["opposite"][0] == pytest.approx(math.hypot(math.pi / 2, math.pi / 2), abs=1e-9)
    assert primary["friction"][0] == QualityParams().friction_cap
    # the calibrated spreads are wider, but such a pair stays far below q_min
    assert quality(BOX, [i], [j])[0] < 0.05


def test_a_pair_wider_than_the_opening_scores_near_zero():
    wide = box(size=(0.12, 0.05, 0.07))
    i, j = _at(wide, (-0.06, 0, 0.035)), _at(wide, (0.06, 0, 0.035))
    q, primary, norm = quality(wide, [i], [j], explain=True)
    assert primary["opening"][0] == pytest.approx(0.12 - 0.08)
    assert norm["opening"][0] < 1e-6 and q[0] < 1e-6
    assert norm["opposite"][0] > 0.9999 and norm["torque"][0] > 0.9999
    # the same pair is perfect for a gripper that opens 15 cm
    assert quality(wide, [i], [j], QualityParams(max_opening=0.15))[0] > 0.9999
    # a minimum opening 1 cm wider than the pair: the shortfall counts, sigma_opening = 5 mm
    narrow = QualityParams(min_opening=0.13, max_opening=0.15)
    assert quality(wide, [i], [j], narrow)[0] == pytest.approx(math.exp(-((0.01 / 0.005) ** 2)))


def test_torque_grows_with_distance_from_the_cog():
    # opposite pairs across the 5 cm faces, shifted along x by 0, 0.6, 1.2, 1.8, 2.4 cm: the grasp axis
    # is parallel to y, so the cog's distance from it is exactly the shift
    shifts = np.array([0.0, 0.006, 0.012, 0.018, 0.024])
    i = [_at(BOX, (s, -0.025, 0.035)) for s in shifts]
    j = [_at(BOX, (s, 0.025, 0.035)) for s in shifts]
    q, primary, norm = quality(BOX, i, j, explain=True)
    assert np.allclose(primary["torque"], shifts, atol=1e-9)
    assert np.all(np.diff(norm["torque"]) < 0) and np.all(np.diff(q) < 0)
    assert np.allclose(norm["torque"], np.exp(-(shifts**2) / QualityParams().sigma_torque ** 2))


def test_sphere_chord_angles_give_opposite_and_friction_analytically():
    # two equator vertices at central angle theta: each normal makes (pi - theta) / 2 with the chord
    eq = np.flatnonzero(np.abs(SPHERE.vertices[:, 2] - 0.03) < 1e-12)
    phi = np.arctan2(SPHERE.vertices[eq, 1], SPHERE.vertices[eq, 0])
    a = eq[np.argmin(np.abs(phi))]
    others = eq[eq != a]
    theta = np.abs(np.angle(np.exp(1j * (phi[np.isin(eq, others)] - phi[eq == a]))))
    mu = 0.5
    _, primary, _ = quality(SPHERE, np.full(len(others), a), others, QualityParams(mu=mu), explain=True)
    alpha = (np.pi - theta) / 2
    assert np.allclose(primary["opposite"], np.sqrt(2) * alpha, atol=1e-6)
    expect = np.minimum(np.tan(alpha) / mu, QualityParams().friction_cap)
    assert np.allclose(primary["friction"], expect, rtol=1e-6, atol=1e-6)


def test_friction_counts_the_worse_contact_and_mu():
    i, j = _at(BOX, (0, -0.025, 0.035)), _at(BOX, (0.006, 0.025, 0.035))
    _, p1, _ = quality(BOX, [i], [j], QualityParams(mu=0.5), explain=True)
    _, p2, _ = quality(BOX, [i], [j], QualityParams(mu=1.0), explain=True)
    # both normals make atan(0.6 / 5) with the contact line
    assert p1["friction"][0] == pytest.approx((0.006 / 0.05) / 0.5)
    assert p2["friction"][0] == pytest.approx(p1["friction"][0] / 2)


def test_height_is_the_finger_clearance_missing_above_the_base_plane():
    # pairs across y (a level closing axis) at z = 3.5, 1.4 and 0 cm, for a hand whose fingers reach
    # 12 mm beyond the pads and keep 3 mm above the plane: 15 mm are needed below the contacts
    hand = QualityParams(clear_tip=0.012, clear_side=0.017, clear_margin=0.003)
    zs = [0.035, 0.014, 0.0]
    i = [_at(BOX, (0, -0.025, z)) for z in zs]
    j = [_at(BOX, (0, 0.025, z)) for z in zs]
    _, primary, norm = quality(BOX, i, j, hand, explain=True)
    assert np.allclose(primary["height"], [0.0, 0.001, 0.015], atol=1e-9)
    assert norm["height"][1] == pytest.approx(math.exp(-((0.001 / hand.sigma_height) ** 2)))
    # a closing axis tilted by 45 deg: the lower finger's thickness hangs below its contact too
    lo, hi = _at(BOX, (0, -0.025, 0.014)), _at(BOX, (0, 0.025, 0.063))
    _, tilted, _ = quality(BOX, [lo], [hi], hand, explain=True)
    sin_t = 0.049 / math.hypot(0.05, 0.049)
    need = 0.012 * math.sqrt(1 - sin_t**2) + 0.017 * sin_t + 0.003
    assert tilted["height"][0] == pytest.approx(need - 0.014)
    # the paper's measure in object heights: half the 7 cm box, the lower contact decides
    _, paper, _ = quality(BOX, i, j, PAPER_QUALITY, explain=True)
    assert np.allclose(paper["height"], [0.0, 0.021, 0.035], atol=1e-9)


def test_a_contact_at_a_crease_counts_its_normal_cone():
    # the box's vertical edges: averaged normals point diagonally, so a squeeze across two opposite
    # edges looks opposed; the cone (at least 45 deg, half the dihedral) says a flat pad there turns it
    faceted = Mesh.from_arrays(BOX.vertices, BOX.faces, base_z=0.0)  # cones from the faces
    a, b = _at(faceted, (-0.03, -0.025, 0.035)), _at(faceted, (0.03, 0.025, 0.035))
    assert (faceted.normal_cone[[a, b]] >= math.pi / 4 - 1e-9).all()
    q_smooth, p_smooth, _ = quality(BOX, [a], [b], explain=True)
    q_cone, p_cone, _ = quality(faceted, [a], [b], explain=True)
    assert p_smooth["friction"][0] < 1.0 and q_smooth[0] > 0.95  # inside the cone: looks like a grasp
    assert p_cone["friction"][0] >= math.tan(math.pi / 4) / QualityParams().mu
    assert q_cone[0] < 0.95
    # face centres are flat: no cone, the same quality as without
    i, j = _at(faceted, (0, -0.025, 0.035)), _at(faceted, (0, 0.025, 0.035))
    assert faceted.normal_cone[[i, j]] == pytest.approx([0.0, 0.0], abs=1e-9)
    assert quality(faceted, [i], [j])[0] == pytest.approx(quality(BOX, [i], [j])[0])


def test_concavity_feature_follows_the_mesh_concavity():
    from graspsearch.objects import aso

    m = aso()
    c = np.maximum(m.concavity, 0)
    i = np.argsort(-c)[:5]
    j = np.argsort(c)[:5]
    _, primary, norm = quality(m, i, j, explain=True)
    assert np.allclose(primary["concavity"], np.hypot(c[i], c[j]))
    assert np.all(norm["concavity"] < 1.0)
    s = QualityParams().sigma_concavity
    assert np.allclose(norm["concavity"], np.exp(-(c[i] ** 2 + c[j] ** 2) / s**2))


def test_quality_is_the_product_of_normalised_features_and_symmetric():
    rng = np.random.default_rng(3)
    i = rng.integers(0, BOX.n_vertices, 500)
    j = (i + rng.integers(1, BOX.n_vertices, 500)) % BOX.n_vertices
    q, primary, norm = quality(BOX, i, j, explain=True)
    prod = np.prod([norm[n] for n in FEATURE_NAMES], axis=0)
    assert np.allclose(q, prod, rtol=1e-9, atol=1e-300)
    assert np.allclose(quality(BOX, j, i), q, rtol=1e-9, atol=1e-300)
    assert set(primary) == set(norm) == set(FEATURE_NAMES)
    # vectorised = one pair at a time
    singles = np.array([quality(BOX, [a], [b])[0] for a, b in zip(i[:20], j[:20], strict=True)])
    assert np.array_equal(singles, q[:20])
    assert np.array_equal(primary_features(BOX, i, j)["torque"], primary["torque"])


@settings(max_examples=60, deadline=None)
@given(st.integers(0, SPHERE.n_vertices - 1), st.integers(1, SPHERE.n_vertices - 1))
def test_quality_lies_in_the_unit_interval(a, step):
    b = (a + step) % SPHERE.n_vertices
    q = quality(SPHERE, [a], [b])[0]
    assert 0.0 < q <= 1.0


@pytest.mark.parametrize(
    ("i", "j", "words"),
    [
        ([0, 1], [2], "same shape"),
        ([0], [10**6], "j holds vertex indices outside"),
        ([-1], [3], "i holds vertex indices outside"),
        ([0.5], [3], "i must be integer"),
        ([4], [4], "two different vertices"),
    ],
)
def test_invalid_pairs_raise_value_errors_naming_the_field(i, j, words):
    with pytest.raises(ValueError, match=words):
        quality(BOX, i, j)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"sigma_torque": 0.0}, "sigma_torque"),
        ({"sigma_opposite": float("nan")}, "sigma_opposite"),
        ({"mu": 0.0}, "mu"),
        ({"min_opening": 0.09}, "min_opening"),
        ({"friction_cap": -1.0}, "friction_cap"),
        ({"clear_tip": -0.01}, "clear_tip"),
    ],
)
def test_invalid_parameters_raise_value_errors_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        QualityParams(**kwargs)
