"""Geodesy and frames against textbook values, with pyproj as the oracle."""

import numpy as np
import pyproj
import pytest

from graphmap.geodesy import (EARTH_RATE_RAD_PER_S, WGS84_A_M, WGS84_B_M, LocalFrame, R_bo_from_mount,
                              R_nb_from_euler, check_projected_crs, ecef_to_geodetic, enu_to_ned,
                              euler_from_R_nb, geodetic_to_ecef, ned_to_enu, normal_gravity_m_per_s2, project)

SITE = (29.8030475, 121.5567167, 35.05)


def test_ecef_textbook_points():
    np.testing.assert_allclose(geodetic_to_ecef(0.0, 0.0, 0.0), [WGS84_A_M, 0, 0], atol=1e-6)
    np.testing.assert_allclose(geodetic_to_ecef(90.0, 0.0, 0.0), [0, 0, WGS84_B_M], atol=1e-6)
    np.testing.assert_allclose(geodetic_to_ecef(0.0, 90.0, 100.0), [0, WGS84_A_M + 100, 0], atol=1e-6)


def test_geodetic_ecef_round_trip():
    rng = np.random.default_rng(0)
    lat, lon, h = rng.uniform(-89, 89, 200), rng.uniform(-180, 180, 200), rng.uniform(-100, 5000, 200)
    lat2, lon2, h2 = ecef_to_geodetic(geodetic_to_ecef(lat, lon, h))
    np.testing.assert_allclose(lat2, lat, atol=1e-10)
    np.testing.assert_allclose(lon2, lon, atol=1e-10)
    np.testing.assert_allclose(h2, h, atol=1e-6)


def test_enu_against_pyproj_topocentric():
    frame = LocalFrame(*SITE)
    topo = pyproj.Transformer.from_pipeline(
        f"+proj=pipeline +step +proj=cart +ellps=WGS84 "
        f"+step +proj=topocentric +ellps=WGS84 +lat_0={SITE[0]} +lon_0={SITE[1]} +h_0={SITE[2]}")
    rng = np.random.default_rng(1)
    lat = SITE[0] + rng.uniform(-0.01, 0.01, 50)
    lon = SITE[1] + rng.uniform(-0.01, 0.01, 50)
    h = SITE[2] + rng.uniform(-20, 20, 50)
    e, n, u = topo.transform(lon, lat, h)
    np.testing.assert_allclose(frame.geodetic_to_enu(lat, lon, h), np.column_stack([e, n, u]), atol=1e-6)
    lat2, lon2, h2 = frame.enu_to_geodetic(np.column_stack([e, n, u]))
    np.testing.assert_allclose(lat2, lat, atol=1e-11)
    np.testing.assert_allclose(h2, h, atol=1e-6)


def test_earth_curvature_drops_the_tangent_plane():
    frame = LocalFrame(*SITE)
    p = frame.geodetic_to_enu(SITE[0] + 1000.0 / 110850.0, SITE[1], SITE[2])  # ~1 km north, same height
    assert p[1] == pytest.approx(1000.0, rel=2e-3)
    assert p[2] == pytest.approx(-p[1] ** 2 / (2 * 6.37e6), rel=0.01)  # d^2 / 2R below the plane


def test_normal_gravity_textbook_values():
    assert normal_gravity_m_per_s2(0.0, 0.0) == pytest.approx(9.7803253359, abs=1e-9)
    assert normal_gravity_m_per_s2(90.0, 0.0) == pytest.approx(9.8321849378, abs=1e-8)
    # against the independent series form of the 1980 gravity formula (good to ~0.5 mGal)
    for lat in (10.0, 29.8, 45.0, 70.0):
        s2, s22 = np.sin(np.radians(lat)) ** 2, np.sin(np.radians(2 * lat)) ** 2
        series = 9.780327 * (1 + 0.0053024 * s2 - 0.0000058 * s22)
        assert normal_gravity_m_per_s2(lat, 0.0) == pytest.approx(series, abs=5e-6)
    # free-air gradient about -3.086e-6 s^-2
    dg = normal_gravity_m_per_s2(45.0, 100.0) - normal_gravity_m_per_s2(45.0, 0.0)
    assert dg == pytest.approx(-3.086e-4, rel=0.01)


def test_gravity_and_earth_rate_in_the_local_frame():
    frame = LocalFrame(*SITE)
    np.testing.assert_allclose(frame.gravity_at_n([[0.0, 0.0, 0.0]])[0], frame.gravity_n_m_per_s2, atol=1e-12)
    g_east = frame.gravity_at_n([[1000.0, 0.0, 0.0]])[0]
    # 1 km east the vertical is tilted by ~1000 m / R towards the origin's east
    assert g_east[0] == pytest.approx(-9.793 * 1000.0 / 6.38e6, rel=0.01)
    lat = np.radians(SITE[0])
    np.testing.assert_allclose(frame.earth_rate_n_rad_per_s,
                               EARTH_RATE_RAD_PER_S * np.array([0.0, np.cos(lat), np.sin(lat)]), atol=1e-15)
    np.testing.assert_allclose(frame.R_n_local_at(np.zeros((1, 3)))[0], np.eye(3), atol=1e-12)


def test_utm_central_meridian_and_crs_check():
    e, n = project(0.0, 123.0, "EPSG:32651")  # on the equator at zone 51's central meridian
    assert float(e) == pytest.approx(500000.0, abs=1e-6) and float(n) == pytest.approx(0.0, abs=1e-6)
    check_projected_crs("EPSG:32651")
    with pytest.raises(ValueError, match="not a projected"):
        check_projected_crs("EPSG:4326")
    with pytest.raises(ValueError, match="unknown CRS"):
        check_projected_crs("EPSG:999999")


def test_attitude_conventions():
    R = R_nb_from_euler(0.0, 0.0, np.pi / 2)  # heading east, level: body x along ENU east
    np.testing.assert_allclose(R @ [1, 0, 0], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 0, -1], atol=1e-15)  # body z is down
    R = R_nb_from_euler(0.0, 0.1, 0.0)  # nose up: body x climbs
    assert (R @ [1, 0, 0])[2] == pytest.approx(np.sin(0.1))
    rph = np.array([0.3, -0.2, 4.0])
    np.testing.assert_allclose(euler_from_R_nb(R_nb_from_euler(*rph)), rph, atol=1e-12)
    np.testing.assert_allclose(enu_to_ned(ned_to_enu([1.0, 2.0, 3.0])), [1.0, 2.0, 3.0])
    M = R_bo_from_mount(0.01, -0.02)
    np.testing.assert_allclose(M.T @ M, np.eye(3), atol=1e-15)
    assert (M @ [1, 0, 0])[1] == pytest.approx(np.sin(-0.02) * np.cos(0.01))
