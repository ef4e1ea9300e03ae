"""End to end: the same simulated recording as CSV and as ASTERIX gives the same bias estimates.

Both runs are unlabelled (ASTERIX carries no association label), so both go through the association;
the ASTERIX run also carries the format's quantisation (1/256 NM, 360/2^16 deg, 1/128 s, 1/4 FL).
Acceptance: every estimated term within 10% of its sigma of the CSV run.
"""

from __future__ import annotations

import pytest

import estimator
from recording import load_recording_dir
from recording.asterix import write_asterix
from recording.sensors import write_sensors_json
from simulator import simulate


@pytest.mark.parametrize("preset,seed", [("small_full", 1)])
def test_asterix_and_csv_runs_agree(tmp_path, preset, seed):
    sim = simulate(preset, seed, labels=False)
    write_sensors_json(sim.recording.setup, tmp_path / "sensors.json")
    write_asterix(sim.recording, tmp_path)
    rec_ast = load_recording_dir(tmp_path)
    for table in ("radar", "adsb", "wam"):
        assert len(getattr(rec_ast, table)) == len(getattr(sim.recording, table))
    r_csv = estimator.estimate(sim.recording)
    r_ast = estimator.estimate(rec_ast)
    compared = 0
    for s in r_csv.sensors:
        a = r_ast.channel(s.sensor, s.channel)
        for name, t in s.terms.items():
            if t.sigma > 0:
                assert abs(a.terms[name].estimate - t.estimate) < 0.1 * t.sigma, (s.sensor, s.channel, name)
                compared += 1
    assert compared >= 4 * 6 + 1
    cells_csv = {tuple(c.cell): c for c in r_csv.cells}
    for c in r_ast.cells:
        ref = cells_csv[tuple(c.cell)]
        for name, t in ref.terms.items():
            if t.observable:
                assert abs(c.terms[name].estimate - t.estimate) < 0.1 * t.sigma, (c.cell, name)


@pytest.mark.slow
def test_paper_scenario_asterix_and_csv_runs_agree(tmp_path):
    sim = simulate("paper", 2, labels=False)
    write_sensors_json(sim.recording.setup, tmp_path / "sensors.json")
    write_asterix(sim.recording, tmp_path)
    r_csv = estimator.estimate(sim.recording)
    r_ast = estimator.estimate(load_recording_dir(tmp_path))
    for s in r_csv.sensors:
        a = r_ast.channel(s.sensor, s.channel)
        for name, t in s.terms.items():
            assert abs(a.terms[name].estimate - t.estimate) < 0.1 * t.sigma, (s.sensor, s.channel, name)
