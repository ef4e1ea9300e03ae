"""Association speed on a day of traffic: ``python -m bench.bench_association [--aircraft N] [--hours H]``.

The load is made cheaply from one simulated scenario (``full`` by default: five radars, ADS-B, WAM,
clutter, reused codes): the scenario's tables are copied ``k`` times, copy ``i`` shifted in time by
``i * (hours * 3600 - duration) / (k - 1)`` seconds, with its own ICAO addresses (a shift in time is the
only transformation that keeps the plots of several radars consistent with one another). The Mode 3/A
codes are kept, so the same codes fly at once in different copies (code reuse). ``k`` is chosen to
reach ``--aircraft`` flights over ``--hours`` hours.

Prints the number of rows, the association time per step, the throughput, and purity/completeness of
the secondary and primary channels against the copies' true labels (definitions in
``scripts/association_report.py``).
"""

from __future__ import annotations

import argparse
import resource
import sys
import time

import numpy as np

from bench.bench_report_day import copy_addresses
from estimator.association import associate
from estimator.types import Recording


def replicate(preset: str, seed: int, aircraft: int, hours: float):
    """``(recording, truth_labels, n_flights)``: copies of one simulated scenario spread over ``hours``."""
    import simulator

    sim = simulator.simulate(preset, seed, labels=False)
    n_per = len(sim.truth.targets)
    k = max(1, int(round(aircraft / n_per)))
    duration = float(sim.scenario.duration_s)
    span = max(hours * 3600.0 - duration, 0.0)
    shifts = np.arange(k) * (span / max(k - 1, 1))
    rec = sim.recording
    address_of = copy_addresses([rec.radar, rec.adsb, rec.wam])

    def copies(tbl, labels):
        if tbl is None:
            return None, None
        parts, labs = [], []
        for i, sh in enumerate(shifts):
            parts.append(tbl.replace(time=tbl.time + sh, address=address_of(tbl, i)))
            labs.append(np.where(labels != "", np.char.add(f"{i}:", labels), ""))
        return type(tbl).concat(parts), np.concatenate(labs)

    radar, lr = copies(rec.radar, sim.truth_labels["radar"])
    adsb, la = copies(rec.adsb, sim.truth_labels.get("adsb", np.zeros(0, "<U1")))
    wam, lw = copies(rec.wam, sim.truth_labels.get("wam", np.zeros(0, "<U1")))
    truth = {"radar": lr}
    if adsb is not None:
        truth["adsb"] = la
    if wam is not None:
        truth["wam"] = lw
    return Recording(setup=rec.setup, radar=radar, adsb=adsb, wam=wam), truth, k * n_per


def _scores(result, truth) -> dict[str, tuple[float, float]]:
    """Purity and completeness of secondary and primary rows (vectorised; see scripts/association_report.py)."""
    assigned, true, primary = [], [], []
    for t in ("radar", "adsb", "wam"):
        tbl = getattr(result.recording, t)
        if tbl is None:
            continue
        assigned.append(np.asarray(tbl.track).astype(str))
        true.append(np.asarray(truth[t]).astype(str))
        primary.append(tbl.channel == "psr" if t == "radar" else np.zeros(len(tbl), dtype=bool))
    a, tr, prim = np.concatenate(assigned), np.concatenate(true), np.concatenate(primary)
    ua, ia = np.unique(a, return_inverse=True)
    ut, it = np.unique(tr, return_inverse=True)
    has = a != ""
    pair = ia[has].astype(np.int64) * ut.size + it[has]
    pu, pc = np.unique(pair, return_counts=True)
    # majority truth of each label, majority label of each truth
    lab_of = pu // ut.size
    tru_of = pu % ut.size
    o = np.lexsort((-pc, lab_of))
    first = np.r_[True, lab_of[o][1:] != lab_of[o][:-1]]
    maj_truth = np.full(ua.size, -1)
    maj_truth[lab_of[o][first]] = tru_of[o][first]
    o2 = np.lexsort((-pc, tru_of))
    first2 = np.r_[True, tru_of[o2][1:] != tru_of[o2][:-1]]
    own_label = np.full(ut.size, -1)
    own_label[tru_of[o2][first2]] = lab_of[o2][first2]
    real = tr != ""
    out = {}
    for name, sel in (("secondary", ~prim), ("primary", prim)):
        s_as = sel & has
        pure = (maj_truth[ia[s_as]] == it[s_as]) & real[s_as]
        s_real = sel & real
        comp = has[s_real] & (own_label[it[s_real]] == ia[s_real])
        out[name] = (
            float(pure.mean()) if pure.size else float("nan"),
            float(comp.mean()) if comp.size else float("nan"),
        )
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="full")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--aircraft", type=int, default=2000, help="flights in the load")
    ap.add_argument("--hours", type=float, default=24.0)
    ap.add_argument("--no-score", action="store_true", help="skip purity/completeness")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rec, truth, flights = replicate(args.preset, args.seed, args.aircraft, args.hours)
    t_gen = time.perf_counter() - t0
    counts = rec.table_counts()
    rows = sum(counts.values())
    print(
        f"load: {flights} flights over {args.hours:g} h from preset {args.preset!r}, {rows:,} rows "
        f"({', '.join(f'{k} {v:,}' for k, v in counts.items())}); made in {t_gen:.1f} s"
    )
    # first call compiles (or loads the numba cache); time a second, warm call on a small slice
    small = Recording(setup=rec.setup, radar=rec.radar.take(np.arange(min(2000, len(rec.radar)))))
    associate(small)
    t0 = time.perf_counter()
    res = associate(rec)
    dt = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"associate: {dt:.1f} s, {rows / dt / 1e6:.2f} M rows/s, peak RSS {peak:,.0f} MB")
    print("  steps (s): " + ", ".join(f"{k} {v:.1f}" for k, v in res.report.timings.items()))
    print(f"  aircraft: {res.report.aircraft} (flights in the load: {flights})")
    if not args.no_score:
        sc = _scores(res, truth)
        for k, (p, c) in sc.items():
            print(f"  {k:9} purity {100 * p:.3f}%  completeness {100 * c:.3f}%")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
