"""False alarms and power of the change test (:mod:`atcbias.history`) on simulated recordings.

Simulates ``--recordings`` recordings of the ``small`` preset one day apart (different seeds, the same true
biases; with ``--step-deg`` the azimuth bias of RB's SSR channel is raised by that much from the middle
recording on), estimates each, and runs the change test over the series of every term. Printed: the number of
comparisons without change, their alerts, the standard deviation of their z (1 when the sigmas are right,
below 1 when they are conservative), per term; and the z of the step.

    python -m bench.history_false_alarms --recordings 21
    python -m bench.history_false_alarms --recordings 6 --aircraft 16 --duration 1200 --step-deg 0.25

Measured (2026-12, ``--recordings 21``, 8 aircraft, 15 minutes): 379 comparisons without change, 0 alerts
(0.0027 × 379 ≈ 1.0 expected from a Gaussian z), std of z 0.93; with 24 aircraft over 20 minutes: 417
comparisons, 0 alerts, std 0.89.
"""

from __future__ import annotations

import argparse
import dataclasses
from datetime import UTC, datetime

import numpy as np

from atcbias import history


def scenario(day: int, aircraft: int, duration_s: float, step_deg: float):
    """The ``small`` preset ``day`` days later, with ``aircraft`` aircraft over ``duration_s`` and RB/ssr's
    azimuth bias raised by ``step_deg``."""
    import simulator

    sc = simulator.presets.small()
    radars = list(sc.radars)
    channels = tuple(
        dataclasses.replace(c, azimuth_bias_deg=c.azimuth_bias_deg + step_deg) if c.channel == "ssr" else c
        for c in radars[1].channels
    )
    radars[1] = dataclasses.replace(radars[1], channels=channels)
    return dataclasses.replace(
        sc,
        radars=tuple(radars),
        start_time_s=sc.start_time_s + 86400.0 * day,
        date=datetime.fromtimestamp(sc.start_time_s + 86400.0 * day, UTC).date().isoformat(),
        fleet=dataclasses.replace(sc.fleet, n_aircraft=aircraft),
        duration_s=duration_s,
    )


def main(argv: list[str] | None = None) -> None:
    import estimator
    import simulator
    from worker.jobs import json_safe

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--recordings", type=int, default=21)
    ap.add_argument("--aircraft", type=int, default=8)
    ap.add_argument("--duration", type=float, default=900.0, help="seconds per recording")
    ap.add_argument("--step-deg", type=float, default=0.0, help="RB/ssr azimuth step from the middle recording on")
    ap.add_argument("--seed", type=int, default=1000)
    args = ap.parse_args(argv)
    middle = args.recordings // 2
    points: dict[str, list[dict]] = {}
    for day in range(args.recordings):
        step = args.step_deg if (args.step_deg and day >= middle) else 0.0
        sim = simulator.simulate(scenario(day, args.aircraft, args.duration, step), args.seed + day)
        rep = json_safe(estimator.estimate(sim.recording, estimator.EstimationOptions(iterations=2)).to_json())
        for sensor, p in history.sensor_points(
            job_id=f"j{day}",
            recording_id=f"r{day}",
            finished_at=None,
            **{k: rep[k] for k in ("recording", "sensors", "units")},
        ).items():
            points.setdefault(sensor, []).append(p)
    z: dict[str, list[float]] = {}
    alerts = 0
    for sensor, series in points.items():
        for c in history.series_changes(sensor, series):
            stepped = args.step_deg and (sensor, c["channel"], c["term"]) == ("RB", "ssr", "azimuth_bias_deg")
            if stepped and c["current"]["job_id"] == f"j{middle}":
                print(
                    f"step: Δ = {c['delta']:.4f} deg, σ_Δ = {c['combined_sigma']:.4f}, z = {c['z']:.2f}, "
                    f"p = {c['p_value']:.2e}, alert: {c['alert']}"
                )
                continue
            z.setdefault(c["term"], []).append(c["z"])
            alerts += bool(c["alert"])
    every = np.concatenate([np.asarray(v) for v in z.values()])
    print(
        f"comparisons without change: {every.size}, alerts: {alerts} (expected {every.size * history.FALSE_ALARM_RATE:.2f}), "
        f"std of z: {every.std():.2f}"
    )
    for name, values in z.items():
        v = np.asarray(values)
        print(f"  {name:22s} n={v.size:4d}  std(z)={v.std():.2f}  max|z|={np.abs(v).max():.2f}")


if __name__ == "__main__":
    main()
