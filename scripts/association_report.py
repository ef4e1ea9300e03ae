"""Association quality against simulator truth, and what it does to the bias estimates.

Run: ``.venv/bin/python scripts/association_report.py [--preset full] [--seeds 10] [--clutter RATE]
[--code-pool K] [--estimate-seeds 3]``.

For each seed the simulator makes an unlabelled recording (``labels=False``: empty ``track`` columns, the
true aircraft of every row kept in ``truth_labels``; the ``full`` preset has PSR clutter, 7000/2000 on
several aircraft at once, a same-code close pair, squawk changes and a same-height crossing);
``--clutter`` overrides the false plots per PSR scan and ``--code-pool K`` additionally collapses every
Mode 3/A code onto K codes (heavier reuse). :func:`estimator.association.associate` labels it, then per
channel (``sensor/channel``):

* the *owner* of an assigned label is the true aircraft holding most of that label's rows (all tables);
  the *label* of a true aircraft is the assigned label holding most of its rows;
* **purity** = associated rows whose label's owner is their own aircraft / associated rows (an
  associated clutter plot is impure);
* **completeness** = rows of true aircraft carrying their aircraft's label / rows of true aircraft
  (clutter excluded; rows left out count as incomplete).

Targets: >= 99% for secondary channels (SSR, Mode S, ADS-B, WAM), >= 97% for primary (PSR).

Bias estimates: for ``--estimate-seeds`` seeds, :func:`estimator.estimate` runs on the labelled recording
(true labels) and on the associated unlabelled one; per bias term, the RMS error against the truth over
all channels and seeds is printed for both, with their ratio (target <= 1.2).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

TABLES = ("radar", "adsb", "wam")


def channel_names(recording) -> dict[str, np.ndarray]:
    out = {}
    for t in TABLES:
        tbl = getattr(recording, t)
        if tbl is None:
            continue
        if t == "radar":
            out[t] = np.char.add(np.char.add(tbl.sensor.astype(str), "/"), tbl.channel.astype(str))
        else:
            out[t] = np.char.add(tbl.sensor.astype(str), f"/{t}")
    return out


def channel_scores(recording, truth_labels: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Purity and completeness per channel (module docstring), with row counts."""
    names = channel_names(recording)
    assigned = np.concatenate([np.asarray(getattr(recording, t).track).astype(str) for t in names])
    true = np.concatenate([np.asarray(truth_labels[t]).astype(str) for t in names])
    chan = np.concatenate([names[t] for t in names])
    ua, ia = np.unique(assigned, return_inverse=True)
    ut, it = np.unique(true, return_inverse=True)
    has, real = assigned != "", true != ""
    pu, pc = np.unique(ia[has].astype(np.int64) * ut.size + it[has], return_counts=True)
    lab, tru = pu // ut.size, pu % ut.size
    o = np.lexsort((-pc, lab))
    first = np.r_[True, lab[o][1:] != lab[o][:-1]]
    owner = np.full(ua.size, -1)
    owner[lab[o][first]] = tru[o][first]
    sel = real[has]
    pu2, pc2 = np.unique(ia[has][sel].astype(np.int64) * ut.size + it[has][sel], return_counts=True)
    lab2, tru2 = pu2 // ut.size, pu2 % ut.size
    o2 = np.lexsort((-pc2, tru2))
    first2 = np.r_[True, tru2[o2][1:] != tru2[o2][:-1]]
    label = np.full(ut.size, -1)
    label[tru2[o2][first2]] = lab2[o2][first2]
    out = {}
    for c in np.unique(chan):
        m = chan == c
        ma, mr = m & has, m & real
        pure = (owner[ia[ma]] == it[ma]) & real[ma]
        comp = has[mr] & (label[it[mr]] == ia[mr])
        out[str(c)] = {
            "purity": float(pure.mean()) if pure.size else float("nan"),
            "completeness": float(comp.mean()) if comp.size else float("nan"),
            "associated": int(ma.sum()),
            "real": int(mr.sum()),
            "clutter": int((m & ~real).sum()),
        }
    return out


def collapse_codes(recording, truth_labels, pool: int, rng: np.random.Generator):
    """Every aircraft's Mode 3/A code (and each code it changes to) mapped onto one of ``pool`` codes, the
    same in every table (an aircraft squawks one code to all sensors)."""
    codes = np.array([f"{c:04o}" for c in rng.choice(np.arange(0o1000, 0o7000), pool, replace=False)])
    keyed = {}
    for t in ("radar", "wam"):
        tbl = getattr(recording, t)
        if tbl is not None:
            keyed[t] = np.char.add(np.char.add(np.asarray(truth_labels[t]).astype(str), "|"), tbl.mode3a.astype(str))
    if not keyed:
        return recording
    u, inv = np.unique(np.concatenate(list(keyed.values())), return_inverse=True)
    mapped = codes[rng.integers(0, pool, u.size)][inv]
    out, pos = {}, 0
    for t, k in keyed.items():
        tbl = getattr(recording, t)
        m = mapped[pos : pos + k.size]
        pos += k.size
        out[t] = tbl.replace(mode3a=np.where(tbl.mode3a != "", m, "").astype("<U4"))
    from estimator.types import Recording

    return Recording(
        setup=recording.setup,
        radar=out.get("radar", recording.radar),
        adsb=recording.adsb,
        wam=out.get("wam", recording.wam),
    )


def bias_errors(report, truth) -> dict[str, list[float]]:
    from estimator.types import RADAR_TERMS

    out: dict[str, list[float]] = {k: [] for k in RADAR_TERMS}
    for ct in truth.sensors:
        c = report.channel(ct.sensor, ct.channel)
        for k in RADAR_TERMS:
            out[k].append(c.terms[k].estimate - getattr(ct, k))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="association purity/completeness against simulator truth")
    ap.add_argument("--preset", default="full")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--clutter", type=float, default=None, help="false plots per PSR scan (default: preset's)")
    ap.add_argument("--code-pool", type=int, default=0, help="collapse Mode 3/A codes onto this many (0: off)")
    ap.add_argument("--estimate-seeds", type=int, default=3)
    args = ap.parse_args(argv)

    import estimator
    import simulator
    from estimator.association import associate

    per: dict[str, list[dict]] = {}
    totals = {"secondary": [], "primary": []}
    t_assoc = []
    for seed in range(1, args.seeds + 1):
        sim = simulator.simulate(args.preset, seed, labels=False, clutter=args.clutter)
        rec = sim.recording
        if args.code_pool:
            rec = collapse_codes(rec, sim.truth_labels, args.code_pool, np.random.default_rng(seed))
        t0 = time.perf_counter()
        res = associate(rec)
        t_assoc.append(time.perf_counter() - t0)
        sc = channel_scores(res.recording, sim.truth_labels)
        for c, v in sc.items():
            per.setdefault(c, []).append(v)
        for kind in totals:
            sel = [v for c, v in sc.items() if c.endswith("/psr") == (kind == "primary")]
            a = sum(v["associated"] for v in sel)
            r = sum(v["real"] for v in sel)
            totals[kind].append(
                (
                    sum(v["purity"] * v["associated"] for v in sel) / max(a, 1),
                    sum(v["completeness"] * v["real"] for v in sel) / max(r, 1),
                )
            )
        print(
            f"seed {seed:2d}: {sum(rec.table_counts().values()):,} rows, {res.report.aircraft} aircraft "
            f"(truth {len(sim.truth.targets)}), {t_assoc[-1]:.2f} s",
            flush=True,
        )

    print(
        f"\npreset {args.preset!r}, seeds 1..{args.seeds}"
        + (f", clutter {args.clutter:g}/scan" if args.clutter is not None else "")
        + (f", codes collapsed onto {args.code_pool}" if args.code_pool else "")
    )
    print(
        f"{'channel':12} {'purity mean':>12} {'min':>8} {'complete mean':>14} {'min':>8} {'rows/seed':>10} "
        f"{'clutter/seed':>12}"
    )
    ok = True
    for c in sorted(per):
        v = per[c]
        p = np.array([x["purity"] for x in v])
        q = np.array([x["completeness"] for x in v])
        need = 0.97 if c.endswith("/psr") else 0.99
        ok &= bool(p.min() >= need and q.min() >= need)
        print(
            f"{c:12} {100 * p.mean():11.3f}% {100 * p.min():7.3f}% {100 * q.mean():13.3f}% {100 * q.min():7.3f}% "
            f"{np.mean([x['real'] for x in v]):10.0f} {np.mean([x['clutter'] for x in v]):12.0f}"
        )
    for kind, v in totals.items():
        if v:
            a = np.array(v)
            print(
                f"{kind:12} {100 * a[:, 0].mean():11.3f}% {100 * a[:, 0].min():7.3f}% {100 * a[:, 1].mean():13.3f}% "
                f"{100 * a[:, 1].min():7.3f}%"
            )
    print(
        f"targets (>= 99% secondary, >= 97% primary, every seed and channel): {'met' if ok else 'NOT met'}; "
        f"association {np.mean(t_assoc):.2f} s per seed"
    )

    if args.estimate_seeds > 0:
        print(f"\nbias estimates, labelled vs associated ({args.estimate_seeds} seeds of {args.preset!r}):")
        err_l: dict[str, list[float]] = {}
        err_a: dict[str, list[float]] = {}
        for seed in range(1, args.estimate_seeds + 1):
            lab = simulator.simulate(args.preset, seed, labels=True, clutter=args.clutter)
            unl = simulator.simulate(args.preset, seed, labels=False, clutter=args.clutter)
            rec = unl.recording
            if args.code_pool:
                rec = collapse_codes(rec, unl.truth_labels, args.code_pool, np.random.default_rng(seed))
            rep_l = estimator.estimate(lab.recording)
            rep_a = estimator.estimate(associate(rec).recording)
            for k, v in bias_errors(rep_l, lab.truth).items():
                err_l.setdefault(k, []).extend(v)
            for k, v in bias_errors(rep_a, unl.truth).items():
                err_a.setdefault(k, []).extend(v)
        print(f"{'term':22} {'RMS labelled':>14} {'RMS associated':>15} {'ratio':>7}")
        worst = 0.0
        for k in err_l:
            rl = float(np.sqrt(np.mean(np.square(err_l[k]))))
            ra = float(np.sqrt(np.mean(np.square(err_a[k]))))
            worst = max(worst, ra / rl if rl > 0 else np.inf)
            print(f"{k:22} {rl:14.5g} {ra:15.5g} {ra / rl:7.3f}")
        print(f"worst ratio {worst:.3f} (target <= 1.2): {'met' if worst <= 1.2 else 'NOT met'}")
        ok &= worst <= 1.2
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
