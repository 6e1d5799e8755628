"""Regression check: measured figures against a stored reference.

Quality: a drop in SR or SCR fails only when it is statistically significant at the suite's
sample size: isolated SR is paired trial by trial (same seeds) with a one-sided mid-p McNemar
test; clutter SR and SCR are paired scene by scene (same seeds) with the one paired per-scene
test used everywhere (``sbgrasp compare``, the results tables): the scene-swap permutation test
of the pooled ratio (:func:`sbgrasp.trials.stats.paired_permutation_test`), here one-sided
(attempts of one scene are not independent, so pooled tests such as Fisher's overstate the
evidence); AP, AP_S, AP_M and AP_L are paired pile by pile (the mean over a test pile's views:
views of one pile are not independent) with the same permutation test, one-sided. The
suite's p-values are adjusted together with Holm's method, so the chance that an unchanged
detector fails any test of the suite stays below ``alpha`` (the ``ci`` suite runs about 30).
Speed: each probe's time is divided by the reference workload timed in the same run; it fails
when that ratio exceeds the reference ratio x (1 + speed_tolerance).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from sbgrasp.trials.stats import (
    cluster_means,
    holm_adjust,
    mcnemar_midp_one_sided,
    paired_permutation_test,
    two_proportion_test,
)


def _one_sided_drop(num_r, den_r, num_n, den_n) -> float:
    """One-sided p of "the new run's pooled ratio is lower" (paired units, permutation test)."""
    return paired_permutation_test(num_r, den_r, num_n, den_n, alternative="less", interval=False).p


@dataclass
class Verdict:
    figure: str
    reference: float | None
    measured: float | None
    difference: float | None
    p_value: float | None
    verdict: str          # pass | FAIL | new | missing
    note: str = ""


def _paired_isolated(ref: dict, new: dict):
    r = {t["seed"]: t for t in ref.get("per_trial", [])}
    n = {t["seed"]: t for t in new.get("per_trial", [])}
    common = sorted(set(r) & set(n))
    if not common or len(common) < max(len(r), len(n)) // 2:
        return None
    b = sum(1 for s in common if r[s]["successes"] > 0 and n[s]["successes"] == 0)
    c = sum(1 for s in common if r[s]["successes"] == 0 and n[s]["successes"] > 0)
    return b, c, len(common)


def _paired_scenes(ref: dict, new: dict):
    """The per-scene rows of both runs on the scenes (seeds) they share, in seed order, or None."""
    r = {t["seed"]: t for t in ref.get("per_trial", []) if "placed" in t}
    n = {t["seed"]: t for t in new.get("per_trial", []) if "placed" in t}
    common = sorted(set(r) & set(n))
    if not common or len(common) < max(len(r), len(n)) // 2:
        return None
    return [r[s] for s in common], [n[s] for s in common]


def check_quality(ref: dict, new: dict, alpha: float) -> list[Verdict]:
    out = []
    for fid, rq in ref.get("quality", {}).items():
        nq = new.get("quality", {}).get(fid)
        if nq is None:
            out.append(Verdict(f"{fid}.sr", rq.get("sr"), None, None, None, "missing", "not measured"))
            continue
        # success rate
        paired = _paired_isolated(rq, nq) if rq.get("kind") == "isolated" else None
        if paired is not None and all(t["attempts"] <= 1 for t in rq["per_trial"] + nq["per_trial"]):
            b, c, npairs = paired
            p = mcnemar_midp_one_sided(b, c)
            note = f"paired on {npairs} trials: {b} lost, {c} gained (mid-p McNemar, one-sided)"
        else:
            scenes = _paired_scenes(rq, nq)
            if scenes is not None:
                r, n = scenes
                p = _one_sided_drop([t["successes"] for t in r], [t["attempts"] for t in r],
                                    [t["successes"] for t in n], [t["attempts"] for t in n])
                note = (f"{nq['successes']}/{nq['attempts']} vs {rq['successes']}/{rq['attempts']}, paired on "
                        f"{len(r)} scenes (scene-swap permutation, one-sided)")
            else:  # no common scenes (a reference from another protocol): unpaired, pooled
                p = two_proportion_test(rq["successes"], rq["attempts"], nq["successes"], nq["attempts"], "less")
                note = f"{nq['successes']}/{nq['attempts']} vs {rq['successes']}/{rq['attempts']} (unpaired Fisher, one-sided)"
        out.append(_verdict(f"{fid}.sr", rq.get("sr"), nq.get("sr"), p, alpha, note))
        if rq.get("kind") == "clutter" and rq.get("objects_placed"):
            scenes = _paired_scenes(rq, nq)
            if scenes is not None:
                r, n = scenes
                p = _one_sided_drop([t["removed"] for t in r], [t["placed"] for t in r],
                                    [t["removed"] for t in n], [t["placed"] for t in n])
                how = f"paired on {len(r)} scenes (scene-swap permutation, one-sided)"
            else:
                p = two_proportion_test(rq["objects_removed"], rq["objects_placed"], nq.get("objects_removed", 0),
                                        nq.get("objects_placed", 0), "less")
                how = "unpaired Fisher, one-sided"
            note = (f"{nq.get('objects_removed')}/{nq.get('objects_placed')} vs {rq['objects_removed']}/"
                    f"{rq['objects_placed']} objects, {how}")
            out.append(_verdict(f"{fid}.scr", rq.get("scr"), nq.get("scr"), p, alpha, note))
        if nq.get("trials_errored"):
            out.append(Verdict(f"{fid}.errors", 0, nq["trials_errored"], None, None, "FAIL",
                               "trials errored (crash or exception)"))
    for fid in sorted(set(new.get("quality", {})) - set(ref.get("quality", {}))):
        out.append(Verdict(f"{fid}.sr", None, new["quality"][fid].get("sr"), None, None, "new", "no reference yet"))
    return out


AP_FIGURES = ("AP", "AP_S", "AP_M", "AP_L")


def check_ap(ref: dict, new: dict, alpha: float) -> list[Verdict]:
    out = []
    for aid, ra in ref.get("ap", {}).items():
        na = new.get("ap", {}).get(aid)
        if na is None:
            out.append(Verdict(f"{aid}.AP", ra.get("AP"), None, None, None, "missing", "not measured"))
            continue
        rf = {(f["scene_id"], f["frame"]): f for f in ra.get("per_frame", [])}
        nf = {(f["scene_id"], f["frame"]): f for f in na.get("per_frame", [])}
        if ra.get("dataset_hash") != na.get("dataset_hash") or set(rf) != set(nf):
            out.append(Verdict(f"{aid}.AP", ra.get("AP"), na.get("AP"), None, None, "FAIL",
                               f"test frames differ from the reference (dataset {na.get('dataset_hash')} vs "
                               f"{ra.get('dataset_hash')}): not comparable; update the reference"))
            continue
        keys = sorted(rf)
        piles = [k[0] for k in keys]
        for fig in AP_FIGURES:
            if ra.get(fig) is None:
                continue
            ids, ref_piles = cluster_means([rf[k].get(fig, 0.0) for k in keys], piles)
            _, new_piles = cluster_means([nf[k].get(fig, 0.0) for k in keys], piles)
            ones = [1.0] * len(ids)
            p = paired_permutation_test(ref_piles, ones, new_piles, ones, alternative="less", interval=False).p
            worse = int(sum(new_piles < ref_piles))
            better = int(sum(new_piles > ref_piles))
            note = (f"paired on {len(ids)} piles ({len(keys)} frames): {worse} worse, {better} better "
                    "(pile-swap permutation, one-sided)")
            out.append(_verdict(f"{aid}.{fig}", ra[fig], na.get(fig), p, alpha, note))
    for aid in sorted(set(new.get("ap", {})) - set(ref.get("ap", {}))):
        out.append(Verdict(f"{aid}.AP", None, new["ap"][aid].get("AP"), None, None, "new", "no reference yet"))
    return out


def _verdict(name, ref_v, new_v, p, alpha, note) -> Verdict:
    if new_v is None or ref_v is None:
        return Verdict(name, ref_v, new_v, None, None, "FAIL" if new_v is None else "new", note)
    diff = new_v - ref_v
    bad = diff < 0 and p < alpha
    return Verdict(name, ref_v, new_v, diff, p, "FAIL" if bad else "pass", note)


def check_speed(ref: dict, new: dict, tolerance: float) -> list[Verdict]:
    out = []
    rs, ns = ref.get("speed", {}).get("probes", {}), new.get("speed", {}).get("probes", {})
    for pid, rp in rs.items():
        np_ = ns.get(pid)
        if np_ is None:
            out.append(Verdict(f"speed.{pid}", rp["ratio"], None, None, None, "missing", "not measured"))
            continue
        bound = rp["ratio"] * (1.0 + tolerance)
        ok = np_["ratio"] <= bound
        out.append(Verdict(f"speed.{pid}", rp["ratio"], np_["ratio"], np_["ratio"] - rp["ratio"], None,
                           "pass" if ok else "FAIL",
                           f"{np_['seconds']:.3f} s; ratio to the reference workload, bound {bound:.3g}"))
    for pid in sorted(set(ns) - set(rs)):
        out.append(Verdict(f"speed.{pid}", None, ns[pid]["ratio"], None, None, "new", "no reference yet"))
    return out


def holm_verdicts(verdicts: list[Verdict], alpha: float) -> list[Verdict]:
    """Replace each tested verdict's p by its Holm-adjusted p over the whole list and re-judge it."""
    adjusted = holm_adjust([v.p_value for v in verdicts])
    m = sum(p is not None for p in adjusted)
    out = []
    for v, p_adj in zip(verdicts, adjusted):
        if p_adj is None or v.difference is None:
            out.append(v)
            continue
        bad = v.difference < 0 and p_adj < alpha
        out.append(Verdict(v.figure, v.reference, v.measured, v.difference, p_adj, "FAIL" if bad else "pass",
                           f"{v.note}; Holm-adjusted over {m} tests (raw p {v.p_value:.3g})"))
    return out


def check(figures: dict, reference: dict, alpha: float = 0.05, speed_tolerance: float = 0.5) -> list[Verdict]:
    tested = holm_verdicts(check_quality(reference, figures, alpha) + check_ap(reference, figures, alpha), alpha)
    return tested + check_speed(reference, figures, speed_tolerance)


def format_table(verdicts: list[Verdict]) -> str:
    def f(x, pct=False):
        if x is None:
            return "-"
        return f"{x:.1%}" if pct else f"{x:.3g}"

    rows = [("figure", "reference", "measured", "difference", "p", "verdict", "note")]
    for v in verdicts:
        pct = v.figure.endswith((".sr", ".scr"))
        rows.append((v.figure, f(v.reference, pct), f(v.measured, pct), f(v.difference, pct),
                     "-" if v.p_value is None else f"{v.p_value:.3f}", v.verdict, v.note))
    widths = [max(len(r[i]) for r in rows) for i in range(6)]
    lines = []
    for k, r in enumerate(rows):
        lines.append("  ".join(c.ljust(w) for c, w in zip(r[:6], widths)) + "  " + r[6])
        if k == 0:
            lines.append("  ".join("-" * w for w in widths) + "  " + "-" * 4)
    return "\n".join(lines)


def write_check_report(verdicts: list[Verdict], figures: dict, reference: dict, out_dir: Path) -> Path:
    """Markdown report with the verdict table and a plot of quality and speed against the reference."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    both = [v for v in verdicts if v.reference is not None and v.measured is not None]
    q = [v for v in both if v.figure.endswith((".sr", ".scr"))]
    a = [v for v in both if v.figure.rsplit(".", 1)[-1] in AP_FIGURES]
    s = [v for v in both if v.figure.startswith("speed.")]
    panels = [(q, "quality (rate)"), (a, "AP (%)"), (s, "speed (ratio to reference workload)")]
    fig = Figure(figsize=(15, 4))
    FigureCanvasAgg(fig)
    for ax_i, (items, title) in enumerate(panels):
        ax = fig.add_subplot(1, 3, ax_i + 1)
        if items:
            xs = range(len(items))
            ax.bar([x - 0.2 for x in xs], [v.reference for v in items], 0.4, label="reference", color="#9aa5b1")
            ax.bar([x + 0.2 for x in xs], [v.measured for v in items], 0.4, label="measured",
                   color=["#c0392b" if v.verdict == "FAIL" else "#2e7d32" for v in items])
            ax.set_xticks(list(xs))
            ax.set_xticklabels([v.figure for v in items], rotation=30, ha="right", fontsize=7)
            ax.legend(fontsize=7)
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    png = out_dir / "check.png"
    fig.savefig(png, dpi=110)
    md = out_dir / "check.md"
    fails = sum(v.verdict == "FAIL" for v in verdicts)
    md.write_text(
        f"# Benchmark check: suite {figures.get('suite')}\n\n"
        f"Measured at commit {figures.get('commit')} ({figures.get('created')}); reference from commit "
        f"{reference.get('commit')} ({reference.get('created')}), recorded because: {reference.get('why', '-')}.\n\n"
        f"**{'FAILED' if fails else 'passed'}**: {fails} regression(s).\n\n```\n{format_table(verdicts)}\n```\n\n"
        f"![check](check.png)\n")
    return md


def load_json(path: str | Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"not found: {p}")
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p} is not valid JSON: {exc}") from exc
