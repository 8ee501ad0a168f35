"""Geodesy and frames: WGS84 geodetic <-> ECEF <-> local ENU, projected CRS,
normal gravity and Earth rate, attitude conventions.

Frames
------
``e``  ECEF (WGS84, EPSG:4978).
``n``  local level East-North-Up, a tangent plane fixed to the Earth at an
       origin (the pipe entry by default). It rotates with the Earth.
``b``  IMU body, Forward-Right-Down (x along the pipe).

Attitude in files is roll/pitch/heading of the FRD body relative to local
North-East-Down (heading clockwise from north). Inside graphmap attitude is
``R_nb`` (ENU from FRD body): ``v_n = R_nb @ v_b``.

pyproj does all ellipsoid arithmetic; this module only wraps it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyproj

# WGS84 constants
WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_B_M = WGS84_A_M * (1.0 - WGS84_F)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
WGS84_GM_M3_PER_S2 = 3.986004418e14
EARTH_RATE_RAD_PER_S = 7.292115e-5
# Somigliana normal gravity on the ellipsoid (WGS84, NIMA TR8350.2)
GRAVITY_EQUATOR_M_PER_S2 = 9.7803253359
SOMIGLIANA_K = 0.00193185265241

R_ENU_FROM_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

_LLH_TO_ECEF = pyproj.Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)


def geodetic_to_ecef(lat_deg, lon_deg, h_m) -> np.ndarray:
    """WGS84 latitude, longitude [deg], ellipsoidal height [m] -> ECEF [m], shape (..., 3)."""
    x, y, z = _LLH_TO_ECEF.transform(np.asarray(lon_deg, float), np.asarray(lat_deg, float),
                                     np.asarray(h_m, float))
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_geodetic(p_e_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECEF [m], shape (..., 3) -> (lat_deg, lon_deg, h_m)."""
    p = np.asarray(p_e_m, float)
    lon, lat, h = _LLH_TO_ECEF.transform(p[..., 0], p[..., 1], p[..., 2], direction="INVERSE")
    return np.asarray(lat), np.asarray(lon), np.asarray(h)


def R_en_at(lat_deg, lon_deg) -> np.ndarray:
    """Rotation ECEF <- local ENU at (lat, lon): columns are east, north, up in ECEF.
    Scalars give (3, 3), arrays of shape S give (*S, 3, 3)."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    east = np.stack([-so, co, np.zeros_like(so)], axis=-1)
    north = np.stack([-sl * co, -sl * so, cl], axis=-1)
    up = np.stack([cl * co, cl * so, sl], axis=-1)
    return np.stack([east, north, up], axis=-1)


def normal_gravity_m_per_s2(lat_deg, h_m) -> np.ndarray:
    """Magnitude of WGS84 normal gravity (gravitation + centrifugal) at latitude and
    ellipsoidal height: Somigliana on the ellipsoid, second-order free-air term above it."""
    s2 = np.sin(np.radians(lat_deg)) ** 2
    g0 = GRAVITY_EQUATOR_M_PER_S2 * (1.0 + SOMIGLIANA_K * s2) / np.sqrt(1.0 - WGS84_E2 * s2)
    m = EARTH_RATE_RAD_PER_S**2 * WGS84_A_M**2 * WGS84_B_M / WGS84_GM_M3_PER_S2
    h = np.asarray(h_m, float)
    return g0 * (1.0 - 2.0 / WGS84_A_M * (1.0 + WGS84_F + m - 2.0 * WGS84_F * s2) * h
                 + 3.0 * h**2 / WGS84_A_M**2)


@dataclass(frozen=True)
class LocalFrame:
    """The local ENU tangent frame ``n`` at a geodetic origin."""

    origin_lat_deg: float
    origin_lon_deg: float
    origin_h_m: float
    R_en: np.ndarray = field(init=False, repr=False, compare=False)
    origin_e_m: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "R_en", R_en_at(self.origin_lat_deg, self.origin_lon_deg))
        object.__setattr__(self, "origin_e_m",
                           geodetic_to_ecef(self.origin_lat_deg, self.origin_lon_deg, self.origin_h_m))

    # --- positions -----------------------------------------------------------
    def ecef_to_enu(self, p_e_m: np.ndarray) -> np.ndarray:
        return (np.asarray(p_e_m, float) - self.origin_e_m) @ self.R_en

    def enu_to_ecef(self, p_n_m: np.ndarray) -> np.ndarray:
        return np.asarray(p_n_m, float) @ self.R_en.T + self.origin_e_m

    def geodetic_to_enu(self, lat_deg, lon_deg, h_m) -> np.ndarray:
        """Geodetic -> ENU [m] in this frame, shape (..., 3)."""
        return self.ecef_to_enu(geodetic_to_ecef(lat_deg, lon_deg, h_m))

    def enu_to_geodetic(self, p_n_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ENU [m] in this frame -> (lat_deg, lon_deg, h_m)."""
        return ecef_to_geodetic(self.enu_to_ecef(p_n_m))

    # --- fields --------------------------------------------------------------
    @property
    def gravity_n_m_per_s2(self) -> np.ndarray:
        """Normal gravity vector at the origin, in n (ENU): [0, 0, -g]."""
        return np.array([0.0, 0.0, -float(normal_gravity_m_per_s2(self.origin_lat_deg, self.origin_h_m))])

    @property
    def earth_rate_n_rad_per_s(self) -> np.ndarray:
        """Earth rotation rate omega_ie in n (ENU) at the origin."""
        lat = np.radians(self.origin_lat_deg)
        return EARTH_RATE_RAD_PER_S * np.array([0.0, np.cos(lat), np.sin(lat)])

    def R_n_local_at(self, p_n_m: np.ndarray) -> np.ndarray:
        """Rotation n (this frame) <- the local ENU frame at each point p_n, (N, 3, 3).
        Equal to the identity at the origin; differs by the angle subtended at the
        Earth's centre (about 1.6e-4 rad per km)."""
        lat, lon, _ = self.enu_to_geodetic(np.atleast_2d(p_n_m))
        return np.swapaxes(self.R_en, -1, -2) @ R_en_at(lat, lon)

    def gravity_at_n(self, p_n_m: np.ndarray) -> np.ndarray:
        """Normal gravity vector at positions p_n (shape (..., 3)), resolved in this n frame:
        magnitude from the point's latitude and height, direction minus its ellipsoid normal."""
        p = np.atleast_2d(np.asarray(p_n_m, float))
        lat, lon, h = self.enu_to_geodetic(p)
        lat_r, lon_r = np.radians(lat), np.radians(lon)
        up_e = np.stack([np.cos(lat_r) * np.cos(lon_r), np.cos(lat_r) * np.sin(lon_r), np.sin(lat_r)], axis=-1)
        g = -normal_gravity_m_per_s2(lat, h)[..., None] * (up_e @ self.R_en)
        return g.reshape(np.shape(p_n_m))


# --- projected coordinates ----------------------------------------------------
def project(lat_deg, lon_deg, crs: str) -> tuple[np.ndarray, np.ndarray]:
    """Geodetic -> (easting, northing) [m] in a projected CRS such as 'EPSG:32651'."""
    tr = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    e, n = tr.transform(np.asarray(lon_deg, float), np.asarray(lat_deg, float))
    return np.asarray(e), np.asarray(n)


def check_projected_crs(crs: str) -> None:
    """Raise ValueError unless ``crs`` names a projected CRS pyproj knows."""
    try:
        c = pyproj.CRS.from_user_input(crs)
    except pyproj.exceptions.CRSError as exc:
        raise ValueError(f"unknown CRS {crs!r}") from exc
    if not c.is_projected:
        raise ValueError(f"CRS {crs!r} is not a projected CRS")


# --- attitude -----------------------------------------------------------------
def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def R_ned_b_from_euler(roll_rad: float, pitch_rad: float, heading_rad: float) -> np.ndarray:
    """NED <- FRD body from roll, pitch, heading (z-y-x Euler, heading clockwise from north)."""
    return _rot_z(heading_rad) @ _rot_y(pitch_rad) @ _rot_x(roll_rad)


def R_nb_from_euler(roll_rad: float, pitch_rad: float, heading_rad: float) -> np.ndarray:
    """ENU <- FRD body from roll, pitch, heading (relative to NED)."""
    return R_ENU_FROM_NED @ R_ned_b_from_euler(roll_rad, pitch_rad, heading_rad)


def euler_from_R_nb(R_nb: np.ndarray) -> np.ndarray:
    """(roll, pitch, heading) [rad] of ENU <- FRD rotations, shape (..., 3) -> (..., 3).
    Heading is in [0, 2 pi)."""
    R = R_ENU_FROM_NED @ np.asarray(R_nb, float)  # NED <- body
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = -np.arcsin(np.clip(R[..., 2, 0], -1.0, 1.0))
    heading = np.mod(np.arctan2(R[..., 1, 0], R[..., 0, 0]), 2 * np.pi)
    return np.stack([roll, pitch, heading], axis=-1)


def ned_to_enu(v_ned: np.ndarray) -> np.ndarray:
    return np.asarray(v_ned, float) @ R_ENU_FROM_NED.T


def enu_to_ned(v_enu: np.ndarray) -> np.ndarray:
    return np.asarray(v_enu, float) @ R_ENU_FROM_NED.T  # the swap is its own inverse


def R_bo_from_mount(mount_pitch_rad: float, mount_heading_rad: float) -> np.ndarray:
    """Body (FRD) <- odometer frame ``o`` for the mount misalignment: heading about
    body z (down, positive turns the odometer's x to the right), then pitch about the
    rotated y. The odometer measures the wheel contact velocity along o's x axis."""
    return _rot_z(mount_heading_rad) @ _rot_y(mount_pitch_rad)
