"""Positions against published values: UTM zones and coordinates of known points in several
zones and both hemispheres, the zone exceptions of Norway and Svalbard, the limits of UTM,
distances in metres, and the clock of NMEA and CSV fixes against hand-computed epoch times.

Published coordinates, WGS 84: GeographicLib's GeoConvert manual (33.3 N 44.4 E is
``38n 444140.54 3684706.36``), AGI STK's Connect manual (33.5 N 74.75 E is
``43S 476779 3706747``) and the table of cities in the ``utm`` package's own test suite
(given to the metre). Zone exceptions: 32V covers 56-64 N from 3 E; in 72-84 N only 31X (0-9 E),
33X (9-21 E), 35X (21-33 E) and 37X (33-42 E) exist."""

from __future__ import annotations

from functools import reduce
from pathlib import Path

import numpy as np
import pytest

from megaevent.gps import Track, UtmZone, latlon_to_utm, metres_between, naive_time_us, read_gps_csv, read_nmea, zone_of

# (lat, lon), zone, easting, northing, tolerance in metres (half the last published digit)
KNOWN = [
    ((33.3, 44.4), "38S", 444140.54, 3684706.36, 0.005),  # GeoConvert -u
    ((33.5, 74.75), "43S", 476779, 3706747, 0.5),  # AGI STK
    ((50.77535, 6.08389), "32U", 294409, 5628898, 0.5),  # Aachen
    ((40.71435, -74.00597), "18T", 583960, 4507523, 0.5),  # New York
    ((-41.28646, 174.77624), "60G", 313784, 5427057, 0.5),  # Wellington
    ((-33.92487, 18.42406), "34H", 261878, 6243186, 0.5),  # Cape Town
    ((-32.89018, -68.84405), "19H", 514586, 6360877, 0.5),  # Mendoza
    ((64.83778, -147.71639), "6W", 466013, 7190568, 0.5),  # Fairbanks
    ((56.79680, -5.00601), "30V", 377486, 6296562, 0.5),  # Ben Nevis
]


@pytest.mark.parametrize("latlon, zone, east, north, tol", KNOWN, ids=[k[1] for k in KNOWN])
def test_known_points_have_their_published_utm_zone_and_coordinates(latlon, zone, east, north, tol) -> None:
    z = zone_of(*latlon)
    assert str(z) == zone
    e, n = latlon_to_utm(np.array([latlon[0]]), np.array([latlon[1]]), z)
    assert abs(e[0] - east) <= tol and abs(n[0] - north) <= tol


def test_a_track_from_latitude_longitude_lands_on_the_published_coordinates() -> None:
    lat, lon = np.array([33.3, 33.5]), np.array([44.4, 44.4])
    tr = Track.from_latlon([0, 1], lat, lon)
    assert tr.zone == UtmZone(38, "S")
    assert abs(tr.easting[0] - 444140.54) <= 0.005 and abs(tr.northing[0] - 3684706.36) <= 0.005


@pytest.mark.parametrize("lat, lon, zone", [
    (0.0, 5.999999, "31N"), (0.0, 6.0, "32N"),  # zones are [6 (n - 1) - 180, 6 n - 180) degrees
    (0.0, -180.0, "1N"), (0.0, 179.999999, "60N"),
    (-0.000001, 10.0, "32M"), (0.0, 10.0, "32N"),  # the equator starts the northern bands
    (-80.0, 0.0, "31C"), (84.0, 0.0, "31X"),  # the last bands, C from 80 S and X up to 84 N
])
def test_zone_edges(lat: float, lon: float, zone: str) -> None:
    assert str(zone_of(lat, lon)) == zone


@pytest.mark.parametrize("lat, lon, zone", [
    (60.0, 3.0, 32), (60.0, 2.999999, 31), (63.999999, 4.0, 32), (64.0, 4.0, 31), (55.999999, 4.0, 31), (60.0, 11.999999, 32),
    (78.0, 8.999999, 31), (78.0, 9.0, 33), (78.0, 20.999999, 33), (78.0, 21.0, 35), (78.0, 32.999999, 35), (78.0, 33.0, 37),
    (78.0, 41.999999, 37), (78.0, 42.0, 38), (71.999999, 10.0, 32),
])
def test_norway_and_svalbard_zone_exceptions(lat: float, lon: float, zone: int) -> None:
    assert zone_of(lat, lon).number == zone


@pytest.mark.parametrize("lat", [84.000001, 85.0, 90.0, -80.000001, -82.0, -90.0])
def test_positions_outside_utm_are_refused_not_given_a_zone(lat: float) -> None:
    with pytest.raises(ValueError, match="outside UTM"):
        zone_of(lat, 10.0)


def test_fixes_outside_utm_are_invalid_in_a_track_not_projected() -> None:
    tr = Track.from_latlon([0, 1, 2], [-82.0, -27.0, -27.0001], [153.0, 153.0, 153.0])
    assert tr.zone == UtmZone(56, "J")
    assert tr.valid.tolist() == [False, True, True]
    e, n = latlon_to_utm(np.array([-82.0, 85.0]), np.array([0.0, 0.0]), UtmZone(31, "C"))
    assert np.isnan(e).all() and np.isnan(n).all()


def test_metres_between_is_the_euclidean_distance_a_25_m_offset_exactly() -> None:
    a = np.array([[583960.0, 4507523.0], [313784.0, 5427057.0]])
    b = a + np.array([[15.0, 20.0], [-25.0, 0.0]])  # 15-20-25 and an axis-aligned 25
    assert metres_between(a, b).tolist() == [25.0, 25.0]
    assert metres_between(b, a).tolist() == [25.0, 25.0]


def test_metres_between_two_fixes_25_m_apart_on_the_ground() -> None:
    # 25 m due north of a point on a central meridian (scale factor 0.9996 there): on WGS 84 one
    # degree of latitude at 45 N is 111132.95 m (meridian arc), so 25 m of ground is
    # 25 / 111132.95 degrees and 25 * 0.9996 grid metres.
    lat = 45.0
    dlat = 25.0 / 111_132.95
    e, n = latlon_to_utm(np.array([lat, lat + dlat]), np.array([9.0, 9.0]), UtmZone(32, "T"))
    d = metres_between(np.array([[e[0], n[0]]]), np.array([[e[1], n[1]]]))[0]
    assert d == pytest.approx(25.0 * 0.9996, abs=0.002)


def _nmea(body: str) -> str:
    return f"${body}*{reduce(lambda a, c: a ^ ord(c), body, 0):02X}"


def test_nmea_reference_sentences_give_their_utc_time_and_position() -> None:
    # The RMC/GGA examples of the NMEA 0183 primers, with their published checksums: 12:35:19 UTC
    # on 23 March 1994 at 48 07.038' N, 11 31.000' E. Epoch time by hand: 8,766 days to 1994
    # (24 years, 6 of them leap), 81 more to 23 March, plus 45,319 s.
    rmc = "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A"
    gga = "$GPGGA,123520.25,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"  # and a fix 1.25 s later
    assert _nmea(rmc[1:-3]) == rmc  # the published checksum is the one computed here
    tr = read_nmea("\n".join([rmc, _nmea(gga[1:])]))
    t0 = (8_766 + 81) * 86_400 + 45_319
    assert tr.t_us.tolist() == [t0 * 1_000_000, t0 * 1_000_000 + 1_250_000]
    assert tr.lat[0] == pytest.approx(48 + 7.038 / 60, abs=1e-9) and tr.lon[0] == pytest.approx(11 + 31 / 60, abs=1e-9)
    assert tr.zone == UtmZone(32, "U")


def test_nmea_southern_and_western_hemispheres_are_negative() -> None:
    rmc = _nmea("GPRMC,000000,A,2728.188,S,15301.506,W,0.0,0.0,010100,,,A")
    tr = read_nmea([rmc])  # lines: a one-line text would be taken for a path
    assert tr.lat[0] == pytest.approx(-(27 + 28.188 / 60)) and tr.lon[0] == pytest.approx(-(153 + 1.506 / 60))
    assert tr.zone.letter == "J" and tr.northing[0] > 6_000_000  # southern false northing: 10,000 km minus 3,000-odd
    assert tr.t_us[0] == 10_957 * 86_400 * 1_000_000  # 1 January 2000: 30 years, 7 of them leap


# 6 December 2022, 23:27:22.5 UTC: 19,332 days (18,993 to 2022 plus 339) and 84,442.5 s.
T_NYC_UTC_US = 19_332 * 86_400_000_000 + 84_442_500_000


def test_naive_wall_clock_times_shift_by_the_utc_offset() -> None:
    assert naive_time_us("2022-12-06 18:27:22.500000", "%Y-%m-%d %H:%M:%S.%f", utc_offset_s=-5 * 3600) == T_NYC_UTC_US
    assert naive_time_us("2022-12-06 23:27:22.500000", "%Y-%m-%d %H:%M:%S.%f") == T_NYC_UTC_US


@pytest.mark.parametrize("unit, cell", [("s", "1670369242.5"), ("ms", "1670369242500"), ("us", "1670369242500000"),
                                        ("ns", "1670369242500000000")])
def test_csv_numeric_times_in_every_unit_give_the_same_microsecond(tmp_path: Path, unit: str, cell: str) -> None:
    (tmp_path / "g.csv").write_text(f"t,lat,lon\n{cell},40.75,-73.98\n")
    assert read_gps_csv(tmp_path / "g.csv", time_unit=unit).t_us.tolist() == [T_NYC_UTC_US]


@pytest.mark.parametrize("cell, offset", [("2022-12-06T23:27:22.500000", 0), ("2022-12-06T18:27:22.500000-05:00", 0),
                                          ("2022-12-06 18:27:22.5", -5 * 3600), ("2022-12-06_18-27-22_500000", -5 * 3600)])
def test_csv_date_times_naive_or_with_a_zone_give_utc(tmp_path: Path, cell: str, offset: int) -> None:
    (tmp_path / "g.csv").write_text(f"t,lat,lon\n{cell},40.75,-73.98\n")
    assert read_gps_csv(tmp_path / "g.csv", time_unit="datetime", utc_offset_s=offset).t_us.tolist() == [T_NYC_UTC_US]
