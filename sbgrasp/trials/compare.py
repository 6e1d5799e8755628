"""Paired comparison of two runs (e.g. baseline A against full detector B) on the same trials.

Trials are paired by trial index *and* seed: the same index with another seed
is a different scene and is not paired. Only trials with status "done" in both
runs are paired. Differences are ``B - A``.

- isolated: mid-p McNemar test on per-trial success of the first attempt (the exact
  conditional p beside it), the first-attempt SR difference with the interval that goes with
  the test, and the pooled SR difference (successes / attempts over the paired trials) by the
  paired permutation test over trials;
- clutter: the paired scene-swap permutation test of pooled SR and SCR
  (:func:`sbgrasp.trials.stats.paired_permutation_test`: exact up to 16 scenes, else Monte
  Carlo, seeded, its error stated), with the test-inversion interval.
Every test states the smallest difference its pairs resolve at 80 % power.

Warnings (returned in ``result["warnings"]`` and printed to stderr) flag
anything that makes the runs not comparable: a different protocol (any key),
different env settings (physics, camera, gripper, ...; the keys are listed),
different kinds, unmatched seeds or trials.
"""

from __future__ import annotations

import json
import os
import sys

from sbgrasp.core.numerics import numerics_mismatch
from sbgrasp.trials.formatting import TEST_LABELS, diff_ci, p_value, pct, short
from sbgrasp.trials.results import RunData, RunFormatError, json_safe, load_run
from sbgrasp.trials.stats import (
    mcnemar_exact,
    mcnemar_midp,
    mcnemar_midp_ci,
    mcnemar_resolvable,
    paired_permutation_test,
)
from sbgrasp.trials.summary import summarize, trial_units

N_PATTERNS = 20000   # Monte Carlo swap patterns of the permutation test (above 16 units)
SEED = 0
_MAX_LISTED = 8


def flatten(d, prefix: str = "") -> dict:
    """Nested dicts as ``{"a.b.c": value}`` (lists are values)."""
    out = {}
    if isinstance(d, dict):
        for k in sorted(d, key=str):
            key = f"{prefix}.{k}" if prefix else str(k)
            v = d[k]
            if isinstance(v, dict) and v:
                out.update(flatten(v, key))
            else:
                out[key] = v
    else:
        out[prefix] = d
    return out


def _with_cell_defaults(env: dict) -> dict:
    """The recorded env settings with every cell setting the run did not record filled in with its
    default (a run made before a setting was recorded ran with today's default value)."""
    if not isinstance(env.get("cell"), dict):
        return env
    from sbgrasp.sim.cell import CellConfig

    try:
        cell = CellConfig.from_dict(env["cell"]).to_dict()
    except (TypeError, ValueError, KeyError):
        return env
    return {**env, "cell": cell}


#: protocol fields that describe a protocol without changing its trials
PROTOCOL_METADATA = ("description", "split", "chosen")


def recorded_detector_differences(detector: str, kwargs: dict, recorded: dict) -> list[str]:
    """How a run's recorded detector (``config.json``'s ``detector``) differs from ``detector``
    built with ``kwargs``: each keyword as the run passed it, and for a learned detector the can
    steps, which ``kwargs`` imply over today's defaults and the run recorded in its settings
    (absent: off, a run made before them; a run that recorded no settings is not checked)."""
    from sbgrasp.detectors.learned import CAN_STEPS_OFF, LEARNED_DETECTORS, can_step_settings

    learned = detector.partition("@")[0] in LEARNED_DETECTORS
    out = []
    passed = recorded.get("kwargs") or {}
    for k, v in sorted(kwargs.items()):
        if k in CAN_STEPS_OFF and learned:
            continue  # compared below, as recorded (a run before the steps passed none)
        if passed.get(k, "<not passed>") != v:
            out.append(f"ran with {k}={passed.get(k, '<not passed>')!r}, the spec says {v!r}")
    if learned and recorded.get("settings"):
        want = can_step_settings(kwargs)
        got = can_step_settings(recorded=recorded["settings"])
        out += [f"ran the can step {k}={got[k]!r}, the spec implies {want[k]!r} (give it as detector_kwargs "
                "when the run predates today's default)" for k in sorted(want) if want[k] != got[k]]
    return out


def protocol_for_pairing(d: dict | None) -> dict:
    """The recorded protocol with the fields a run made before they existed filled in with their
    defaults, less :data:`PROTOCOL_METADATA` (a description does not change a trial)."""
    if not isinstance(d, dict):
        return d or {}
    from sbgrasp.trials.protocol import KINDS, Protocol

    defaults = Protocol(name="defaults", kind=d.get("kind") if d.get("kind") in KINDS else KINDS[0]).to_dict()
    merged = {**{k: v for k, v in defaults.items() if k not in ("name", "kind")}, **d}
    return {k: v for k, v in merged.items() if k not in PROTOCOL_METADATA}


def dict_differences(a: dict | None, b: dict | None, prefix: str = "") -> list[tuple[str, object, object]]:
    """Keys whose values differ between two nested dicts: ``[(dotted_key, value_a, value_b)]``
    (a key missing on one side has value ``"<missing>"``)."""
    fa, fb = flatten(a or {}, prefix), flatten(b or {}, prefix)
    diffs = []
    for k in sorted(set(fa) | set(fb)):
        va, vb = fa.get(k, "<missing>"), fb.get(k, "<missing>")
        if va != vb:
            diffs.append((k, va, vb))
    return diffs


def _fmt_diffs(diffs) -> str:
    shown = [f"{k} ({short(va, 40)} vs {short(vb, 40)})" for k, va, vb in diffs[:_MAX_LISTED]]
    more = f", and {len(diffs) - _MAX_LISTED} more" if len(diffs) > _MAX_LISTED else ""
    return ", ".join(shown) + more


def _fmt_ids(ids) -> str:
    ids = sorted(ids)
    s = ", ".join(str(i) for i in ids[:_MAX_LISTED])
    return s + (f", ... ({len(ids)} in all)" if len(ids) > _MAX_LISTED else "")


def _run_figures(summary: dict) -> dict:
    keys = ("protocol", "kind", "detector", "run_dir", "started", "trials", "trials_errored", "attempts",
            "successes", "sr", "sr_ci95", "first_attempt_sr", "first_attempt_sr_ci95", "objects_placed",
            "objects_removed", "scr", "scr_ci95", "scr_scene_mean", "per_scale_class")
    return {k: summary[k] for k in keys if k in summary}


def compare_loaded(run_a: RunData, run_b: RunData, *, quiet: bool = False,
                   n_patterns: int = N_PATTERNS, seed: int = SEED) -> dict:
    """:func:`compare_runs` on already loaded runs."""
    warnings_: list[str] = []
    notes: list[str] = []

    pdiff = dict_differences(protocol_for_pairing(run_a.protocol), protocol_for_pairing(run_b.protocol), "protocol")
    if pdiff:
        warnings_.append(f"protocols differ in {len(pdiff)} key(s): {_fmt_diffs(pdiff)}")
    env_a, env_b = run_a.config.get("env"), run_b.config.get("env")
    if env_a is None or env_b is None:
        if not (env_a is None and env_b is None):
            warnings_.append(f"env settings recorded in only one run (A: {env_a is not None}, B: {env_b is not None})")
        else:
            notes.append("neither run recorded env settings; physics/camera equality cannot be checked")
    else:
        ediff = dict_differences(_with_cell_defaults(env_a), _with_cell_defaults(env_b), "env")
        if ediff:
            warnings_.append(f"env settings (physics/camera/...) differ in {len(ediff)} key(s): {_fmt_diffs(ediff)}")
    numerics = numerics_mismatch(run_a.config.get("numerics"), run_b.config.get("numerics"))
    if numerics:  # the same seed may have given another scene: the pairing is weaker than it looks
        warnings_.append(numerics)
    va, vb = run_a.config.get("sbgrasp_version"), run_b.config.get("sbgrasp_version")
    if va != vb:
        notes.append(f"sbgrasp versions differ (A: {va}, B: {vb})")
    if run_a.detector_name == run_b.detector_name:
        notes.append(f"both runs use the same detector name {run_a.detector_name!r}")

    kind = run_a.kind
    if run_a.kind != run_b.kind:
        warnings_.append(f"kinds differ (A: {run_a.kind}, B: {run_b.kind}); no paired test is possible")

    units_a = {u["trial"]: u for u in trial_units(run_a)}
    units_b = {u["trial"]: u for u in trial_units(run_b)}
    seeds_a = {int(t["trial"]): t.get("seed") for t in run_a.trials}
    seeds_b = {int(t["trial"]): t.get("seed") for t in run_b.trials}
    common = sorted(set(seeds_a) & set(seeds_b))
    seed_mismatch = [i for i in common if seeds_a[i] != seeds_b[i]]
    if seed_mismatch:
        warnings_.append(f"{len(seed_mismatch)} trial(s) have the same index but different seeds and are not paired: "
                         f"{_fmt_ids(seed_mismatch)}")
    only_a = sorted(set(seeds_a) - set(seeds_b))
    only_b = sorted(set(seeds_b) - set(seeds_a))
    if only_a:
        warnings_.append(f"{len(only_a)} finished trial(s) of A have no counterpart in B: {_fmt_ids(only_a)}")
    if only_b:
        warnings_.append(f"{len(only_b)} finished trial(s) of B have no counterpart in A: {_fmt_ids(only_b)}")
    matched = [i for i in common if seeds_a[i] == seeds_b[i]]
    errored = [i for i in matched if i not in units_a or i not in units_b]
    if errored:
        warnings_.append(f"{len(errored)} matched trial(s) errored in A or B and are left out of the paired tests: "
                         f"{_fmt_ids(errored)}")
    pairs = [(units_a[i], units_b[i]) for i in matched if i in units_a and i in units_b]
    if run_a.kind != run_b.kind:
        pairs = []
    if not pairs and run_a.kind == run_b.kind:
        warnings_.append("no paired trials (same index and seed, done in both runs): no paired test")

    result: dict = {
        "kind": kind if run_a.kind == run_b.kind else None,
        "a": _run_figures(summarize(run_a)),
        "b": _run_figures(summarize(run_b)),
        "n_pairs": len(pairs),
        "paired_trials": [ua["trial"] for ua, _ in pairs],
        "unpaired": {"seed_mismatch": seed_mismatch, "only_a": only_a, "only_b": only_b, "errored": errored},
        "protocol_differences": [list(d) for d in pdiff],
        "warnings": warnings_,
        "notes": notes,
        "tests": {},
        "permutation": {"n_patterns": n_patterns, "seed": seed},
    }

    if pairs:
        sa = [ua["successes"] for ua, _ in pairs]
        na = [ua["attempts"] for ua, _ in pairs]
        sb = [ub["successes"] for _, ub in pairs]
        nb = [ub["attempts"] for _, ub in pairs]
        tests = result["tests"]
        if sum(na) and sum(nb):
            perm = paired_permutation_test(sa, na, sb, nb, n_resamples=n_patterns, seed=seed).to_dict()
            perm["test"] += " over trials" if kind == "isolated" else " over scenes"
            tests["sr"] = {"a": sum(sa) / sum(na), "b": sum(sb) / sum(nb), **perm,
                           "a_counts": [sum(sa), sum(na)], "b_counts": [sum(sb), sum(nb)]}
        if kind == "isolated":
            fa = [1.0 if ua["first_success"] else 0.0 for ua, _ in pairs]
            fb = [1.0 if ub["first_success"] else 0.0 for _, ub in pairs]
            b_disc = sum(1 for x, y in zip(fa, fb) if x and not y)
            c_disc = sum(1 for x, y in zip(fa, fb) if y and not x)
            lo, hi = mcnemar_midp_ci(b_disc, c_disc, len(fa))
            tests["first_attempt_sr"] = {
                "a": sum(fa) / len(fa), "b": sum(fb) / len(fb), "diff": (c_disc - b_disc) / len(fa), "ci95": [lo, hi],
                "p": mcnemar_midp(b_disc, c_disc), "p_exact": mcnemar_exact(b_disc, c_disc),
                "test": "mid-p McNemar (CI: mid-p, conditional on the discordant pairs)",
                "a_only_success": b_disc, "b_only_success": c_disc,
                "both_success": sum(1 for x, y in zip(fa, fb) if x and y),
                "both_fail": sum(1 for x, y in zip(fa, fb) if not x and not y),
                # what these n pairs can see: the smallest B - A resolved with 80 % power from A's rate
                "resolvable_80": mcnemar_resolvable(sum(fa) / len(fa), len(fa)),
                "n_units": len(fa),
            }
        elif kind == "clutter":
            ra = [ua["objects_removed"] for ua, _ in pairs]
            pa = [ua["objects_placed"] for ua, _ in pairs]
            rb = [ub["objects_removed"] for _, ub in pairs]
            pb = [ub["objects_placed"] for _, ub in pairs]
            if pa != pb:
                warnings_.append("paired scenes have different numbers of objects placed in A and B "
                                 "(scene generation depends on the detector?)")
            if sum(pa) and sum(pb):
                perm = paired_permutation_test(ra, pa, rb, pb, n_resamples=n_patterns, seed=seed).to_dict()
                perm["test"] += " over scenes"
                tests["scr"] = {"a": sum(ra) / sum(pa), "b": sum(rb) / sum(pb), **perm,
                                "a_counts": [sum(ra), sum(pa)], "b_counts": [sum(rb), sum(pb)]}
        if len(pairs) < 10:
            notes.append(f"only {len(pairs)} pairs: no test resolves less than a large difference this small "
                         "(see the resolvable row)")

    if not quiet:
        for w in warnings_:
            print(f"WARNING: {w}", file=sys.stderr)
    return json_safe(result)


def compare_runs(dir_a: str | os.PathLike, dir_b: str | os.PathLike, *, quiet: bool = False,
                 n_patterns: int = N_PATTERNS, seed: int = SEED) -> dict:
    """Compare run B against run A (differences are B - A); see the module docstring.

    Returns a dict with: kind, a / b (each run's own figures: SR with CI, SCR, ...),
    n_pairs, paired_trials, unpaired (seed_mismatch, only_a, only_b, errored),
    protocol_differences, warnings, notes, tests ({"sr", "first_attempt_sr" | "scr"}:
    each with a, b (on the paired trials), diff, ci95, p, test). Warnings are also
    printed to stderr unless ``quiet``.
    """
    run_a = load_run(dir_a)
    run_b = load_run(dir_b)
    return compare_loaded(run_a, run_b, quiet=quiet, n_patterns=n_patterns, seed=seed)


# --------------------------------------------------------------------------- formatting


def _pct(x) -> str:
    return pct(x, unit="%")


def _ci(ci) -> str:
    return "" if not ci or ci[0] is None else f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def format_comparison(result: dict) -> str:
    """A readable plain-text table of a :func:`compare_runs` result."""
    a, b = result["a"], result["b"]
    lines = [
        f"A: {a.get('detector')}  ({a.get('run_dir')})",
        f"B: {b.get('detector')}  ({b.get('run_dir')})",
        f"protocol: A {a.get('protocol')} / B {b.get('protocol')}   kind: {result.get('kind') or 'mismatch'}"
        f"   paired trials: {result['n_pairs']}",
    ]
    for w in result.get("warnings", []):
        lines.append(f"WARNING: {w}")
    for n in result.get("notes", []):
        lines.append(f"note: {n}")
    lines.append("")

    rows = [("run figures", "A", "B", "", "", "")]
    rows.append(("trials (errored)", f"{a.get('trials')} ({a.get('trials_errored')})",
                 f"{b.get('trials')} ({b.get('trials_errored')})", "", "", ""))
    rows.append(("SR [95% Wilson]", f"{_pct(a.get('sr'))}{_ci(a.get('sr_ci95'))} ({a.get('successes')}/{a.get('attempts')})",
                 f"{_pct(b.get('sr'))}{_ci(b.get('sr_ci95'))} ({b.get('successes')}/{b.get('attempts')})", "", "", ""))
    if "first_attempt_sr" in a or "first_attempt_sr" in b:
        rows.append(("SR first attempt", f"{_pct(a.get('first_attempt_sr'))}{_ci(a.get('first_attempt_sr_ci95'))}",
                     f"{_pct(b.get('first_attempt_sr'))}{_ci(b.get('first_attempt_sr_ci95'))}", "", "", ""))
    if "scr" in a or "scr" in b:
        rows.append(("SCR [95% Wilson]",
                     f"{_pct(a.get('scr'))}{_ci(a.get('scr_ci95'))} ({a.get('objects_removed')}/{a.get('objects_placed')})",
                     f"{_pct(b.get('scr'))}{_ci(b.get('scr_ci95'))} ({b.get('objects_removed')}/{b.get('objects_placed')})",
                     "", "", ""))
    table1 = _table(rows, ncols=3)

    rows2 = [("paired test", "A", "B", "B - A [95% CI]", "p", "test")]
    for key in ("first_attempt_sr", "sr", "scr"):
        t = result.get("tests", {}).get(key)
        if not t:
            continue
        test = t["test"] + (f", exact p {p_value(t['p_exact'])}" if "p_exact" in t else "") + (
            f", Monte Carlo error of p {t['p_mc_se']:.4f}" if t.get("p_mc_se") else "")
        rows2.append((TEST_LABELS[key], _pct(t["a"]), _pct(t["b"]), diff_ci(t["diff"], t["ci95"]),
                      p_value(t["p"]), test))
        if key == "first_attempt_sr":
            rows2.append(("  discordant", f"A only {t['a_only_success']}", f"B only {t['b_only_success']}",
                          f"both ok {t['both_success']}, both fail {t['both_fail']}", "", ""))
        res = t.get("resolvable_80")
        if isinstance(res, dict):
            show = " / ".join(f"{sign}{100 * res[k]:.1f}" if res[k] is not None else f"{sign}none"
                              for k, sign in (("up", "+"), ("down", "-")))
            rows2.append(("  resolvable", "", "", f"{show} pp",
                          "", "80 % power at p < 0.05 from A's rate, independent outcomes"))
        elif isinstance(res, (int, float)):
            rows2.append(("  resolvable", "", "", f"+-{100 * res:.1f} pp", "",
                          "80 % power at p < 0.05 (normal approximation to the swap distribution)"))
    lines.append(table1)
    lines.append("")
    if len(rows2) > 1:
        lines.append(_table(rows2, ncols=6))
    else:
        lines.append("no paired test (see warnings)")
    return "\n".join(lines)


def _table(rows, ncols: int) -> str:
    rows = [tuple(str(c) for c in r[:ncols]) for r in rows]
    widths = [max(len(r[i]) for r in rows) for i in range(ncols)]
    out = []
    for j, r in enumerate(rows):
        out.append("  ".join(c.ljust(widths[i]) for i, c in enumerate(r)).rstrip())
        if j == 0:
            out.append("  ".join("-" * w for w in widths))
    return "\n".join(out)


def run_compare(args) -> int:
    """CLI entry: ``args.a``, ``args.b`` (run dirs), ``args.json`` (bool); optional
    ``args.report`` (path: also write a Markdown comparison report). Prints the table
    (or the JSON result) to stdout, warnings to stderr; returns 0, or 1 when a run
    cannot be read."""
    try:
        result = compare_runs(args.a, args.b)
    except RunFormatError as exc:
        print(f"sbgrasp: error: {exc}", file=sys.stderr)
        return 1
    if getattr(args, "json", False):
        print(json.dumps(result, indent=2, allow_nan=False, default=str))
    else:
        print(format_comparison(result))
    report = getattr(args, "report", None)
    if report:
        from sbgrasp.trials.report import write_comparison_report

        path = write_comparison_report(result, report)
        print(f"comparison report: {path}", file=sys.stderr)
    return 0
