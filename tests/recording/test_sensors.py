"""sensors.json: parsing, strict checking with JSON paths, defaults, writing and round trips."""

from __future__ import annotations

import copy
import json
import pickle

import pytest

from estimator.types import ISA, AdsbSensor, Atmosphere, ChannelNoise, RadarSite, SensorSetup, WamSensor
from recording import RecordingError, load_sensors, parse_sensors
from recording.errors import RecordingErrors
from recording.sensors import sensors_to_json, write_sensors_json

CONTRACT_EXAMPLE = {
    "projection_center": {"lat_deg": 46.6, "lon_deg": 7.9},
    "date": "2026-12-04",
    "sensors": [
        {
            "id": "RA",
            "kind": "radar",
            "lat_deg": 46.9,
            "lon_deg": 6.5,
            "alt_m": 420.0,
            "rotation_period_s": 4.0,
            "channels": ["psr", "ssr"],
            "sac": 20,
            "sic": 1,
            "noise": {"psr": {"range_m": 90, "azimuth_deg": 0.09}, "ssr": {"range_m": 60, "azimuth_deg": 0.07}},
        },
        {"id": "ADSB", "kind": "adsb", "sac": 20, "sic": 200},
        {"id": "WAM", "kind": "wam", "sac": 20, "sic": 100, "cell_size_m": 20000},
    ],
}


def example() -> dict:
    return copy.deepcopy(CONTRACT_EXAMPLE)


def one_error(doc) -> RecordingError:
    with pytest.raises(RecordingError) as info:
        parse_sensors(doc)
    err = info.value
    assert not isinstance(err, RecordingErrors), str(err)
    return err


def all_errors(doc) -> list[RecordingError]:
    with pytest.raises(RecordingError) as info:
        parse_sensors(doc)
    err = info.value
    return err.errors if isinstance(err, RecordingErrors) else [err]


# --------------------------------------------------------------------------------------------
# Valid input
# --------------------------------------------------------------------------------------------


def test_contract_example_parses_to_the_shared_types():
    setup = parse_sensors(json.dumps(CONTRACT_EXAMPLE))
    assert setup == SensorSetup(
        projection_center=(46.6, 7.9),
        radars=(
            RadarSite(
                id="RA",
                lat_deg=46.9,
                lon_deg=6.5,
                alt_m=420.0,
                rotation_period_s=4.0,
                channels=("psr", "ssr"),
                noise={"psr": ChannelNoise(90.0, 0.09), "ssr": ChannelNoise(60.0, 0.07)},
                sac=20,
                sic=1,
            ),
        ),
        adsb=(AdsbSensor(id="ADSB", sac=20, sic=200),),
        wam=(WamSensor(id="WAM", sac=20, sic=100, cell_size_m=20000.0),),
        date="2026-12-04",
    )
    assert isinstance(setup.radars[0].noise["psr"].range_m, float)
    assert setup.sensor_ids == ("RA", "ADSB", "WAM")


def test_bytes_with_bom_and_str_and_dict_give_the_same_setup():
    text = json.dumps(CONTRACT_EXAMPLE)
    a = parse_sensors(text)
    assert parse_sensors(b"\xef\xbb\xbf" + text.encode()) == a
    assert parse_sensors(example()) == a


def test_defaults_projection_center_is_mean_of_radar_sites_and_cell_size_20km():
    doc = example()
    del doc["projection_center"], doc["date"]
    doc["sensors"].append(
        {
            "id": "RB",
            "kind": "radar",
            "lat_deg": 47.5,
            "lon_deg": 8.1,
            "alt_m": 0,
            "rotation_period_s": 12,
            "channels": ["modes"],
        }
    )
    del doc["sensors"][2]["cell_size_m"]
    setup = parse_sensors(doc)
    assert setup.projection_center == pytest.approx(((46.9 + 47.5) / 2, (6.5 + 8.1) / 2), abs=1e-12)
    assert setup.wam[0].cell_size_m == 20_000.0
    assert setup.date is None
    assert setup.radars[1].noise == {}
    assert setup.radars[1].sac is None and setup.radars[1].sic is None


def test_default_projection_center_across_the_antimeridian():
    doc = {
        "sensors": [
            {
                "id": "A",
                "kind": "radar",
                "lat_deg": 10,
                "lon_deg": 179.0,
                "alt_m": 0,
                "rotation_period_s": 4,
                "channels": ["psr"],
            },
            {
                "id": "B",
                "kind": "radar",
                "lat_deg": 12,
                "lon_deg": -177.0,
                "alt_m": 0,
                "rotation_period_s": 4,
                "channels": ["psr"],
            },
        ]
    }
    lat, lon = parse_sensors(doc).projection_center
    assert lat == pytest.approx(11.0, abs=1e-12)
    assert lon == pytest.approx(-179.0, abs=1e-12)


def test_round_trip_through_json_file(tmp_path):
    doc = example()
    doc["sensors"][0]["lat_deg"] = 46.912345678901234
    doc["sensors"][0]["noise"]["ssr"]["range_m"] = 1 / 3
    setup = parse_sensors(doc)
    path = write_sensors_json(setup, tmp_path / "sub" / "sensors.json")
    assert load_sensors(path) == setup
    assert parse_sensors(sensors_to_json(setup)) == setup
    # the default projection centre is written explicitly, so it survives a setup without it
    doc2 = example()
    del doc2["projection_center"]
    setup2 = parse_sensors(doc2)
    assert sensors_to_json(setup2)["projection_center"] == {"lat_deg": 46.9, "lon_deg": 6.5}
    assert parse_sensors(sensors_to_json(setup2)) == setup2


def test_wam_and_adsb_only_with_projection_center():
    doc = {
        "projection_center": {"lat_deg": 0, "lon_deg": 0},
        "sensors": [{"id": "W", "kind": "wam"}, {"id": "A", "kind": "adsb"}],
    }
    setup = parse_sensors(doc)
    assert setup.projection_center == (0.0, 0.0) and setup.radars == ()


# --------------------------------------------------------------------------------------------
# Unknown keys and types
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "where, key, column",
    [
        (lambda d: d, "projection_centre", "projection_centre"),
        (lambda d: d["projection_center"], "alt_m", "projection_center.alt_m"),
        (lambda d: d["sensors"][0], "chanels", "sensors[0].chanels"),
        (lambda d: d["sensors"][0]["noise"]["psr"], "range", "sensors[0].noise.psr.range"),
        (lambda d: d["sensors"][2], "cell_size", "sensors[2].cell_size"),
    ],
)
def test_unknown_key_is_rejected_with_its_path(where, key, column):
    doc = example()
    where(doc)[key] = 1
    err = one_error(doc)
    assert err.file == "sensors.json"
    assert err.column == column
    assert f"unknown key {key!r}" in err.reason


def test_unknown_key_suggests_the_close_match():
    doc = example()
    doc["sensors"][0]["rotation_period"] = doc["sensors"][0].pop("rotation_period_s")
    errors = all_errors(doc)
    by_col = {e.column: e for e in errors}
    assert "did you mean 'rotation_period_s'?" in by_col["sensors[0].rotation_period"].reason
    assert by_col["sensors[0].rotation_period_s"].reason == "required key is missing"
    assert len(errors) == 2


def test_key_of_another_kind_is_unknown():
    doc = example()
    doc["sensors"][1]["rotation_period_s"] = 4.0
    err = one_error(doc)
    assert err.column == "sensors[1].rotation_period_s"
    assert "adsb sensor" in err.reason


def test_unknown_kind_and_missing_kind():
    doc = example()
    doc["sensors"][1]["kind"] = "mlat"
    doc["sensors"][2].pop("kind")
    errors = all_errors(doc)
    assert [e.column for e in errors] == ["sensors[1].kind", "sensors[2].kind"]
    assert "radar, adsb, wam" in errors[0].reason and '"mlat"' in errors[0].reason


@pytest.mark.parametrize(
    "path, value, column",
    [
        (("sensors", 0, "lat_deg"), "46.9", "sensors[0].lat_deg"),
        (("sensors", 0, "sac"), True, "sensors[0].sac"),
        (("sensors", 0, "sac"), 20.0, "sensors[0].sac"),
        (("sensors", 0, "channels"), "psr", "sensors[0].channels"),
        (("sensors", 0, "alt_m"), None, "sensors[0].alt_m"),
        (("sensors", 0, "id"), 7, "sensors[0].id"),
    ],
)
def test_wrong_types_are_rejected_not_coerced(path, value, column):
    doc = example()
    target = doc
    for p in path[:-1]:
        target = target[p]
    target[path[-1]] = value
    err = one_error(doc)
    assert err.column == column
    assert err.reason.startswith("must be")


def test_non_finite_numbers_are_rejected():
    text = json.dumps(CONTRACT_EXAMPLE).replace('"alt_m": 420.0', '"alt_m": NaN')
    err = one_error(text)
    assert err.column == "sensors[0].alt_m" and "finite" in err.reason


def test_invalid_json_names_the_line():
    text = json.dumps(CONTRACT_EXAMPLE, indent=2).replace('"kind": "adsb",', '"kind": "adsb"')
    err = one_error(text)
    assert err.line is not None and err.line > 1
    assert err.reason.startswith("invalid JSON")
    assert err.column is None


def test_duplicate_key_is_rejected():
    text = json.dumps(CONTRACT_EXAMPLE).replace('"sac": 20, "sic": 1', '"sac": 20, "sic": 1, "sac": 21')
    err = one_error(text)
    assert "'sac' appears twice" in err.reason


def test_top_level_must_be_an_object_with_sensors():
    assert "JSON object" in one_error("[1, 2]").reason
    assert one_error("{}").column == "sensors"
    err = one_error({"sensors": []})
    assert err.column == "sensors" and "at least 1" in err.reason


# --------------------------------------------------------------------------------------------
# Value rules
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "key, value",
    [
        ("lat_deg", 90.5),
        ("lat_deg", -91),
        ("lon_deg", 180.01),
        ("lon_deg", -181),
        ("rotation_period_s", 0),
        ("rotation_period_s", -4.0),
        ("sac", 256),
        ("sic", -1),
    ],
)
def test_radar_value_ranges(key, value):
    doc = example()
    doc["sensors"][0][key] = value
    err = one_error(doc)
    assert err.column == f"sensors[0].{key}"
    assert json.dumps(value) in err.reason


def test_boundary_values_are_accepted():
    doc = example()
    doc["sensors"][0].update(lat_deg=-90, lon_deg=180, sac=0, sic=255)
    doc["projection_center"] = {"lat_deg": 90, "lon_deg": -180}
    setup = parse_sensors(doc)
    assert setup.radars[0].lat_deg == -90.0 and setup.radars[0].sic == 255


def test_rotation_period_is_required_for_radars():
    doc = example()
    del doc["sensors"][0]["rotation_period_s"]
    err = one_error(doc)
    assert err.column == "sensors[0].rotation_period_s" and err.reason == "required key is missing"


@pytest.mark.parametrize(
    "channels, column, text",
    [
        ([], "sensors[0].channels", "at least 1"),
        (["psr", "mode-s"], "sensors[0].channels[1]", "'psr', 'ssr' or 'modes'"),
        (["psr", "ssr", "psr"], "sensors[0].channels[2]", "listed twice"),
    ],
)
def test_channels_rules(channels, column, text):
    doc = example()
    doc["sensors"][0]["channels"] = channels
    doc["sensors"][0].pop("noise")
    err = one_error(doc)
    assert err.column == column and text in err.reason


def test_noise_for_a_channel_the_radar_lacks():
    doc = example()
    doc["sensors"][0]["noise"]["modes"] = {"range_m": 40, "azimuth_deg": 0.05}
    err = one_error(doc)
    assert err.column == "sensors[0].noise.modes"
    assert "not among this radar's channels (psr, ssr)" in err.reason


def test_noise_needs_positive_range_and_azimuth():
    doc = example()
    doc["sensors"][0]["noise"]["psr"] = {"range_m": 0, "azimuth_deg": 0.1}
    err = one_error(doc)
    assert err.column == "sensors[0].noise.psr.range_m"
    doc["sensors"][0]["noise"]["psr"] = {"range_m": 10}
    err = one_error(doc)
    assert err.column == "sensors[0].noise.psr.azimuth_deg" and err.reason == "required key is missing"


def test_cell_size_must_be_positive():
    doc = example()
    doc["sensors"][2]["cell_size_m"] = 0
    assert one_error(doc).column == "sensors[2].cell_size_m"


def test_ids_unique_nonempty_and_trimmed():
    doc = example()
    doc["sensors"][2]["id"] = "RA"
    err = one_error(doc)
    assert err.column == "sensors[2].id" and "already used by sensors[0]" in err.reason
    doc = example()
    doc["sensors"][1]["id"] = ""
    assert one_error(doc).column == "sensors[1].id"
    doc["sensors"][1]["id"] = " ADSB"
    assert "white space" in one_error(doc).reason


def test_sac_sic_pairs_unique_and_together():
    doc = example()
    doc["sensors"][2]["sic"] = 1
    err = one_error(doc)
    assert err.column == "sensors[2].sic" and "(20, 1)" in err.reason and "sensors[0]" in err.reason
    doc = example()
    del doc["sensors"][1]["sic"]
    err = one_error(doc)
    assert err.column == "sensors[1].sic" and "sac is given without sic" in err.reason
    doc = example()  # same sic under another sac is a different sensor
    doc["sensors"][2]["sac"], doc["sensors"][2]["sic"] = 21, 1
    assert parse_sensors(doc).wam[0].sac == 21


def test_projection_center_required_without_radars():
    doc = {"sensors": [{"id": "A", "kind": "adsb"}, {"id": "W", "kind": "wam"}]}
    err = one_error(doc)
    assert err.column == "projection_center" and "no radars" in err.reason


@pytest.mark.parametrize("date", ["2026-13-01", "04.12.2026", "2026-2-3", "2026-02-30", "2026-12-04T00:00"])
def test_date_must_be_iso(date):
    doc = example()
    doc["date"] = date
    err = one_error(doc)
    assert err.column == "date" and "YYYY-MM-DD" in err.reason


def test_many_problems_are_reported_together_in_path_order():
    doc = example()
    doc["sensors"][2]["cell_size_m"] = -1
    doc["sensors"][0]["lat_deg"] = 100
    doc["sensors"][1]["sac"] = 300
    doc["date"] = "tomorrow"
    with pytest.raises(RecordingErrors) as info:
        parse_sensors(doc)
    err = info.value
    assert err.total == 4
    assert [e.column for e in err.errors] == ["sensors[0].lat_deg", "sensors[1].sac", "sensors[2].cell_size_m", "date"]
    details = err.to_details()
    json.dumps(details)
    assert details["error_count"] == 4 and len(details["errors"]) == 4
    assert "4 problems in sensors.json" in str(err)


def test_load_sensors_names_the_file_and_errors_pickle(tmp_path):
    path = tmp_path / "site.json"
    doc = example()
    doc["sensors"][0]["chanels"] = ["psr"]
    path.write_text(json.dumps(doc))
    with pytest.raises(RecordingError) as info:
        load_sensors(path)
    err = info.value
    assert err.file == "site.json" and err.column == "sensors[0].chanels"
    assert str(err).startswith("site.json, column sensors[0].chanels: unknown key 'chanels'")
    again = pickle.loads(pickle.dumps(err))
    assert type(again) is type(err) and again.to_details() == err.to_details() and str(again) == str(err)
    with pytest.raises(RecordingError) as info:
        load_sensors(tmp_path / "missing.json")
    assert info.value.file == "missing.json" and "not found" in info.value.reason


def test_error_message_format():
    err = RecordingError("radar.csv", "361.2 is outside [0, 360)", row=17, line=18, column="azimuth_deg")
    assert str(err) == "radar.csv, row 17 (line 18), column azimuth_deg: 361.2 is outside [0, 360)"
    assert isinstance(err, ValueError)
    assert err.to_details() == {
        "file": "radar.csv",
        "row": 17,
        "line": 18,
        "column": "azimuth_deg",
        "offset": None,
        "reason": "361.2 is outside [0, 360)",
    }
    assert str(RecordingError("x.ast", "bad block", offset=1234)) == "x.ast, offset 1234: bad block"


def test_write_refuses_an_invalid_setup(tmp_path):
    setup = parse_sensors(example())
    bad = SensorSetup(projection_center=setup.projection_center, radars=setup.radars, adsb=(AdsbSensor(id="RA"),))
    with pytest.raises(RecordingError) as info:
        write_sensors_json(bad, tmp_path / "sensors.json")
    assert info.value.column == "sensors[1].id" and not (tmp_path / "sensors.json").exists()


# --------------------------------------------------------------------------------------------
# Heights: geoid undulation and the day's atmosphere
# --------------------------------------------------------------------------------------------


def test_atmosphere_and_geoid_default_to_isa_and_zero():
    setup = parse_sensors(example())
    assert setup.atmosphere == Atmosphere(qnh_hpa=1013.25, temperature_deviation_k=0.0) == ISA
    assert setup.geoid_undulation_m == 0.0
    assert "atmosphere" not in sensors_to_json(setup) and "geoid_undulation_m" not in sensors_to_json(setup)


def test_atmosphere_and_geoid_round_trip(tmp_path):
    doc = example()
    doc["geoid_undulation_m"] = 49.5
    doc["atmosphere"] = {"qnh_hpa": 1030, "temperature_deviation_k": -12.5}
    setup = parse_sensors(doc)
    assert setup.geoid_undulation_m == 49.5
    assert setup.atmosphere == Atmosphere(qnh_hpa=1030.0, temperature_deviation_k=-12.5)
    assert isinstance(setup.atmosphere.qnh_hpa, float)
    assert load_sensors(write_sensors_json(setup, tmp_path / "sensors.json")) == setup
    doc["atmosphere"] = {"qnh_hpa": 990.0}  # one key given: the other keeps its ISA value
    assert parse_sensors(doc).atmosphere == Atmosphere(qnh_hpa=990.0, temperature_deviation_k=0.0)


@pytest.mark.parametrize(
    "key, value, column",
    [
        ("geoid_undulation_m", 120.5, "geoid_undulation_m"),
        ("geoid_undulation_m", -121, "geoid_undulation_m"),
        ("geoid_undulation_m", "12", "geoid_undulation_m"),
        ("atmosphere", {"qnh_hpa": 899.9}, "atmosphere.qnh_hpa"),
        ("atmosphere", {"qnh_hpa": 1100.1}, "atmosphere.qnh_hpa"),
        ("atmosphere", {"temperature_deviation_k": 60.5}, "atmosphere.temperature_deviation_k"),
        ("atmosphere", {"temperature_deviation_k": -61}, "atmosphere.temperature_deviation_k"),
        ("atmosphere", {"qnh": 1000}, "atmosphere.qnh"),
    ],
)
def test_atmosphere_and_geoid_ranges(key, value, column):
    doc = example()
    doc[key] = value
    err = one_error(doc)
    assert err.column == column
    if column == "atmosphere.qnh":
        assert "did you mean 'qnh_hpa'?" in err.reason
    for boundary in (
        {"qnh_hpa": 900, "temperature_deviation_k": -60},
        {"qnh_hpa": 1100, "temperature_deviation_k": 60},
    ):
        ok = example()
        ok["atmosphere"], ok["geoid_undulation_m"] = boundary, (120 if boundary["qnh_hpa"] > 1000 else -120)
        parse_sensors(ok)


# --------------------------------------------------------------------------------------------
# Hostile input: always a RecordingError, never an uncaught exception
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("text", ["[" * 200_000, '{"a":' * 200_000, '{"sensors": ' + "[" * 33 + "]" * 33 + "}"])
def test_deep_nesting_is_refused_before_parsing(text):
    err = one_error(text)
    assert err.file == "sensors.json" and "nested more than 32 deep" in err.reason and err.line == 1


def test_nesting_inside_strings_does_not_count():
    doc = example()
    doc["sensors"][0]["id"] = "[{" * 40 + '\\"'
    assert parse_sensors(json.dumps(doc)).radars[0].id == "[{" * 40 + '\\"'
    deep = json.dumps(example(), indent=1).replace('"sensors": [', '"sensors": [\n' + "[" * 40 + "]" * 40 + ",")
    err = one_error(deep)
    line = 1 + next(i for i, text in enumerate(deep.splitlines()) if text.startswith("[["))
    assert err.line == line and "nested" in err.reason  # the line where the limit is passed


def test_deeply_nested_dict_is_a_recording_error():
    doc = example()
    inner: dict = {}
    doc["sensors"][0]["noise"] = inner
    for _ in range(100_000):
        inner["x"] = {}
        inner = inner["x"]
    err = one_error(doc)
    assert "not representable as JSON" in err.reason and "Recursion" in err.reason


@pytest.mark.parametrize("literal", ["1" * 5000, "-" + "9" * 101, "0." + "1" * 200, "1e" + "0" * 150])
def test_long_numbers_are_refused(literal):
    text = json.dumps(example()).replace('"alt_m": 420.0', '"alt_m": ' + literal)
    err = one_error(text)
    assert f"a number of {len(literal)} characters" in err.reason and "at most 100" in err.reason


def test_file_size_is_capped(tmp_path):
    doc = example()
    doc["sensors"][0]["id"] = "R" * (1 << 20)
    big = json.dumps(doc).encode()
    err = one_error(big)
    assert "at most 1048576 (1 MiB)" in err.reason
    p = tmp_path / "sensors.json"
    p.write_bytes(big)
    with pytest.raises(RecordingError) as info:
        load_sensors(p)
    assert info.value.file == "sensors.json" and "more than 1048576 bytes" in info.value.reason
    assert "at most 1048576" in one_error(big.decode()).reason  # text is measured in UTF-8 octets


@pytest.mark.parametrize("date", ["9999-12-29", "9999-12-31", "0001-01-01", "1969-12-31", "2100-01-01"])
def test_date_must_lie_in_the_accepted_years(date):
    """A date near the calendar's ends made the time check (date +- 2 days) overflow: now a plain error."""
    doc = example()
    doc["date"] = date
    err = one_error(doc)
    assert err.file == "sensors.json" and err.column == "date"
    assert "between 1970-01-01 and 2099-12-31" in err.reason and date in err.reason


@pytest.mark.parametrize("date", ["1970-01-01", "2099-12-31"])
def test_the_first_and_last_accepted_dates(date, tmp_path):
    from recording.tables import time_window

    doc = example()
    doc["date"] = date
    setup = parse_sensors(doc)
    lo, hi, _ = time_window(setup)
    assert hi - lo == 5 * 86400.0


def test_days_widen_the_time_check_to_the_days_the_data_spans(tmp_path):
    """``days`` (with ``date``): the time window runs from ``date`` - 2 d to ``date`` + ``days`` + 2 d, so a week
    of traffic is one recording; it round-trips through ``write_sensors_json`` (1, the default, is not
    written)."""
    from recording.tables import time_window

    doc = example()
    doc["date"] = "2026-12-04"
    one = parse_sensors(doc)
    doc["days"] = 7
    week = parse_sensors(doc)
    assert (one.days, week.days) == (1, 7)
    lo1, hi1, _ = time_window(one)
    lo7, hi7, text = time_window(week)
    assert lo7 == lo1 and hi7 - hi1 == 6 * 86400.0 and hi7 - lo7 == 11 * 86400.0
    assert "[2026-12-02, 2026-12-13) UTC: the sensors.json date 2026-12-04 and the 7 days from it +- 2 days" in text
    assert parse_sensors(json.loads(write_sensors_json(week, tmp_path / "s.json").read_text())) == week
    assert "days" not in json.loads(write_sensors_json(one, tmp_path / "t.json").read_text())


@pytest.mark.parametrize("days", [0, 32, -1, 1.5, True, "7"])
def test_days_must_be_a_whole_number_of_days_from_1_to_31(days):
    doc = example()
    doc["date"] = "2026-12-04"
    doc["days"] = days
    assert one_error(doc).column == "days"


def test_days_need_a_date():
    doc = example()
    doc.pop("date", None)
    doc["days"] = 3
    err = one_error(doc)
    assert err.column == "days" and "needs `date`" in err.reason
