"""Corrected tables as ASTERIX (``GET /jobs/{id}/corrected/{table}?format=asterix``) against the API in-process
(embedded default, jobs run inline as the workers run them).

- Round trip: the ``small_full`` simulation uploaded as ASTERIX (CAT048+CAT034, CAT021, CAT020), its job run,
  each corrected table downloaded as ASTERIX, decoded with the project's decoder and compared with the same
  table downloaded as Parquet: every corrected value within half an LSB of the encoder's quantisation, records
  in corrected-time order, the other columns as they were; the file is made once and then served from storage.
- A table ASTERIX cannot carry is 422 ``not_encodable`` naming the sensor, column and reason (a radar without
  sac/sic in sensors.json, a corrected range of 256 NM or more), nothing is stored, CSV still works.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from fastapi.testclient import TestClient

from api.app import create_app
from recording import load_sensors
from recording.asterix import decode_asterix
from tests.service.test_api import assert_error, auth, make_settings, new_key, upload

HALF_T = 1 / 256  # s: half of 1/128 s (I048/140, I021/071, I020/140)
HALF_RANGE_M = 1852 / 512  # half of 1/256 NM (I048/040 RHO)
HALF_AZ_DEG = 360 / 2**17  # half of 360/2^16 deg (I048/040 THETA)
HALF_LATLON_DEG = {"adsb": 90 / 2**30, "wam": 90 / 2**25}  # half of I021/131's and I020/041's LSB
TOLERANCE = 1e-9  # float64 arithmetic of the decoder


@pytest.fixture
def settings(tmp_path):
    return make_settings(tmp_path)


@pytest.fixture
def client(settings):
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


def run_job(settings, client, key: str, directory: Path) -> dict:
    """Upload the recording in ``directory``, run its job inline (one iteration) and return the job."""
    from atcbias.storage import LocalStorage
    from worker import jobs
    from worker.runtime import Runtime

    up = upload(client, key, directory)
    assert up.status_code == 201, up.text
    job = client.post("/jobs", json={"recording_id": up.json()["id"], "options": {"iterations": 1}}, headers=auth(key))
    assert job.status_code == 202, job.text
    jobs.clear_caches()
    storage = LocalStorage(settings.data_path / "storage")
    jobs.run_inline(Runtime(settings=settings, storage=storage, worker="test"), job.json()["id"])
    done = client.get(f"/jobs/{job.json()['id']}", headers=auth(key)).json()
    assert done["status"] == "succeeded", done
    return done


def stored_asterix(settings, job_id: str) -> list[Path]:
    return sorted((settings.data_path / "storage" / "jobs" / job_id / "corrected").glob("*.ast"))


@pytest.fixture(scope="module")
def asterix_dir(tmp_path_factory) -> Path:
    """The ``small_full`` preset (radars, ADS-B, WAM) written as ASTERIX files with its sensors.json."""
    import simulator
    from simulator.cli import write_simulation

    out = tmp_path_factory.mktemp("small_full_asterix")
    write_simulation(simulator.simulate("small_full", 3), out, "asterix")
    (out / "truth.json").unlink()
    assert sorted(p.name for p in out.iterdir()) == ["adsb.ast", "radar.ast", "sensors.json", "wam.ast"]
    return out


def _by_corrected_time(table) -> dict[str, np.ndarray]:
    """The Parquet download's columns in the order the ASTERIX file holds the records (corrected time); text
    columns as numpy strings with "" for null, as the decoder gives them."""
    order = np.argsort(table.column("time_corrected").to_numpy(), kind="stable")
    out = {}
    for name, col in zip(table.column_names, table.columns, strict=True):
        text = pa.types.is_string(col.type)
        out[name] = (col.fill_null("").to_numpy().astype(str) if text else col.to_numpy())[order]
    return out


def _assert_radar(want: dict[str, np.ndarray], got) -> None:
    assert np.max(np.abs(got.time - want["time_corrected"])) <= HALF_T + TOLERANCE
    assert np.max(np.abs(got.range_m - want["range_m_corrected"])) <= HALF_RANGE_M + TOLERANCE
    d_az = np.abs((got.azimuth_deg - want["azimuth_deg_corrected"] + 180.0) % 360.0 - 180.0)
    assert np.max(d_az) <= HALF_AZ_DEG + TOLERANCE
    # the corrections moved the values by more than the quantisation: the file carries the corrected ones
    assert np.max(np.abs(got.range_m - want["range_m"])) > 10 * HALF_RANGE_M
    for c in ("sensor", "channel", "mode3a", "address"):
        assert np.array_equal(getattr(got, c), want[c]), c


def _assert_latlon(kind: str, want: dict[str, np.ndarray], got) -> None:
    assert np.max(np.abs(got.time - want["time_corrected"])) <= HALF_T + TOLERANCE
    for c in ("lat_deg", "lon_deg"):
        source = f"{c}_corrected" if kind == "wam" else c
        assert np.max(np.abs(getattr(got, c) - want[source])) <= HALF_LATLON_DEG[kind] + 1e-12, c
    for c in ("sensor", "address"):
        assert np.array_equal(getattr(got, c), want[c]), c


def test_asterix_in_gives_the_corrected_values_as_asterix_out(settings, client, asterix_dir):
    key = new_key(settings)
    job = run_job(settings, client, key, asterix_dir)
    setup = load_sensors(asterix_dir / "sensors.json")
    h = auth(key)
    for kind in ("radar", "adsb", "wam"):
        url = f"/jobs/{job['id']}/corrected/{kind}"
        r = client.get(url, params={"format": "asterix"}, headers=h)
        assert r.status_code == 200, r.text
        assert r.headers["content-type"] == "application/octet-stream"
        assert r.headers["content-disposition"] == f'attachment; filename="corrected_{kind}.ast"'
        parquet = pq.read_table(io.BytesIO(client.get(url, params={"format": "parquet"}, headers=h).content))
        want = _by_corrected_time(parquet)
        result = decode_asterix(r.content, setup, f"corrected_{kind}.ast")
        assert result.summary.skipped_total == 0 and not result.summary.unmatched and not result.summary.dropped
        got = getattr(result, kind)
        assert len(got) == parquet.num_rows > 100, kind
        if kind == "radar":
            _assert_radar(want, got)
            for radar in setup.radars:  # CAT034 north markers at the configured rotation period
                rotation = result.summary.rotation[radar.id]
                assert rotation.north_markers > 10 and rotation.missed_markers == 0
                assert abs(rotation.period_s - radar.rotation_period_s) <= 1 / 128
        else:
            _assert_latlon(kind, want, got)
        again = client.get(url, params={"format": "asterix"}, headers=h)
        assert again.status_code == 200 and again.content == r.content
    # made once per table and kept beside the stored Parquet
    assert [p.name for p in stored_asterix(settings, job["id"])] == ["adsb.ast", "radar.ast", "wam.ast"]


def _recording_without_sac_sic(small_dir: Path, out: Path) -> None:
    config = json.loads((small_dir / "sensors.json").read_text())
    rb = next(s for s in config["sensors"] if s["id"] == "RB")
    del rb["sac"], rb["sic"]
    (out / "sensors.json").write_text(json.dumps(config))
    (out / "radar.csv").write_bytes((small_dir / "radar.csv").read_bytes())


def _recording_with_a_far_plot(small_dir: Path, out: Path) -> None:
    """RA's plot on data row 7 of radar.csv moved to 480 km (259 NM), no track label: the corrected range is
    beyond I048/040's 256 NM."""
    (out / "sensors.json").write_bytes((small_dir / "sensors.json").read_bytes())
    lines = (small_dir / "radar.csv").read_text().splitlines()
    header = lines[0].split(",")
    row = next(i for i, ln in enumerate(lines[1:]) if ln.split(",")[header.index("sensor")] == "RA" and i >= 7)
    cells = lines[row + 1].split(",")
    cells[header.index("range_m")] = "480000.0"
    cells[header.index("track")] = ""
    lines[row + 1] = ",".join(cells)
    (out / "radar.csv").write_text("\n".join(lines) + "\n")
    (out / "row.txt").write_text(str(row))


@pytest.mark.parametrize(
    "make,sensor,column,fragment",
    [
        (_recording_without_sac_sic, "RB", None, "no sac/sic in sensors.json"),
        (_recording_with_a_far_plot, "RA", "range_m_corrected", "outside [0, 256) NM"),
    ],
    ids=["no-sac-sic", "range-beyond-256-nm"],
)
def test_a_table_asterix_cannot_carry_is_a_clear_422(
    settings, client, small_dir, tmp_path, make, sensor, column, fragment
):
    rec_dir = tmp_path / "rec"
    rec_dir.mkdir()
    make(small_dir, rec_dir)
    row_file = rec_dir / "row.txt"
    row = int(row_file.read_text()) if row_file.exists() else None
    row_file.unlink(missing_ok=True)
    key = new_key(settings)
    job = run_job(settings, client, key, rec_dir)
    url = f"/jobs/{job['id']}/corrected/radar"
    for _ in range(2):  # nothing is stored: the second request is answered the same
        error = assert_error(client.get(url, params={"format": "asterix"}, headers=auth(key)), 422, "not_encodable")
        assert fragment in error["message"] and f"sensor {sensor}" in error["message"], error
        details = error["details"]
        assert details["format"] == "asterix" and details["table"] == "radar" and details["sensor"] == sensor
        assert details["column"] == column and fragment in details["reason"]
        if row is not None:
            assert details["row"] == row and details["value"] > 256 * 1852
    assert stored_asterix(settings, job["id"]) == []
    csv = client.get(url, headers=auth(key))
    assert csv.status_code == 200 and csv.text.startswith("time,")
