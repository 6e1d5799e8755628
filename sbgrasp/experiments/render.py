"""Render an experiment's table from its runs: ``table.md``, ``table.json`` and plots, nothing typed.

Every figure comes from the runs' ``trials.jsonl`` / ``attempts.jsonl`` (through
:func:`sbgrasp.trials.summary.summarize` and :func:`sbgrasp.trials.compare.compare_loaded`) and
from the AP reports' per-frame rows. Each planned comparison is tested as ``sbgrasp compare``
tests it (isolated: mid-p McNemar on the first attempt; clutter: the scene-swap permutation test
of pooled SR and SCR); AP pairs by the pile-swap permutation test over the mean of each pile's
views; every p-value of a table is Holm-adjusted with the others of that table. A run that is
missing, unfinished, or does not match its spec (protocol, detector, weights) is listed as a
problem and its cells say so: :func:`render` never guesses.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sbgrasp.experiments.spec import ExperimentSpec, RunSpec
from sbgrasp.trials.formatting import diff_ci, p_value, pct

AP_FIGURES = ("AP", "AP_S", "AP_M", "AP_L")
HEADLINE_BEGIN = "<!-- results:{name} (rendered by `sbgrasp experiments render`; do not edit) -->"
HEADLINE_END = "<!-- /results:{name} -->"


@dataclass
class Rendered:
    """What :func:`render` produced: file name -> text (``table.md``, ``table.json``), the
    headline Markdown for the README, the problems found, and the plot data."""

    files: dict = field(default_factory=dict)
    headline: str = ""
    problems: list = field(default_factory=list)
    plots: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- checks


def _detector_setting_problems(run: RunSpec, det: dict, rel: str) -> list[str]:
    """What in the run's recorded detector differs from the spec's
    (:func:`sbgrasp.trials.compare.recorded_detector_differences`), each prefixed with the run."""
    from sbgrasp.trials.compare import recorded_detector_differences

    return [f"{run.id}: {rel} {d}" for d in recorded_detector_differences(run.detector, run.detector_kwargs, det)]


def check_run(spec: ExperimentSpec, run: RunSpec, catalogue=None) -> tuple[object | None, list[str]]:
    """``(RunData or None, problems)``: the run loaded, and what keeps it from standing behind the
    table (missing, unfinished, errored trials, another protocol / detector / weights)."""
    from sbgrasp.trials.protocol import trial_list
    from sbgrasp.trials.results import RunFormatError, load_run

    d = spec.run_dir(run)
    rel = _rel(d, spec)
    if not (d / "config.json").is_file():
        return None, [f"{run.id}: no run in {rel} (`sbgrasp experiments run {_rel(spec.path, spec)}`)"]
    try:
        data = load_run(d, warn=False)
    except RunFormatError as exc:
        return None, [f"{run.id}: {exc}"]
    problems = []
    want = run.protocol_object()
    from sbgrasp.trials.compare import protocol_for_pairing

    if protocol_for_pairing(data.protocol) != protocol_for_pairing(want.to_dict()):
        problems.append(f"{run.id}: {rel} ran another protocol than the spec's {run.protocol!r} "
                        f"{('(' + run.variant + ')') if run.variant else ''}")
    det = data.config.get("detector") or {}
    if det.get("name") != run.detector:
        problems.append(f"{run.id}: {rel} ran detector {det.get('name')!r}, the spec says {run.detector!r}")
    sha = spec.weights.get(run.detector)
    got = ((det.get("settings") or {}).get("weights") or {}).get("sha256")
    if sha and got != sha:
        problems.append(f"{run.id}: weights {got} in {rel}, the spec names {sha}")
    problems += _detector_setting_problems(run, det, rel)
    if catalogue is None:
        from sbgrasp.catalogue import load_catalogue

        catalogue = load_catalogue()
    total = len(trial_list(want, catalogue))
    done = [t for t in data.trials if t.get("status") == "done"]
    if len(done) < total:
        problems.append(f"{run.id}: {len(done)} of {total} trials done in {rel} (resume it)")
    return data, problems


def _rel(path: Path, spec: ExperimentSpec) -> str:
    try:
        return str(Path(path).resolve().relative_to(spec.root))
    except ValueError:
        return str(path)


# --------------------------------------------------------------------------- figures


def _ap_sources(spec: ExperimentSpec) -> list[tuple[str, str, bool]]:
    """(commit, start date, dirty) of each AP report of the spec (its ``source``)."""
    out = []
    for label in (spec.ap.models if spec.ap else {}):
        path = spec.ap_report(label)
        if path.is_file():
            src = json.loads(path.read_text()).get("source") or {}
            out.append((str(src.get("commit") or "unknown"), str(src.get("started", ""))[:10], bool(src.get("dirty"))))
    return out


def _test_log(spec: ExperimentSpec, loaded: dict) -> tuple[list, list]:
    """(lines, problems): every run of a test protocol by the commit it ran from (``config.json``
    ``source``), its dates, and what the spec's ``test_runs`` says changed since the last."""
    from sbgrasp.trials.protocol import builtin_protocol

    seen: dict = {}
    problems = []
    for run in spec.runs:
        data = loaded.get(run.id)
        if data is None or builtin_protocol(run.protocol).split != "test":
            continue
        src = data.config.get("source") or {}
        commit = str(src.get("commit") or "unknown")
        if src.get("dirty"):
            problems.append(f"{run.id}: ran from a checkout with uncommitted changes (not a frozen commit)")
        day = str(data.config.get("started", ""))[:10]
        seen.setdefault(commit, {"runs": 0, "days": set(), "protocols": set()})
        seen[commit]["runs"] += 1
        seen[commit]["days"].add(day)
        seen[commit]["protocols"].add(run.protocol)
    for commit, day, dirty in _ap_sources(spec):
        if dirty:
            problems.append(f"AP on {spec.ap.dataset}: scored from a checkout with uncommitted changes")
        seen.setdefault(commit, {"runs": 0, "days": set(), "protocols": set()})
        seen[commit]["runs"] += 1
        seen[commit]["days"].add(day)
        seen[commit]["protocols"].add(spec.ap.dataset)
    if not seen:
        return [], problems
    notes = {t["commit"]: t["changed"] for t in spec.test_runs}
    lines = ["## Test runs", "", "Every run of a test protocol behind this table, by the commit it ran from "
             "(a test protocol is run on a frozen commit, once per shipped change of the cell, detector settings "
             "or weights; nothing seen on it is the reason for a change).", "",
             "| commit | dates | protocols | runs | changed since the last test run |", "|---|---|---|---|---|"]
    for commit, info in seen.items():
        note = next((v for k, v in notes.items() if commit.startswith(k)), None)
        if note is None:
            problems.append(f"test runs from commit {commit[:12]} are not listed in the spec's test_runs")
        lines.append(f"| {commit[:12]} | {', '.join(sorted(info['days']))} | {', '.join(sorted(info['protocols']))} "
                     f"| {info['runs']} | {note or '-'} |")
    return lines + [""], problems


def _run_row(run: RunSpec, data) -> dict:
    from sbgrasp.trials.summary import summarize

    s = summarize(data)
    row = {"id": run.id, "label": run.label, "detector": run.detector, "protocol": run.protocol,
           "variant": run.variant, "kind": s.get("kind"), "trials": s.get("trials"),
           "attempts": s.get("attempts"), "successes": s.get("successes"), "sr": s.get("sr"),
           "sr_ci95": s.get("sr_ci95")}
    if s.get("kind") == "clutter":
        row.update(objects_placed=s.get("objects_placed"), objects_removed=s.get("objects_removed"),
                   scr=s.get("scr"), sr_ci95_scene=s.get("sr_ci95_scene_bootstrap"),
                   scr_ci95_scene=s.get("scr_ci95_scene_bootstrap"))
    return row


def _comparisons(spec: ExperimentSpec, loaded: dict) -> list[dict]:
    from sbgrasp.trials.compare import compare_loaded

    out = []
    for a_id, b_id in spec.planned:
        a, b = loaded.get(a_id), loaded.get(b_id)
        ra, rb = spec.run(a_id), spec.run(b_id)
        base = {"a": a_id, "b": b_id, "a_label": ra.label, "b_label": rb.label, "protocol": ra.protocol,
                "variant": ra.variant}
        if rb.protocol != ra.protocol:  # the same detector in two cells (e.g. ideal against realistic)
            base["b_protocol"] = rb.protocol
        if a is None or b is None:
            out.append({**base, "figure": "-", "missing": True})
            continue
        res = compare_loaded(a, b, quiet=True)
        keys = ("first_attempt_sr",) if res.get("kind") == "isolated" else ("sr", "scr")
        for key in keys:
            t = res["tests"].get(key)
            if not t:
                continue
            res80 = t.get("resolvable_80")
            if isinstance(res80, dict):
                res80 = res80.get("up") if t["diff"] >= 0 else res80.get("down")
            test = t["test"]
            if t.get("p_mc_se"):
                test += f", {t['n_patterns']:,} patterns, p +- {t['p_mc_se']:.4f}"
            out.append({**base, "figure": {"first_attempt_sr": "isolated SR", "sr": "clutter SR",
                                           "scr": "SCR"}[key],
                        "a_value": t["a"], "b_value": t["b"], "diff": t["diff"], "ci95": t["ci95"], "p": t["p"],
                        "test": test, "resolvable_80": res80, "n_units": t.get("n_units"),
                        "warnings": res.get("warnings", [])})
    return out


def ap_piles(report: dict) -> dict:
    """(split, scene_id) -> {figure: mean over the pile's views}."""
    rows: dict = {}
    for f in report.get("per_frame", []):
        rows.setdefault((f.get("split"), f["scene_id"]), []).append(f)
    return {k: {fig: float(np.mean([r.get(fig, 0.0) for r in v])) for fig in AP_FIGURES} for k, v in rows.items()}


def ratio_interval(a: np.ndarray, b: np.ndarray, confidence: float = 0.95) -> tuple[float, float]:
    """Interval of mean(b) / mean(a) by inverting the pile-swap test of ``b - r a`` (Fieller-like):
    the ratios r for which the mean of ``b - r a`` is not shown to differ from 0."""
    from sbgrasp.trials.stats import paired_permutation_test

    ones = np.ones_like(a)
    alpha = 1.0 - confidence

    def p(r: float) -> float:
        return paired_permutation_test(r * a, ones, b, ones, interval=False).p

    r0 = float(b.mean() / a.mean()) if a.mean() > 0 else float("nan")
    if not np.isfinite(r0):
        return (float("nan"), float("nan"))

    def edge(outside: float) -> float:
        inside = r0
        if p(outside) > alpha:
            return outside
        for _ in range(30):
            mid = 0.5 * (inside + outside)
            if p(mid) > alpha:
                inside = mid
            else:
                outside = mid
        return inside

    return (edge(0.0), edge(r0 * 20.0 + 10.0))


def _ap(spec: ExperimentSpec) -> tuple[list, list, list]:
    """(model rows, comparison rows, problems) of the spec's AP section."""
    from sbgrasp.trials.stats import paired_permutation_test

    if spec.ap is None:
        return [], [], []
    rows, problems, piles = [], [], {}
    for label, det in spec.ap.models.items():
        path = spec.ap_report(label)
        if not path.is_file():
            problems.append(f"AP {label}: no report {_rel(path, spec)} (`sbgrasp experiments run`)")
            continue
        rep = json.loads(path.read_text())
        if rep.get("detector") != det:
            problems.append(f"AP {label}: {_rel(path, spec)} holds {rep.get('detector')!r}, the spec says {det!r}")
        if rep.get("dataset") not in (None, spec.ap.dataset):
            problems.append(f"AP {label}: dataset {rep.get('dataset')!r}, the spec says {spec.ap.dataset!r}")
        piles[label] = ap_piles(rep)
        ov = rep.get("overall", {})
        row = {"label": label, "detector": det, "frames": len(rep.get("per_frame", [])), "piles": len(piles[label]),
               "AP": ov.get("standard", {}).get("AP"), **{k: ov.get("scale", {}).get(k) for k in AP_FIGURES[1:]}}
        vals = [row[k] for k in AP_FIGURES[1:] if row.get(k) is not None]
        row["mean_SML"] = float(np.mean(vals)) if len(vals) == 3 else None
        row["per_split"] = {sp: {"AP": e.get("standard", {}).get("AP"),
                                 **{k: e.get("scale", {}).get(k) for k in AP_FIGURES[1:]}}
                            for sp, e in rep.get("splits", {}).items()}
        rows.append(row)
    comps = []
    for a, b in spec.ap.planned:
        if a not in piles or b not in piles:
            comps.append({"a": a, "b": b, "a_label": a, "b_label": b, "protocol": spec.ap.dataset, "figure": "AP",
                          "missing": True})
            continue
        keys = sorted(set(piles[a]) & set(piles[b]))
        if set(piles[a]) != set(piles[b]):
            problems.append(f"AP {a} / {b}: the reports hold different test piles")
        for fig in ("AP", "AP_S"):
            va = np.array([piles[a][k][fig] for k in keys])
            vb = np.array([piles[b][k][fig] for k in keys])
            ones = np.ones_like(va)
            r = paired_permutation_test(va, ones, vb, ones)
            comp = {"a": a, "b": b, "a_label": a, "b_label": b, "figure": fig, "a_value": float(va.mean()),
                    "b_value": float(vb.mean()), "diff": r.diff, "ci95": list(r.ci), "p": r.p,
                    "test": f"pile-swap permutation over {len(keys)} piles ({r.method}"
                            + (f", p +- {r.p_mc_se:.4f})" if r.p_mc_se else ")"),
                    "resolvable_80": r.resolvable, "n_units": r.n_units, "unit": "AP points"}
            if fig == "AP_S":
                comp["ratio"] = float(vb.mean() / va.mean()) if va.mean() > 0 else None
                comp["ratio_ci95"] = list(ratio_interval(va, vb))
            comps.append(comp)
    return rows, comps, problems


# --------------------------------------------------------------------------- rendering


def _gaps(spec: ExperimentSpec, rows: list) -> list[dict]:
    """SR(A) - SR(B) of each ``gaps`` pair of isolated runs (independent trials: Newcombe's interval)."""
    from sbgrasp.trials.stats import newcombe_interval

    by_id = {r["id"]: r for r in rows}
    out = []
    for a_id, b_id in spec.gaps:
        a, b = by_id.get(a_id), by_id.get(b_id)
        ra, rb = spec.run(a_id), spec.run(b_id)
        item = {"a": a_id, "b": b_id, "label": ra.label, "a_protocol": ra.protocol, "b_protocol": rb.protocol}
        if a is None or b is None or a.get("kind") != "isolated" or b.get("kind") != "isolated":
            out.append({**item, "missing": True})
            continue
        ci = newcombe_interval(a["successes"], a["attempts"], b["successes"], b["attempts"])
        out.append({**item, "a_sr": a["sr"], "b_sr": b["sr"], "gap": a["sr"] - b["sr"], "ci95": list(ci),
                    "a_trials": a["attempts"], "b_trials": b["attempts"]})
    return out


def _fmt_ci(ci) -> str:
    return "" if not ci or ci[0] is None else f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def _num(x, digits: int = 1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _comparison_line(c: dict) -> str:
    if c.get("missing"):
        return f"| {c['b_label']} vs {c['a_label']} | {c.get('protocol', 'AP')} | - | missing run | | | | | | |"
    ap = c.get("unit") == "AP points"
    if ap:
        diff = f"{c['diff']:+.1f} [{c['ci95'][0]:+.1f}, {c['ci95'][1]:+.1f}]"
        a, b = _num(c["a_value"]), _num(c["b_value"])
        res = f"+-{c['resolvable_80']:.1f}"
        where = "ap_test"
    else:
        diff = diff_ci(c["diff"], c["ci95"]).replace(" pp", "")
        a, b = pct(c["a_value"], ""), pct(c["b_value"], "")
        r = c.get("resolvable_80")
        res = "-" if r is None else f"{100 * r:.1f}"
        where = c["protocol"] + (f" -> {c['b_protocol']}" if c.get("b_protocol") else "") + (
            f" ({c['variant']})" if c.get("variant") else "")
    extra = ""
    if c.get("ratio") is not None:
        lo, hi = c["ratio_ci95"]
        extra = f"; B / A {c['ratio']:.2f} [{lo:.2f}, {hi:.2f}]"
    return (f"| {c['b_label']} vs {c['a_label']} | {where} | {c['figure']} | {a} | {b} | {diff}{extra} | "
            f"{p_value(c['p'])} | {p_value(c.get('p_holm'))} | {res} | {c['test']} |")


def _markdown(spec: ExperimentSpec, runs: list, comps: list, ap_rows: list, problems: list,
              test_log: list = (), gaps: list = ()) -> str:
    lines = [f"# {spec.title}", "", "Rendered by `sbgrasp experiments render` from the runs named in "
             f"`{_rel(spec.path, spec)}`; no figure in this file is typed by hand.", ""]
    if spec.about:
        lines += [spec.about, ""]
    if problems:
        lines += ["**Incomplete:** " + "; ".join(problems), ""]
    iso = [r for r in runs if r.get("kind") == "isolated"]
    clu = [r for r in runs if r.get("kind") == "clutter"]
    if iso:
        lines += ["## Isolated trials", "",
                  "| detector | protocol | setting | trials | SR [95 % Wilson] |", "|---|---|---|---|---|"]
        for r in iso:
            lines.append(f"| {r['label']} | {r['protocol']} | {r['variant'] or 'shipped'} | {r['trials']} | "
                         f"{pct(r['sr'])}{_fmt_ci(r['sr_ci95'])} ({r['successes']}/{r['attempts']}) |")
        lines.append("")
    if clu:
        lines += ["## Cluttered scenes", "",
                  "| detector | protocol | setting | scenes | SR [95 % CI, scenes resampled] | SCR [95 % CI] |",
                  "|---|---|---|---|---|---|"]
        for r in clu:
            lines.append(f"| {r['label']} | {r['protocol']} | {r['variant'] or 'shipped'} | {r['trials']} | "
                         f"{pct(r['sr'])}{_fmt_ci(r.get('sr_ci95_scene'))} ({r['successes']}/{r['attempts']}) | "
                         f"{pct(r.get('scr'))}{_fmt_ci(r.get('scr_ci95_scene'))} "
                         f"({r.get('objects_removed')}/{r.get('objects_placed')}) |")
        lines.append("")
    if ap_rows:
        lines += [f"## AP on `{spec.ap.dataset}` (every test split)", "",
                  "| model | piles | frames | AP | AP_S | AP_M | AP_L | mean of S/M/L |", "|---|---|---|---|---|---|---|---|"]
        for r in ap_rows:
            lines.append(f"| {r['label']} | {r['piles']} | {r['frames']} | {_num(r['AP'])} | {_num(r['AP_S'])} | "
                         f"{_num(r['AP_M'])} | {_num(r['AP_L'])} | {_num(r['mean_SML'])} |")
        splits = sorted({sp for r in ap_rows for sp in r["per_split"]})
        if splits:
            lines += ["", "Per split, AP / AP_S:", "", "| model | " + " | ".join(splits) + " |",
                      "|---|" + "---|" * len(splits)]
            for r in ap_rows:
                lines.append(f"| {r['label']} | " + " | ".join(
                    f"{_num(r['per_split'].get(sp, {}).get('AP'))} / {_num(r['per_split'].get(sp, {}).get('AP_S'))}"
                    for sp in splits) + " |")
        lines.append("")
    if comps:
        when = ("Planned before the runs (the spec's `planned` pairs)." if spec.planned_before_runs else
                "Picked after the runs (the spec's `planned` pairs): descriptive, not a test of a plan.")
        lines += ["## Comparisons" if not spec.planned_before_runs else "## Planned comparisons", "",
                  when + " B - A in points (rates: percentage "
                  "points) with the 95 % interval that goes with the test; p two-sided, and Holm-adjusted over "
                  "every comparison of this table; resolvable: the smallest difference these pairs find "
                  "with 80 % power at p < 0.05 (isolated: exact power of the mid-p McNemar test from A's rate, "
                  "in the direction observed; clutter and AP: normal approximation to the swap distribution).",
                  "", "| B vs A | protocol | figure | A | B | B - A [95 % CI] | p | p (Holm) | resolvable | test |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        lines += [_comparison_line(c) for c in comps]
        warned = sorted({w for c in comps for w in c.get("warnings", [])})
        if warned:
            lines += ["", "Warnings from the pairing: " + "; ".join(warned)]
        lines.append("")
    if gaps:
        lines += ["## Generalization gap", "",
                  "SR on A's objects minus SR on B's objects, the same detector; different trials, so the "
                  "interval is Newcombe's for two independent rates (95 %).", "",
                  "| detector | A | SR A | B | SR B | A - B [95 % CI] |", "|---|---|---|---|---|---|"]
        for g in gaps:
            if g.get("missing"):
                lines.append(f"| {g['label']} | {g['a_protocol']} | - | {g['b_protocol']} | - | missing run |")
                continue
            lines.append(f"| {g['label']} | {g['a_protocol']} | {pct(g['a_sr'])} | {g['b_protocol']} | "
                         f"{pct(g['b_sr'])} | {diff_ci(g['gap'], g['ci95']).replace(' pp', '')} |")
        lines.append("")
    lines += list(test_log)
    lines += ["Plots: `plots/sr.png` (SR with 95 % intervals, per protocol and detector)." if runs else ""]
    return "\n".join(lines).rstrip() + "\n"


def _headline(spec: ExperimentSpec, runs: list, comps: list, ap_rows: list) -> str:
    """A compact table for the README: one row per detector, the shipped setting of each protocol."""
    h = spec.headline
    dets = h.get("detectors") or list(dict.fromkeys(r["label"] for r in runs))
    shipped = [r for r in runs if not r["variant"]]
    cols = []
    for r in shipped:
        key = (r["protocol"], r["kind"])
        if key not in cols:
            cols.append(key)
    head = ["detector"]
    for proto, kind in cols:
        head += [f"{proto} SR"] + ([f"{proto} SCR"] if kind == "clutter" else [])
    if ap_rows:
        head += ["AP", "AP_S"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for d in dets:
        cells = [d]
        for proto, kind in cols:
            r = next((x for x in shipped if x["label"] == d and x["protocol"] == proto), None)
            cells.append("-" if r is None else f"{pct(r['sr'])}{_fmt_ci(r.get('sr_ci95_scene') or r['sr_ci95'])}")
            if kind == "clutter":
                cells.append("-" if r is None else f"{pct(r.get('scr'))}{_fmt_ci(r.get('scr_ci95_scene'))}")
        if ap_rows:
            a = next((x for x in ap_rows if x["label"] == d), None)
            cells += ["-", "-"] if a is None else [_num(a["AP"]), _num(a["AP_S"])]
        lines.append("| " + " | ".join(cells) + " |")
    vs = [c for c in comps if not c.get("missing") and c["a_label"] == h.get("against", "baseline")
          and "b_protocol" not in c]
    # name the protocol where the comparisons span more than one protocol of a kind
    named = len({c.get("protocol") for c in vs if c.get("unit") != "AP points"}) > len(
        {c["figure"] == "isolated SR" for c in vs if c.get("unit") != "AP points"})
    if vs:
        parts = []
        for c in vs:
            if c.get("unit") == "AP points":
                d = f"{c['diff']:+.1f}"
            else:
                d = f"{100 * c['diff']:+.1f} pp"
            where = f" on {c['protocol']}" if named and c.get("unit") != "AP points" else ""
            parts.append(f"{c['b_label']} {c['figure']}{where} {d} (Holm p {p_value(c['p_holm'])})")
        lines += ["", f"Against the {h.get('against', 'baseline')}, B - A with the Holm-adjusted p of its planned "
                  "test: " + "; ".join(parts) + "."]
    lines += ["", "Rates with 95 % intervals (isolated: Wilson; clutter: scenes resampled); AP in points."]
    return "\n".join(lines) + "\n"


def _plot(runs: list, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = list(dict.fromkeys((r["protocol"], r["variant"]) for r in runs))
    fig, axes = plt.subplots(1, len(groups), figsize=(3.2 * len(groups) + 1, 3.4), squeeze=False)
    for ax, (proto, variant) in zip(axes[0], groups):
        rows = [r for r in runs if (r["protocol"], r["variant"]) == (proto, variant)]
        x = np.arange(len(rows))
        sr = np.array([100 * (r["sr"] or 0) for r in rows])
        ci = [r.get("sr_ci95_scene") or r["sr_ci95"] for r in rows]
        lo = np.array([100 * c[0] if c else s for c, s in zip(ci, sr)])
        hi = np.array([100 * c[1] if c else s for c, s in zip(ci, sr)])
        ax.bar(x, sr, color="#4c72b0")
        ax.errorbar(x, sr, yerr=[sr - lo, hi - sr], fmt="none", ecolor="k", capsize=3)
        ax.set_xticks(x, [r["label"] for r in rows], rotation=30, ha="right", fontsize=8)
        ax.set_ylim(0, 100)
        ax.set_title(proto + (f"\n{variant}" if variant else ""), fontsize=8)
        ax.set_ylabel("SR (%)")
    fig.tight_layout()
    from sbgrasp.trials.figures import save_figure_png

    save_figure_png(fig, out, dpi=110)
    plt.close(fig)


def _rounded(x, digits: int = 6):
    """Floats rounded to ``digits`` decimals, recursively: the rendered numbers do not depend on the
    last bits a CPU's summation order leaves (the CI machine re-renders and compares)."""
    if isinstance(x, float):
        return round(x, digits)
    if isinstance(x, (np.floating,)):
        return round(float(x), digits)
    if isinstance(x, dict):
        return {k: _rounded(v, digits) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_rounded(v, digits) for v in x]
    return x


def render(spec: ExperimentSpec, plots: bool = True) -> Rendered:
    """Everything rendered from the spec's runs (writes nothing but the plots; see :func:`write`)."""
    from sbgrasp.trials.stats import holm_adjust

    from sbgrasp.catalogue import load_catalogue

    out = Rendered()
    loaded, rows = {}, []
    catalogue = load_catalogue()
    for run in spec.runs:
        data, problems = check_run(spec, run, catalogue)
        out.problems += problems
        if data is not None and not problems:
            loaded[run.id] = data
            rows.append(_run_row(run, data))
    comps = _comparisons(spec, loaded)
    ap_rows, ap_comps, ap_problems = _ap(spec)
    out.problems += ap_problems
    comps += ap_comps
    adjusted = holm_adjust([c.get("p") for c in comps])
    for c, p in zip(comps, adjusted):
        c["p_holm"] = p
    test_log, log_problems = _test_log(spec, loaded)
    out.problems += log_problems
    gaps = _gaps(spec, rows)
    out.files["table.md"] = _markdown(spec, rows, comps, ap_rows, out.problems, test_log, gaps)
    body = {"name": spec.name, "runs": rows, "comparisons": comps, "ap": ap_rows, "problems": out.problems}
    if gaps:
        body["gaps"] = gaps
    out.files["table.json"] = json.dumps(_rounded(body),
                                         indent=1, sort_keys=True, default=float) + "\n"
    out.headline = _headline(spec, rows, comps, ap_rows) if rows or ap_rows else ""
    if plots and rows:
        _plot(rows, spec.results_dir / "plots" / "sr.png")
    return out


def write(spec: ExperimentSpec, rendered: Rendered) -> list[Path]:
    """Write the rendered files into the spec's results folder; returns their paths."""
    from sbgrasp.trials.results import atomic_write_text

    spec.results_dir.mkdir(parents=True, exist_ok=True)
    return [atomic_write_text(spec.results_dir / name, text) for name, text in rendered.files.items()]


def stale_files(spec: ExperimentSpec, rendered: Rendered) -> list[str]:
    """The rendered files whose committed copy differs from what the runs give (or is missing)."""
    out = []
    for name, text in rendered.files.items():
        path = spec.results_dir / name
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            out.append(_rel(path, spec))
    return out


def splice_headline(text: str, name: str, headline: str) -> str:
    """``text`` (the README) with the block between the spec's headline markers replaced by
    ``headline``; unchanged when the markers are absent."""
    begin, end = HEADLINE_BEGIN.format(name=name), HEADLINE_END.format(name=name)
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        return text
    return text[: i + len(begin)] + "\n" + headline + text[j:]


# --------------------------------------------------------------------------- calibration

CALIBRATION = Path("docs") / "results" / "calibration" / "calibration.json"


def render_calibration(path: Path) -> str:
    """The calibration benchmark's JSON (``benchmarks/bench_calibration.py --json``) as Markdown:
    each test's rejection rate under the null at alpha 0.05 and its power at the tabled effects."""
    d = json.loads(Path(path).read_text())
    lo, hi = d["goal"]
    lines = [f"Null rejection rate at alpha {d['alpha']} over {d['sims']:,} simulated comparisons of two runs of "
             f"one detector per test (goal {100 * lo:.0f}-{100 * hi:.0f} %), and power over {d['power_sims']:,} "
             f"comparisons at the effects shown (`{d['command']}`):", "",
             "| test | null rejection [+- MC s.e.] | within goal | power |", "|---|---|---|---|"]
    for t in d["tests"]:
        unit = "AP points" if "AP" in t["test"] else "points"
        power = ", ".join(f"{float(k) * (1 if unit == 'AP points' else 100):g} {unit}: {100 * v:.0f} %"
                          for k, v in t["power"].items())
        lines.append(f"| {t['test']} | {100 * t['null_rejection_rate']:.2f} % [+- {100 * t['rate_se']:.2f}] | "
                     f"{'yes' if t['within_goal'] else 'no'} | {power} |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- throughput

THROUGHPUT = Path("docs") / "results" / "throughput" / "throughput.json"


def render_throughput(path: Path) -> str:
    """The throughput benchmarks' JSON (``benchmarks/bench_throughput.py``) as Markdown: the speed
    figures against their goals (issue 32), with the machine and the commands that measured them."""
    d = json.loads(Path(path).read_text())
    m = d["machine"]
    t, f = d["trials"], d["floor"]
    lines = [f"Measured on {m['cores']} cores of an {m['cpu']} (Python {m['python']}), nothing else running, "
             f"detector `{f['isolated']['detector']}` (`python benchmarks/bench_throughput.py`: "
             + ", ".join(f"`{c}`" for c in d["commands"].values()) + "):", "",
             "| measure | measured | goal | what bounds it |", "|---|---|---|---|"]
    iso, iso_old = f["isolated"], f.get("isolated_legacy")
    lines.append(f"| isolated trial, detector excluded, one worker | {iso['harness_s_per_trial']:.3f} s"
                 + (f" (legacy timing {iso_old['harness_s_per_trial']:.3f} s)" if iso_old else "")
                 + f" | <= 0.35 s | physics and rendering alone: {iso['floor_s_per_trial']:.3f} s "
                 f"({iso['steps_per_trial']:.0f} steps of {1e3 * iso['one_step_s']:.2f} ms, "
                 f"{iso['frames_per_trial']:.1f} frames) |")
    clu, clu_old = f["clutter"], f.get("clutter_legacy")
    lines.append(f"| clutter scene of 8 attempts, detector excluded | {8 * clu['harness_s_per_attempt']:.1f} s"
                 + (f" (legacy timing {8 * clu_old['harness_s_per_attempt']:.1f} s)" if clu_old else "")
                 + f" | <= 6 s | physics: {clu['floor_s_per_trial'] / max(clu['harness_s_per_trial'], 1e-9):.0%} "
                 f"of the scene; {1e3 * clu['one_step_s']:.2f} ms per step at 150 solver iterations, "
                 f"{clu['steps_per_trial'] / max(1, sum(x['attempts'] for x in clu['trials']) / len(clu['trials'])):.0f}"
                 " steps per attempt |")
    so = t["startup_outside"]
    first = t["startup"]
    parts = first.get("startup_parts_s") or {}
    reps = sorted(r["startup_s"] for r in so.get("repeats") or [])
    spread = "" if len(reps) < 2 else (f" (median of {len(reps)} back-to-back repeats: "
                                       + ", ".join(f"{x:.2f}" for x in reps) + " s)")
    warm = parts.get("warm_up")
    lines.append(f"| start-up: {so['trials'][0]}-trial run minus {so['trials'][0]} trials at the per-trial time of "
                 f"a {so['trials'][1]}-trial run, one worker | {so['startup_s']:.2f} s{spread} | <= 1.5 s | launch to "
                 f"the first trial {first['startup_s']:.2f} s (worker process {parts.get('process_start', 0.0):.2f} s, "
                 f"environment with its EGL context {parts.get('env', 0.0):.2f} s"
                 + (f", the detector's {warm:.2f} s warm-up beside it" if warm else "") + "), then the first trial's "
                 "first-call costs |")
    pairs = sorted(t["isolated"]["pairs"], key=lambda q: q["speedup_1_to_2"])
    pair = pairs[len(pairs) // 2]  # the median pair
    slow = pair["2_workers"]["trial_wall_s"] / max(pair["1_worker"]["trial_wall_s"], 1e-9)
    each = "" if len(pairs) < 2 else (f", median of {len(pairs)} back-to-back pairs: "
                                       + ", ".join(f"x{q['speedup_1_to_2']:.2f}" for q in pairs))
    lines.append(f"| 1 -> 2 workers, {pair['1_worker']['trials']} isolated trials | x{t['isolated']['speedup_1_to_2']:.2f}"
                 f" ({pair['1_worker']['wall_s']:.1f} -> {pair['2_workers']['wall_s']:.1f} s{each}) | >= x1.8 | "
                 f"in the median pair a trial takes {slow:.2f}x as long with both cores busy (so at most "
                 f"x{2 / slow:.2f} with no start-up at all); start-up and the last trial are not shared; the "
                 "pairs spread widely on this shared machine |")
    mem = d.get("memory")
    if mem:
        first, last = mem["samples"][0], mem["samples"][-1]
        lines.append(f"| {mem['trials']:,}-trial isolated run in one worker process, detector "
                     f"`{mem['detector']}` included | resident memory {100 * mem['growth']:+.1f} % "
                     f"({first['rss_mib']:.0f} MiB after trial {first['trials']} -> {last['rss_mib']:.0f} MiB after "
                     f"trial {last['trials']}); {mem['trials_per_hour']:,.0f} trials per hour | growth < 10 % | "
                     "- |")
    ray = d.get("ray")
    if ray:
        for r in ray["runs"]:
            lines.append(f"| Ray backend, {r['workers']} worker(s), {ray['trials']} trials | "
                         f"{r['ray']['trials_per_min_wall']:.1f} trials/min ({r['ray']['trials_per_min_span']:.1f} once "
                         f"running; local {r['local']['trials_per_min_wall']:.1f} / {r['local']['trials_per_min_span']:.1f}) | "
                         f"- | Ray's start-up {r['ray']['startup_s']:.1f} s; {r['overhead_per_trial_span_s']:+.2f} s per trial "
                         f"once running; attempts {'identical' if r['identical_attempts'] else 'DIFFERENT'} |")
    return "\n".join(lines) + "\n"
