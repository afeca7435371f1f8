"""GPS ground truth: NMEA, CSV, arrays and ECEF poses to UTM metres, interpolated at window times."""

from __future__ import annotations

import datetime as dt
from functools import reduce
from pathlib import Path

import h5py
import numpy as np
import pytest
import utm

from megaevent.gps import (
    Clock,
    GpsCoverageError,
    Track,
    UtmZone,
    ecef_to_geodetic,
    geodetic_to_ecef,
    geotag,
    read_gps_csv,
    read_nmea,
    read_nsavp_poses,
    read_track,
    track_from_array,
    window_times,
)


def sentence(body: str) -> str:
    return f"${body}*{reduce(lambda a, c: a ^ ord(c), body, 0):02X}"


def dm(value: float, lat: bool) -> str:
    a = abs(value)
    deg = int(a)
    text = f"{deg:02d}{(a - deg) * 60:07.4f}" if lat else f"{deg:03d}{(a - deg) * 60:07.4f}"
    return f"{text},{('N' if value >= 0 else 'S') if lat else ('E' if value >= 0 else 'W')}"


def gga(hms: str, lat: float, lon: float, quality: int = 1) -> str:
    return sentence(f"GPGGA,{hms},{dm(lat, True)},{dm(lon, False)},{quality},08,0.9,40.0,M,37.0,M,,")


def rmc(hms: str, date: str, lat: float, lon: float, status: str = "A") -> str:
    return sentence(f"GPRMC,{hms},{status},{dm(lat, True)},{dm(lon, False)},010.0,090.0,{date},,,A")


def utc_us(y, mo, d, h, mi, s, us=0) -> int:
    return int(dt.datetime(y, mo, d, h, mi, s, us, tzinfo=dt.timezone.utc).timestamp() * 1_000_000)


LAT, LON = -27.4698, 153.0251  # Brisbane


def test_nmea_fixes_become_utm_positions_at_utc_times(tmp_path: Path):
    lines = [sentence("GPGSV,3,1,11,10,63,137,17,07,61,098,15,05,59,290,20,08,54,157,30"),
             rmc("070030.00", "210420", LAT, LON)]
    for k in range(5):
        lines.append(gga(f"0700{30 + k}.50", LAT + k * 1e-4, LON))
    (tmp_path / "drive.nmea").write_text("\n".join(lines) + "\n")
    tr = read_track(tmp_path / "drive.nmea")
    assert tr.zone == UtmZone(56, "J")
    assert tr.first_sentence_us == utc_us(2020, 4, 21, 7, 0, 30)
    # RMC at 07:00:30.00 and GGAs at :30.5 .. :34.5
    assert tr.t_us.tolist() == [utc_us(2020, 4, 21, 7, 0, 30)] + [utc_us(2020, 4, 21, 7, 0, 30 + k, 500_000) for k in range(5)]
    e, n, _, _ = utm.from_latlon(LAT + 2e-4, LON, force_zone_number=56, force_zone_letter="J")
    np.testing.assert_allclose([tr.easting[3], tr.northing[3]], [e, n], atol=0.01)  # dm() rounds to 1e-4 minutes (~0.2 m)


def test_nmea_skips_bad_checksums_void_fixes_and_quality_zero():
    lines = [rmc("120000", "010120", 10.0, 20.0), gga("120001", 10.001, 20.0, quality=0), rmc("120002", "010120", 10.002, 20.0, status="V"),
             gga("120003", 10.003, 20.0)[:-2] + "00", gga("120004", 10.004, 20.0), "garbage $GPGGA,nonsense"]
    tr = read_nmea("\n".join(lines))
    assert tr.t_us.tolist() == [utc_us(2020, 1, 1, 12, 0, 0), utc_us(2020, 1, 1, 12, 0, 4)]


def test_nmea_gga_without_rmc_rolls_over_midnight_from_a_given_date():
    lines = [gga("235959", 40.0, -74.0), gga("000000", 40.0001, -74.0), gga("000001", 40.0002, -74.0)]
    tr = read_nmea("\n".join(lines), date=dt.date(2023, 4, 20))
    assert np.diff(tr.t_us).tolist() == [1_000_000, 1_000_000]
    assert tr.t_us[0] == utc_us(2023, 4, 20, 23, 59, 59)


def test_nmea_without_any_fix_is_an_error():
    with pytest.raises(ValueError, match="no valid GGA/RMC/GLL fix"):
        read_nmea("\n".join([gga("120000", 1.0, 1.0, quality=0), "hello"]))


def test_csv_with_named_columns_and_millisecond_times(tmp_path: Path):
    (tmp_path / "g.csv").write_text("Time_ms,Lat,Lon,fix\n2000,-27.47,153.02,1\n1000,-27.4701,153.02,1\n3000,,,0\n")
    tr = read_gps_csv(tmp_path / "g.csv", time="time_ms", lat="lat", lon="lon", time_unit="ms", valid="fix")
    assert tr.t_us.tolist() == [1_000_000, 2_000_000, 3_000_000]  # sorted
    assert tr.valid.tolist() == [True, True, False]


def test_csv_datetimes_iso_and_nyc_style_with_utc_offset(tmp_path: Path):
    (tmp_path / "a.csv").write_text("Longitude,Latitude,HeadMotion,Timestamp\n-73.98,40.75,0,2022-12-06 18:27:22.500000\n"
                                    "-73.98,40.7501,0,2022-12-06 18:27:23.500000\n")
    tr = read_gps_csv(tmp_path / "a.csv", time="Timestamp", lat="Latitude", lon="Longitude", time_unit="datetime", utc_offset_s=-5 * 3600)
    assert tr.t_us[0] == utc_us(2022, 12, 6, 23, 27, 22, 500_000)  # 18:27 in New York (UTC-5) is 23:27 UTC
    (tmp_path / "b.csv").write_text("t,lat,lon\n2022-12-06_18-27-22_500000,40.75,-73.98\n")
    tb = read_gps_csv(tmp_path / "b.csv", time_unit="datetime")
    assert tb.t_us[0] == utc_us(2022, 12, 6, 18, 27, 22, 500_000)


def test_csv_utm_columns_and_missing_column_message(tmp_path: Path):
    (tmp_path / "u.csv").write_text("t;e;n\n0;500000;6960000\n1;500010;6960000\n")
    tr = read_gps_csv(tmp_path / "u.csv", easting="e", northing="n", zone=(56, "J"), lat=None, lon=None)
    np.testing.assert_allclose(tr.at(np.array([500_000.0])), [[500005.0, 6960000.0]])
    with pytest.raises(ValueError, match=r"no column 'when'.*\['t', 'e', 'n'\]"):
        read_gps_csv(tmp_path / "u.csv", time="when", easting="e", northing="n", zone=(56, "J"))


def test_numpy_array_track_in_seconds():
    tr = track_from_array(np.array([[0.0, 10.0, 20.0], [2.0, 10.0002, 20.0]]), time_unit="s")
    assert tr.t_us.tolist() == [0, 2_000_000] and tr.zone == UtmZone(34, "P")
    half = tr.at(np.array([1e6]))[0]
    np.testing.assert_allclose(half, (np.array([tr.easting[0], tr.northing[0]]) + [tr.easting[1], tr.northing[1]]) / 2)


def test_utm_identities_central_meridian_equator_and_metres():
    tr = Track.from_latlon([0, 1], [0.0, 0.0], [3.0, 3.0])
    assert tr.zone.number == 31 and abs(tr.easting[0] - 500_000) < 1e-6 and abs(tr.northing[0]) < 1e-6
    south = Track.from_latlon([0, 1], [-1e-9, -0.001], [153.0, 153.0])
    assert abs(south.northing[0] - 10_000_000) < 1e-3 and south.zone == UtmZone(56, "M")
    # 0.001 degree of latitude is about 110.6 m at 27 S
    tr = Track.from_latlon([0, 1], [LAT, LAT + 0.001], [LON, LON])
    assert 110.5 < float(np.hypot(np.diff(tr.easting), np.diff(tr.northing))[0]) < 110.9


def test_ecef_round_trip_and_reference_points():
    lat = np.array([0.0, 42.28, -27.47, 89.9, -60.0])
    lon = np.array([0.0, -83.74, 153.02, 10.0, -179.9])
    h = np.array([0.0, 250.0, 30.0, -10.0, 5000.0])
    xyz = geodetic_to_ecef(lat, lon, h)
    np.testing.assert_allclose(xyz[0], [6_378_137.0, 0, 0], atol=1e-6)
    la, lo, hh = ecef_to_geodetic(xyz)
    np.testing.assert_allclose(la, lat, atol=1e-9)
    np.testing.assert_allclose(lo, lon, atol=1e-9)
    np.testing.assert_allclose(hh, h, atol=1e-3)
    la, _, hh = ecef_to_geodetic(np.array([[0.0, 0.0, 6_356_752.314245]]))
    assert abs(la[0] - 90) < 1e-9 and abs(hh[0]) < 1e-3


def test_nsavp_applanix_poses_in_ecef_become_utm(tmp_path: Path):
    lat = 42.28 + np.arange(5) * 1e-4
    lon = np.full(5, -83.74)
    with h5py.File(tmp_path / "R0_FA0_applanix.h5", "w") as f:
        g = f.create_group("pose_base_link")
        g["positions"] = geodetic_to_ecef(lat, lon, np.full(5, 260.0))
        g["quaternions"] = np.tile([0, 0, 0, 1.0], (5, 1))
        g["timestamps"] = (1_700_000_000_000_000_000 + np.arange(5) * 100_000_000).astype("u8")
    tr = read_nsavp_poses(tmp_path / "R0_FA0_applanix.h5")
    assert tr.t_us[1] - tr.t_us[0] == 100_000
    e, n, zn, zl = utm.from_latlon(lat, lon)
    assert tr.zone == UtmZone(zn, zl)
    np.testing.assert_allclose(tr.easting, e, atol=1e-3)
    np.testing.assert_allclose(tr.northing, n, atol=1e-3)


def test_window_time_conventions_and_clock_offset_and_scale():
    assert window_times(np.array([0]), np.array([50_000]), "start")[0] == 0
    assert window_times(np.array([0]), np.array([50_000]), "centre")[0] == 25_000
    assert window_times(np.array([0]), np.array([50_000]), "end")[0] == 50_000
    with pytest.raises(ValueError, match="convention"):
        window_times(np.array([0]), np.array([1]), "middle")  # type: ignore[arg-type]
    tr = Track.from_utm([1_000_000, 3_000_000], [0.0, 200.0], [0.0, 0.0], (56, "J"))
    w = np.array([[0, 50_000]])
    # recording time 25 ms (centre) + 1.975 s offset = track time 2 s: halfway
    assert geotag(w, tr, Clock(offset_us=1_975_000))[0, 0] == pytest.approx(100.0)
    assert geotag(w, tr, Clock(offset_us=1_000_000), "start")[0, 0] == pytest.approx(0.0)
    # a camera clock running 1e-4 fast: track = 1.0001 * t + 0.5 s
    assert geotag(np.array([[1_000_000, 1_000_000]]), tr, Clock(offset_us=500_000, scale=1.0001), "start")[0, 0] == pytest.approx(50.01)


def test_gps_that_does_not_cover_the_windows_raises_or_marks_nan():
    tr = Track.from_utm([10_000_000, 20_000_000], [0.0, 10.0], [0.0, 0.0], (56, "J"), source="route.nmea")
    w = np.array([[9_000_000, 9_050_000], [15_000_000, 15_050_000], [25_000_000, 25_050_000]])
    with pytest.raises(GpsCoverageError, match=r"route.nmea covers \[10000000, 20000000\].*2 of 3 times.*9025000"):
        geotag(w, tr)
    pos = geotag(w, tr, outside="nan")
    assert np.isnan(pos[[0, 2]]).all() and np.isfinite(pos[1]).all()


def test_gap_samples_and_max_gap_leave_windows_uncovered():
    tr = Track.from_utm([0, 1_000_000, 2_000_000, 3_000_000, 10_000_000], [0, 1, 2, 3, 10.0], [0.0] * 5, (56, "J"),
                        valid=[True, True, False, True, True])
    t = np.array([500_000, 1_500_000, 2_500_000, 3_000_000, 6_000_000])
    assert tr.covered(t).tolist() == [True, False, False, True, True]
    assert tr.covered(t, max_gap_us=2_000_000).tolist() == [True, False, False, True, False]


def test_tracks_put_in_one_zone_keep_their_distances():
    a = Track.from_latlon([0, 1], [50.0, 50.0005], [5.999, 5.999])  # zone 31
    b = a.in_zone(UtmZone(32, "U"))
    assert a.zone.number == 31 and b.zone.number == 32
    da = np.hypot(np.diff(a.easting), np.diff(a.northing))[0]
    db = np.hypot(np.diff(b.easting), np.diff(b.northing))[0]
    assert abs(da - db) < 0.05  # metres, next to the zone border


def test_repeated_times_keep_the_first_sample():
    tr = Track.from_utm([0, 0, 1], [1.0, 2.0, 3.0], [0.0, 0.0, 0.0], (56, "J"))
    assert tr.easting.tolist() == [1.0, 3.0]


# GGA before the first RMC, and the other input defects -----------------------------------------

def test_nmea_gga_written_before_each_rmc_takes_the_rmc_date():
    # many receivers write GGA then RMC every second: the first GGA must not land in 1970
    lines = []
    for k in range(3):
        lines += [gga(f"1200{k:02d}.00", LAT, LON + k * 1e-4), rmc(f"1200{k:02d}.00", "210420", LAT, LON + k * 1e-4)]
    tr = read_nmea("\n".join(lines))
    assert tr.t_us.tolist() == [utc_us(2020, 4, 21, 12, 0, k) for k in range(3)]
    assert tr.first_sentence_us == utc_us(2020, 4, 21, 12, 0, 0)


def test_nmea_sentences_before_the_first_rmc_roll_back_over_midnight():
    # GGAs just before midnight, then the first RMC just after it (dated the new day)
    lines = [gga("235958.00", LAT, LON), gga("235959.00", LAT, LON + 1e-4), rmc("000000.00", "220420", LAT, LON + 2e-4),
             gga("000001.00", LAT, LON + 3e-4)]
    tr = read_nmea("\n".join(lines))
    assert tr.t_us.tolist() == [utc_us(2020, 4, 21, 23, 59, 58), utc_us(2020, 4, 21, 23, 59, 59),
                                utc_us(2020, 4, 22, 0, 0, 0), utc_us(2020, 4, 22, 0, 0, 1)]
    assert tr.first_sentence_us == utc_us(2020, 4, 21, 23, 59, 58)
    # a leading GGA at the same time of day as the RMC, or a little earlier, is on the RMC's day
    tr = read_nmea("\n".join([gga("235959.00", LAT, LON), rmc("235959.50", "210420", LAT, LON)]))
    assert tr.t_us.tolist() == [utc_us(2020, 4, 21, 23, 59, 59), utc_us(2020, 4, 21, 23, 59, 59, 500_000)]


def test_nmea_rmc_date_wins_over_the_date_argument_and_a_file_without_rmc_keeps_it():
    lines = [gga("120000.00", LAT, LON), rmc("120001.00", "210420", LAT, LON + 1e-4)]
    tr = read_nmea("\n".join(lines), date=dt.date(2023, 1, 1))
    assert tr.t_us.tolist() == [utc_us(2020, 4, 21, 12, 0, 0), utc_us(2020, 4, 21, 12, 0, 1)]  # never two dates in one track
    only_gga = "\n".join([gga("120000.00", LAT, LON), gga("120001.00", LAT, LON + 1e-4)])
    assert read_nmea(only_gga, date=dt.date(2023, 1, 1)).t_us[0] == utc_us(2023, 1, 1, 12, 0, 0)
    assert read_nmea(only_gga).t_us[0] == 12 * 3600 * 1_000_000  # no date anywhere: 1970-01-01, as documented
    assert read_nmea(only_gga).first_sentence_us == 12 * 3600 * 1_000_000


def test_csv_nan_time_names_the_file_and_line(tmp_path: Path):
    p = tmp_path / "nantime.csv"
    p.write_text("t,lat,lon\n0,51.5,-0.12\nnan,51.6,-0.12\n2,51.5002,-0.12\n")
    with pytest.raises(ValueError, match=r"nantime\.csv: time 'nan' \(line 3\) is not a finite number") as err:
        read_gps_csv(p)
    assert "Track.build" not in str(err.value)


def test_track_with_non_finite_or_unordered_times_says_which_sample():
    with pytest.raises(ValueError, match=r"route\.csv: the time of sample 1 .* is nan, not a finite number"):
        Track.from_utm([0.0, np.nan, 2.0], [0.0, 1.0, 2.0], [0.0, 0.0, 0.0], (56, "J"), source="route.csv")
    with pytest.raises(ValueError, match=r"route: .*sample 2 is at 1 µs after 5 µs .*Track\.from_utm") as err:
        Track(np.array([0, 5, 1]), np.zeros(3), np.zeros(3), UtmZone(56, "J"), source="route")
    assert "Track.build" not in str(err.value)


def test_csv_empty_time_cell_is_named_not_taken_for_a_date_time(tmp_path: Path):
    p = tmp_path / "gaps.csv"
    p.write_text("t,lat,lon\n0,51.5,-0.12\n\n,51.6,-0.12\n2,51.5002,-0.12\n")  # line 4 (a blank line before it)
    for unit in ("s", "datetime"):
        with pytest.raises(ValueError, match=r"gaps\.csv: the time cell of line 4 is empty") as err:
            read_gps_csv(p, time_unit=unit)
        assert "time_unit='datetime'" not in str(err.value) and "time_format" not in str(err.value)
    (tmp_path / "words.csv").write_text("t,lat,lon\nnoon,51.5,-0.12\n")
    with pytest.raises(ValueError, match=r"time 'noon' \(line 2\) is not a number in s; for date-times pass time_unit='datetime'"):
        read_gps_csv(tmp_path / "words.csv")


def test_csv_with_a_utf8_byte_order_mark_reads_its_first_column(tmp_path: Path):
    p = tmp_path / "excel.csv"
    p.write_bytes("t,lat,lon\r\n0,51.5,-0.12\r\n1,51.5001,-0.12\r\n".encode("utf-8-sig"))
    tr = read_gps_csv(p)
    assert tr.t_us.tolist() == [0, 1_000_000] and tr.valid.all()


def test_outside_accepts_only_error_and_nan_and_the_message_offers_only_those():
    tr = Track.from_utm([0, 1_000_000], [0.0, 1.0], [0.0, 0.0], (56, "J"))
    for bad in ("drop", "bogus"):
        with pytest.raises(ValueError, match=r"outside must be one of \('error', 'nan'\), got '" + bad):
            tr.at(np.array([2e6, 5e5]), outside=bad)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="outside must be one of"):
            geotag(np.array([[0, 10]]), tr, outside=bad)  # type: ignore[arg-type]
    with pytest.raises(GpsCoverageError) as err:
        tr.at(np.array([2e6]))
    assert "outside='nan'" in str(err.value) and "drop'" not in str(err.value)
    assert np.isnan(tr.at(np.array([2e6]), outside="nan")).all()
