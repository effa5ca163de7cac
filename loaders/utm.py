"""WGS84 longitude/latitude <-> UTM (transverse Mercator), without PROJ.

The nuPlan maps store their layers in WGS84 degrees (EPSG:4326) and name the UTM zone their metric frame is in
(``meta.projectedCoordSystem``, e.g. ``EPSG:32611``); the nuPlan devkit reprojects every layer with PROJ.
This module does the same with Krüger's series to sixth order in the third flattening (Karney 2011,
"Transverse Mercator with an accuracy of a few nanometers"), the algorithm PROJ's default ``tmerc`` uses
(Poder/Engsager), so both agree to well below a millimetre inside a zone (checked against pyproj in the tests).

Conventions: angles in degrees, ``x`` = longitude / easting, ``y`` = latitude / northing, metres; arrays of
any shape broadcast. UTM: scale 0.9996 on the central meridian ``6 * zone - 183`` degrees, false easting
500 km, false northing 0 (north) or 10,000 km (south).
"""

from __future__ import annotations

import re

import numpy as np

A_WGS84 = 6378137.0
F_WGS84 = 1 / 298.257223563
K0 = 0.9996
FALSE_EASTING = 500_000.0
FALSE_NORTHING_SOUTH = 10_000_000.0

_N = F_WGS84 / (2 - F_WGS84)
_E = 2 * np.sqrt(_N) / (1 + _N)                       # first eccentricity
_RECT = A_WGS84 / (1 + _N) * (1 + _N ** 2 / 4 + _N ** 4 / 64 + _N ** 6 / 256)
_n = _N
_ALPHA = (_n / 2 - 2 * _n**2 / 3 + 5 * _n**3 / 16 + 41 * _n**4 / 180 - 127 * _n**5 / 288 + 7891 * _n**6 / 37800,
          13 * _n**2 / 48 - 3 * _n**3 / 5 + 557 * _n**4 / 1440 + 281 * _n**5 / 630 - 1983433 * _n**6 / 1935360,
          61 * _n**3 / 240 - 103 * _n**4 / 140 + 15061 * _n**5 / 26880 + 167603 * _n**6 / 181440,
          49561 * _n**4 / 161280 - 179 * _n**5 / 168 + 6601661 * _n**6 / 7257600,
          34729 * _n**5 / 80640 - 3418889 * _n**6 / 1995840,
          212378941 * _n**6 / 319334400)
_BETA = (_n / 2 - 2 * _n**2 / 3 + 37 * _n**3 / 96 - _n**4 / 360 - 81 * _n**5 / 512 + 96199 * _n**6 / 604800,
         _n**2 / 48 + _n**3 / 15 - 437 * _n**4 / 1440 + 46 * _n**5 / 105 - 1118711 * _n**6 / 3870720,
         17 * _n**3 / 480 - 37 * _n**4 / 840 - 209 * _n**5 / 4480 + 5569 * _n**6 / 90720,
         4397 * _n**4 / 161280 - 11 * _n**5 / 504 - 830251 * _n**6 / 7257600,
         4583 * _n**5 / 161280 - 108847 * _n**6 / 3991680,
         20648693 * _n**6 / 638668800)


def parse_utm_crs(crs: str) -> tuple[int, bool]:
    """``(zone, south)`` of a UTM CRS named as ``EPSG:326zz`` / ``EPSG:327zz`` or ``+proj=utm +zone=zz [+south]``.

    >>> parse_utm_crs("epsg:32611")
    (11, False)
    """
    text = str(crs).strip().lower()
    match = re.fullmatch(r"epsg:(32[67])(\d\d)", text)
    if match and 1 <= int(match.group(2)) <= 60:
        return int(match.group(2)), match.group(1) == "327"
    match = re.search(r"\+proj=utm\b.*?\+zone=(\d+)", text)
    if match and 1 <= int(match.group(1)) <= 60:
        return int(match.group(1)), "+south" in text
    raise ValueError(f"not a WGS84 UTM coordinate system: {crs!r} (expected EPSG:326zz, EPSG:327zz or +proj=utm)")


def central_meridian(zone: int) -> float:
    """The central meridian of a UTM zone, degrees."""
    return 6.0 * zone - 183.0


def lonlat_to_utm(lon, lat, zone: int, south: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Easting and northing (m) of WGS84 longitudes and latitudes (degrees) in a UTM zone.

    >>> e, n = lonlat_to_utm(-117.0, 0.0, 11)   # on the equator and the central meridian
    >>> float(e), float(n)
    (500000.0, 0.0)
    """
    phi = np.radians(np.asarray(lat, np.float64))
    lam = np.radians(np.asarray(lon, np.float64) - central_meridian(zone))
    # conformal latitude (as its tangent), then the Gauss-Schreiber coordinates xi', eta'
    sin_phi = np.sin(phi)
    tau_c = np.sinh(np.arctanh(sin_phi) - _E * np.arctanh(_E * sin_phi))
    xi_p = np.arctan2(tau_c, np.cos(lam))
    eta_p = np.arcsinh(np.sin(lam) / np.hypot(tau_c, np.cos(lam)))
    xi, eta = xi_p.copy(), eta_p.copy()
    for j, alpha in enumerate(_ALPHA, start=1):
        xi += alpha * np.sin(2 * j * xi_p) * np.cosh(2 * j * eta_p)
        eta += alpha * np.cos(2 * j * xi_p) * np.sinh(2 * j * eta_p)
    easting = FALSE_EASTING + K0 * _RECT * eta
    northing = K0 * _RECT * xi + (FALSE_NORTHING_SOUTH if south else 0.0)
    return easting, northing


def utm_to_lonlat(easting, northing, zone: int, south: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """WGS84 longitudes and latitudes (degrees) of UTM eastings and northings (m).

    The inverse of :func:`lonlat_to_utm`.
    """
    xi = (np.asarray(northing, np.float64) - (FALSE_NORTHING_SOUTH if south else 0.0)) / (K0 * _RECT)
    eta = (np.asarray(easting, np.float64) - FALSE_EASTING) / (K0 * _RECT)
    xi_p, eta_p = xi.copy(), eta.copy()
    for j, beta in enumerate(_BETA, start=1):
        xi_p -= beta * np.sin(2 * j * xi) * np.cosh(2 * j * eta)
        eta_p -= beta * np.cos(2 * j * xi) * np.sinh(2 * j * eta)
    tau_p = np.sin(xi_p) / np.hypot(np.sinh(eta_p), np.cos(xi_p))
    lam = np.arctan2(np.sinh(eta_p), np.cos(xi_p))
    # tan(latitude) from tan(conformal latitude) by Newton's method (Karney 2011, eqs. 19-21)
    e2 = _E ** 2
    tau = tau_p / (1 - e2)
    for _ in range(6):
        sigma = np.sinh(_E * np.arctanh(_E * tau / np.sqrt(1 + tau ** 2)))
        tau_i = tau * np.sqrt(1 + sigma ** 2) - sigma * np.sqrt(1 + tau ** 2)
        tau = tau + (tau_p - tau_i) * (1 + (1 - e2) * tau ** 2) / (
            (1 - e2) * np.sqrt(1 + tau_i ** 2) * np.sqrt(1 + tau ** 2))
    return np.degrees(lam) + central_meridian(zone), np.degrees(np.arctan(tau))
