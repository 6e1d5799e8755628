"""Reports of a run: ``report.md`` and a self-contained ``report.html`` (plots embedded), plus plots/*.png.

Both documents are rendered from one list of blocks, so they always say the
same thing. Plots use matplotlib's Agg canvas directly (``Figure`` +
``FigureCanvasAgg``, never pyplot), so no global backend is switched and no
figure outlives its function. Also :func:`write_comparison_report` for a
:func:`sbgrasp.trials.compare.compare_runs` result (Markdown).
"""

from __future__ import annotations

import base64
import html
import io
import os
from pathlib import Path

from sbgrasp.trials.formatting import TEST_LABELS, diff_ci, p_value, pct, short
from sbgrasp.trials.results import atomic_write_text, load_run
from sbgrasp.trials.summary import write_summary

PLOTS_DIR = "plots"
VIDEOS_DIR = "videos"
REPORT_MD = "report.md"
REPORT_HTML = "report.html"

# the paper's real-robot clutter figures (Ma and Huang, CoRL 2022, Table 3), shown for reference only
PAPER_CLUTTER = {"baseline": {"sr": 0.6842, "scr": 0.8710}, "full": {"sr": 0.8824, "scr": 0.9677}}

_OUTCOME_COLOURS = {
    "success": "#2e7d32", "no_grasp": "#9e9e9e", "unreachable": "#6d4c41", "collision": "#c62828",
    "empty": "#f9a825", "slipped": "#ef6c00", "wrong_object": "#6a1b9a", "physics_error": "#263238",
}
_CLASS_COLOURS = {"GSS": "#1565c0", "GDS": "#00897b", "large": "#8d6e63"}


# --------------------------------------------------------------------------- formatting helpers


def _ci(ci) -> str:
    if not ci or ci[0] is None or ci[1] is None:
        return "-"
    return f"[{100 * ci[0]:.1f}, {100 * ci[1]:.1f}] %"


def _sec(x) -> str:
    return "-" if x is None else f"{x:.3f}"


def _find_setting(d, names: tuple, within: str | None = None):
    """The value under the shallowest key in ``names`` (breadth-first); with ``within``, keys
    below a dict named ``within`` are preferred (any path is the fallback). A dict value
    with a "name" gives that name."""
    if within is not None:
        v = _bfs(d, names, within)
        if v is not None:
            return v
    return _bfs(d, names, None)


def _bfs(d, names: tuple, within: str | None):
    level = [((), d)]
    while level:
        nxt = []
        for path, node in level:
            if not isinstance(node, dict):
                continue
            for k, v in node.items():
                if k in names and (within is None or within in path):
                    if not isinstance(v, dict):
                        return v
                    if v.get("name") is not None:
                        return v["name"]
                if isinstance(v, dict):
                    nxt.append((path + (k,), v))
        level = nxt
    return None


def _fmt_dt(dt) -> str:
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        return short(dt)
    if dt <= 0:
        return f"{dt} s"
    hz = 1.0 / dt
    if abs(hz - round(hz)) < 1e-6:
        return f"1/{round(hz)} s ({1000 * dt:.3g} ms)"
    return f"{1000 * dt:.4g} ms"


def config_highlights(config: dict) -> list[tuple[str, str]]:
    """(label, value) pairs of the settings worth a glance, read from config["env"] when present
    (any nesting; missing keys are simply left out)."""
    env = config.get("env") or {}
    out = []
    dt = _find_setting(env, ("dt_s", "dt", "time_step_s", "timestep"), "physics")
    if dt is not None:
        out.append(("physics dt", _fmt_dt(dt)))
    it = _find_setting(env, ("solver_iterations", "num_solver_iterations", "numSolverIterations"), "physics")
    if it is not None:
        out.append(("solver iterations", short(it)))
    floor = _find_setting(env, ("min_object_mass_kg",), "physics")
    if isinstance(floor, (int, float)):
        out.append(("object mass floor", f"{1000 * floor:g} g" if floor > 0 else "none"))
    force = _find_setting(env, ("grip_force_n", "grip_force", "force_n"), "gripper")
    if force is not None:
        out.append(("grip force", f"{force} N" if isinstance(force, (int, float)) else short(force)))
    noise = _find_setting(env, ("noise", "noise_model", "depth_noise"), "camera")
    if noise is not None:
        out.append(("camera noise", short(noise)))
    # the renderer that actually rendered (the runner records it at env["renderer"]), else the request
    renderer = env.get("renderer") if isinstance(env, dict) and isinstance(env.get("renderer"), str) \
        else _find_setting(env, ("renderer",), "camera")
    if renderer is not None:
        out.append(("renderer", short(renderer)))
    return out


def realism_settings(config: dict) -> dict | None:
    """The resolved realism factors of a run (``config["env"]["cell"]["realism"]``), None for runs
    that did not record them (made before the factors existed: they ran the ideal cell)."""
    env = config.get("env") or {}
    cell = env.get("cell") if isinstance(env, dict) else None
    realism = cell.get("realism") if isinstance(cell, dict) else None
    return realism if isinstance(realism, dict) else None


def realism_label(realism: dict) -> str:
    """"realistic (level 1)"; "ideal (every factor off)" for the ideal cell."""
    name, level = realism.get("profile", "?"), realism.get("level", 1.0)
    if not realism_rows(realism, changed_only=True):
        return f"{name} (every factor off: the ideal cell)"
    return f"{name} (level {level:g})" if isinstance(level, (int, float)) else str(name)


def _realism_value(key: str, v) -> str:
    if v is None:
        return "off"
    units = (("_std_mm", " mm (std per axis)"), ("_std_deg", " deg (std per axis)"), ("_px", " px"),
             ("_n_per_m", " N/m"), ("_n_s_per_m", " N s/m"), ("_rel_std", " (relative std)"), ("_rel", ""),
             ("_m", " m"))
    unit = next((u for suffix, u in units if key.endswith(suffix)), "")
    if isinstance(v, (list, tuple)) and len(v) == 2:
        return f"{v[0]:g} - {v[1]:g} (uniform)"
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return f"{v:g}{unit}"
    return short(v, 40)


def realism_rows(realism: dict, changed_only: bool = False) -> list[list[str]]:
    """[factor, setting, value with units] of every realism value (``changed_only``: those that are on)."""
    rows = []
    for fam, values in realism.items():
        if not isinstance(values, dict):
            continue
        for key, v in values.items():
            off = v is None or v == 0 or (key == "stereo_focal_px") or key.startswith("edge_threshold")
            if changed_only and (off or not realism.get("level")):
                continue
            rows.append([fam, key, _realism_value(key, v)])
    return rows


# --------------------------------------------------------------------------- plots


def _new_figure(w: float, h: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    fig.clear()
    data = buf.getvalue()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return data


def _plot_outcomes(summary: dict, path: Path) -> bytes | None:
    per = summary.get("per_outcome") or {}
    if not summary.get("attempts"):
        return None
    names = list(per)
    counts = [per[n] for n in names]
    fig = _new_figure(7.0, 3.2)
    ax = fig.add_subplot(111)
    bars = ax.bar(range(len(names)), counts, color=[_OUTCOME_COLOURS.get(n, "#607d8b") for n in names])
    for rect, c in zip(bars, counts):
        ax.annotate(str(c), (rect.get_x() + rect.get_width() / 2, rect.get_height()), ha="center", va="bottom",
                    fontsize=8, xytext=(0, 2), textcoords="offset points")
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels(names, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("attempts")
    ax.set_title(f"Outcomes ({summary['attempts']} attempts)", fontsize=10)
    ax.set_ylim(0, max(counts) * 1.15 + 1)
    fig.subplots_adjust(left=0.1, right=0.98, top=0.9, bottom=0.28)
    return _save(fig, path)


def _rate_bars(blocks: list[dict]):
    """Bar heights (SR, 0 where undefined) and asymmetric Wilson error bars."""
    import numpy as np

    sr = np.array([b["sr"] if b["sr"] is not None else np.nan for b in blocks], dtype=float)
    lo = np.array([b["sr_ci95"][0] for b in blocks], dtype=float)
    hi = np.array([b["sr_ci95"][1] for b in blocks], dtype=float)
    y = np.nan_to_num(sr)
    err = np.vstack([np.clip(y - lo, 0, None), np.clip(hi - y, 0, None)])
    return y, err


def _plot_scale_classes(summary: dict, path: Path) -> bytes | None:
    per = summary.get("per_scale_class") or {}
    if not per:
        return None
    labels = list(per)
    blocks = [per[c] for c in labels]
    y, err = _rate_bars(blocks)
    fig = _new_figure(4.5, 3.2)
    ax = fig.add_subplot(111)
    x = range(len(labels))
    ax.bar(x, 100 * y, yerr=100 * err, capsize=5, color=[_CLASS_COLOURS.get(c, "#607d8b") for c in labels])
    for i, b in enumerate(blocks):
        ax.annotate(f"{b['successes']}/{b['attempts']}", (i, 2), ha="center", va="bottom", fontsize=8, color="white")
    ax.set_xticks(list(x))
    ax.set_xticklabels(labels)
    ax.set_ylim(0, 105)
    ax.set_ylabel("success rate (%)")
    ax.set_title("SR per scale class (95 % Wilson)", fontsize=10)
    fig.subplots_adjust(left=0.16, right=0.97, top=0.9, bottom=0.12)
    return _save(fig, path)


def _sorted_objects(summary: dict) -> list[tuple[str, dict]]:
    per = summary.get("per_object") or {}
    return sorted(per.items(), key=lambda kv: (-(kv[1]["sr"] if kv[1]["sr"] is not None else -1),
                                               -kv[1]["attempts"], kv[0]))


def _plot_objects(summary: dict, path: Path) -> bytes | None:
    items = _sorted_objects(summary)
    if not items:
        return None
    items = items[::-1]  # best at the top of a horizontal bar chart
    labels = [n for n, _ in items]
    blocks = [b for _, b in items]
    y, err = _rate_bars(blocks)
    height = max(2.0, 0.28 * len(labels) + 1.0)
    fig = _new_figure(6.0, height)
    ax = fig.add_subplot(111)
    longest = max(len(f"{n} ({b['successes']}/{b['attempts']})") for n, b in items)
    fig.subplots_adjust(left=min(0.6, (0.15 + 0.055 * longest) / 6.0), right=0.97,
                        top=1 - 0.35 / height, bottom=0.55 / height)
    ax.barh(range(len(labels)), 100 * y, xerr=100 * err, capsize=3,
            color=[_CLASS_COLOURS.get(b.get("scale_class"), "#607d8b") for b in blocks])
    ax.set_yticks(range(len(labels)))
    ax.set_yticklabels([f"{n} ({b['successes']}/{b['attempts']})" for n, b in items], fontsize=7)
    ax.set_xlim(0, 105)
    ax.set_xlabel("success rate (%)")
    ax.set_title("SR per target object (95 % Wilson)", fontsize=10)
    return _save(fig, path)


def _plot_timing(summary: dict, path: Path) -> bytes | None:
    timing = summary.get("timing") or {}
    mean = {k: v for k, v in (timing.get("mean_s") or {}).items() if v}
    if not mean:
        return None
    share = timing.get("share") or {}
    phases = sorted(mean, key=lambda p: -mean[p])
    height = 0.35 * len(phases) + 1.2
    fig = _new_figure(6.0, height)
    ax = fig.add_subplot(111)
    fig.subplots_adjust(left=min(0.5, (0.2 + 0.06 * max(len(p) for p in phases)) / 6.0), right=0.97,
                        top=1 - 0.35 / height, bottom=0.55 / height)
    ax.barh(range(len(phases))[::-1], [mean[p] for p in phases], color="#455a64")
    ax.set_yticks(range(len(phases))[::-1])
    ax.set_yticklabels(phases, fontsize=8)
    for i, p in zip(range(len(phases))[::-1], phases):
        s = share.get(p)
        ax.annotate(f"{mean[p]:.3f} s ({100 * s:.0f} %)" if s is not None else f"{mean[p]:.3f} s",
                    (mean[p], i), xytext=(3, 0), textcoords="offset points", va="center", fontsize=7)
    ax.set_xlim(0, max(mean.values()) * 1.35)
    ax.set_xlabel("mean wall seconds per attempt")
    ax.set_title("Time per attempt by phase", fontsize=10)
    return _save(fig, path)


# --------------------------------------------------------------------------- document model


def _render_md(blocks: list) -> str:
    out = []
    for b in blocks:
        kind = b[0]
        if kind in ("h1", "h2", "h3"):
            out.append("#" * int(kind[1]) + " " + b[1])
        elif kind == "p":
            out.append(b[1])
        elif kind == "list":
            out.append("\n".join(f"- {item}" for item in b[1]))
        elif kind == "table":
            headers, rows = b[1], b[2]
            esc = lambda c: " ".join(str(c).split("\n")).replace("|", "\\|")  # noqa: E731
            lines = ["| " + " | ".join(esc(h) for h in headers) + " |",
                     "|" + "|".join("---" for _ in headers) + "|"]
            lines += ["| " + " | ".join(esc(c) for c in r) + " |" for r in rows]
            out.append("\n".join(lines))
        elif kind == "img":
            out.append(f"![{b[1]}]({b[2]})")
        elif kind == "links":
            out.append("\n".join(f"- [{label}]({href})" for label, href in b[1]))
        out.append("")
    return "\n".join(out).rstrip() + "\n"


_CSS = """body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1000px;margin:2em auto;
padding:0 1em;color:#222}table{border-collapse:collapse;margin:.5em 0 1em}th,td{border:1px solid #ccc;
padding:.25em .6em;text-align:left;font-size:.9em}th{background:#f3f3f3}img{max-width:100%;
border:1px solid #eee}h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em;border-bottom:1px solid #ddd}
code{background:#f5f5f5;padding:0 .2em}.warn{color:#b71c1c}"""


def _render_html(blocks: list, title: str, images: dict[str, bytes]) -> str:
    e = html.escape
    out = ["<!DOCTYPE html>", "<html lang=\"en\"><head><meta charset=\"utf-8\">",
           f"<title>{e(title)}</title><style>{_CSS}</style></head><body>"]
    for b in blocks:
        kind = b[0]
        if kind in ("h1", "h2", "h3"):
            out.append(f"<{kind}>{e(b[1])}</{kind}>")
        elif kind == "p":
            out.append(f"<p>{_inline_html(b[1])}</p>")
        elif kind == "list":
            out.append("<ul>" + "".join(f"<li>{_inline_html(i)}</li>" for i in b[1]) + "</ul>")
        elif kind == "table":
            headers, rows = b[1], b[2]
            head = "".join(f"<th>{e(str(h))}</th>" for h in headers)
            body = "".join("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>" for r in rows)
            out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif kind == "img":
            data = images.get(b[2])
            if data is not None:
                src = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
                out.append(f"<p><img alt=\"{e(b[1])}\" src=\"{src}\"></p>")
        elif kind == "links":
            out.append("<ul>" + "".join(f"<li><a href=\"{e(href)}\">{e(label)}</a></li>" for label, href in b[1])
                       + "</ul>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def _inline_html(text: str) -> str:
    """Escape, then turn Markdown `code` and **bold** spans into HTML."""
    import re

    s = html.escape(text)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    s = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", s)
    return s


# --------------------------------------------------------------------------- run report


def report_blocks(summary: dict, config: dict, run_dir: Path, plots: dict[str, str], videos: list[str],
                  load_warnings: list[str] | None = None) -> list:
    """The report as blocks (h1/h2/p/list/table/img/links); ``plots`` maps plot name -> relative path."""
    kind = summary.get("kind")
    proto = config.get("protocol") or {}
    blocks: list = [("h1", f"Grasp trials: {summary.get('protocol')} / {summary.get('detector')}")]
    header = [
        f"**Run:** `{run_dir}`",
        f"**Protocol:** {summary.get('protocol')} ({kind}), seed {proto.get('seed', '-')}",
        f"**Detector:** {summary.get('detector')}",
        f"**Started:** {summary.get('started') or '-'}",
        f"**sbgrasp:** {summary.get('sbgrasp_version') or '-'}",
    ]
    hl = config_highlights(config)
    if hl:
        header.append("**Settings:** " + ", ".join(f"{k} {v}" for k, v in hl))
    from sbgrasp.trials.protocol import fields_of_kind

    other = fields_of_kind(proto, kind)
    other.pop("realism", None)  # its own line and section
    if other:
        header.append("**Protocol settings:** " + ", ".join(f"{k}={short(v, 40)}" for k, v in sorted(other.items())))
    realism = realism_settings(config)
    if realism is not None:
        header.append(f"**Realism:** {realism_label(realism)}")
    blocks.append(("list", header))
    if realism is not None and realism_rows(realism, changed_only=True):
        blocks.append(("h2", "Realism"))
        blocks.append(("p", "The realism factors this run's trials ran with (docs/guide/realism.md: what each "
                            "does and where its value comes from); each value is scaled by the level."))
        blocks.append(("table", ["factor", "setting", "value"], realism_rows(realism)))

    blocks.append(("h2", "Headline"))
    rows = [["SR (successes / attempts)", pct(summary.get("sr")), _ci(summary.get("sr_ci95")) + " Wilson",
             f"{summary.get('successes')}/{summary.get('attempts')}"]]
    if kind == "isolated":
        rows.append(["SR, first attempt per trial", pct(summary.get("first_attempt_sr")),
                     _ci(summary.get("first_attempt_sr_ci95")) + " Wilson",
                     f"{summary.get('first_attempt_successes')}/{summary.get('trials')}"])
    if kind == "clutter":
        rows.append(["SR, scene bootstrap CI", pct(summary.get("sr")),
                     _ci(summary.get("sr_ci95_scene_bootstrap")) + " bootstrap", "over scenes"])
        rows.append(["SCR (removed / placed)", pct(summary.get("scr")), _ci(summary.get("scr_ci95")) + " Wilson",
                     f"{summary.get('objects_removed')}/{summary.get('objects_placed')}"])
        rows.append(["SCR, scene bootstrap CI", pct(summary.get("scr")),
                     _ci(summary.get("scr_ci95_scene_bootstrap")) + " bootstrap", "over scenes"])
        rows.append(["SCR, mean over scenes", pct(summary.get("scr_scene_mean")), "-", ""])
        rows.append(["scenes cleared", str(summary.get("scenes_cleared")), "-", f"of {summary.get('trials')}"])
    rows.append(["trials (done)", str(summary.get("trials")), "-", ""])
    rows.append(["trials errored (excluded)", str(summary.get("trials_errored")), "-",
                 f"{summary.get('attempts_in_errored_trials', 0)} attempts excluded"])
    rows.append(["attempts", str(summary.get("attempts")), "-", ""])
    if summary.get("retries"):
        rows.append(["trial retries", str(summary.get("retries")), "-", ""])
    if summary.get("leftover_attempts"):
        rows.append(["leftover attempts of unfinished trials (ignored)", str(summary.get("leftover_attempts")), "-", ""])
    blocks.append(("table", ["metric", "value", "95 % CI", "counts"], rows))
    if kind == "clutter":
        blocks.append(("p", "Paper, real robot, clutter (reference only): baseline SR 68.42 %, SCR 87.10 %; "
                            "full SR 88.24 %, SCR 96.77 %."))

    blocks.append(("h2", "Outcomes"))
    n = summary.get("attempts") or 0
    per_out = summary.get("per_outcome") or {}
    blocks.append(("table", ["outcome", "attempts", "share"],
                   [[o, str(c), pct(c / n) if n else "-"] for o, c in per_out.items()]))
    if "outcomes" in plots:
        blocks.append(("img", "outcomes", plots["outcomes"]))

    attribution = summary.get("failure_attribution")
    if attribution:
        blocks.append(("h2", "Failure attribution"))
        blocks.append(("p", "After each failed attempt the physics oracle searched the same scene state (a mirror "
                            "of the simulation): \"detector\" = it found a grasp that succeeds there (the "
                            "detector's choice failed), \"cell\" = it found none within its budget "
                            f"({attribution['rehearsals']} rehearsals in all)."))
        rows_a = [[o, str(d["detector"]), str(d["cell"])] for o, d in attribution["per_outcome"].items()]
        rows_a.append(["all failures", str(attribution["detector"]), str(attribution["cell"])])
        blocks.append(("table", ["outcome", "detector's choice", "the cell could not"], rows_a))

    dist = summary.get("disturbance") or {}
    if dist.get("attempts_measured"):
        blocks.append(("h2", "Disturbance"))
        blocks.append(("p", f"{dist['attempts_moving_others']} of {dist['attempts_measured']} attempts "
                            f"({pct(dist['moving_others_rate'])}) moved another object by more than "
                            f"{dist['moved_threshold_m'] * 100:.0f} cm ({dist['objects_moved']} object moves); "
                            f"mean largest displacement {dist['mean_max_disturbance_m'] * 1000:.1f} mm; "
                            f"{dist['objects_fallen']} object(s) left the table."))
    extras = []
    if summary.get("end_reasons") and kind == "clutter":
        extras.append("scenes ended by: " + ", ".join(f"{k} {v}" for k, v in summary["end_reasons"].items()))
    if summary.get("skipped_repeats"):
        extras.append(f"{summary['skipped_repeats']} candidate(s) skipped as repeats of a failed grasp")
    if summary.get("rehearsals"):
        r = summary["rehearsals"]
        extras.append(f"{r['total']} rehearsals ({r['mean_per_attempt']:.1f} per attempt, at most {r['max_per_attempt']})")
    if extras:
        blocks.append(("p", "; ".join(extras) + "."))

    blocks.append(("h2", "Scale classes"))
    per_cls = summary.get("per_scale_class") or {}
    if per_cls:
        blocks.append(("table", ["class", "attempts", "successes", "SR", "95 % CI"],
                       [[c, str(b["attempts"]), str(b["successes"]), pct(b["sr"]), _ci(b["sr_ci95"])]
                        for c, b in per_cls.items()]))
        if "scale_classes" in plots:
            blocks.append(("img", "scale classes", plots["scale_classes"]))
    else:
        blocks.append(("p", "No attempt named a scale class."))

    blocks.append(("h2", "Objects (sorted by SR)"))
    objs = _sorted_objects(summary)
    if objs:
        blocks.append(("table", ["object", "class", "attempts", "successes", "SR", "95 % CI"],
                       [[name, b.get("scale_class") or "-", str(b["attempts"]), str(b["successes"]), pct(b["sr"]),
                         _ci(b["sr_ci95"])] for name, b in objs]))
        if summary.get("attempts_without_target"):
            blocks.append(("p", f"{summary['attempts_without_target']} attempt(s) had no target object "
                                "(e.g. the detector returned nothing)."))
        if "objects" in plots:
            blocks.append(("img", "objects", plots["objects"]))
    else:
        blocks.append(("p", "No attempt named a target object."))

    if summary.get("per_pose"):
        blocks.append(("h2", "Resting poses"))
        blocks.append(("table", ["pose", "trials", "attempts", "successes", "SR"],
                       [[p, str(d["trials"]), str(d["attempts"]), str(d["successes"]), pct(d["sr"])]
                        for p, d in summary["per_pose"].items()]))

    blocks.append(("h2", "Timing"))
    timing = summary.get("timing") or {}
    mean = timing.get("mean_s") or {}
    share = timing.get("share") or {}
    trows = [[p, _sec(mean.get(p)), pct(share.get(p))] for p in mean if mean.get(p)]
    if trows:
        trows.append(["total per attempt", _sec(timing.get("mean_attempt_s")), "100 %"])
        blocks.append(("table", ["phase", "mean s / attempt", "share"], trows))
    thr = []
    if timing.get("trials_per_minute") is not None:
        thr.append(f"{timing['trials_per_minute']:.2f} trials/min")
    if timing.get("attempts_per_minute") is not None:
        thr.append(f"{timing['attempts_per_minute']:.2f} attempts/min")
    if timing.get("mean_trial_wall_s") is not None:
        thr.append(f"mean trial wall time {timing['mean_trial_wall_s']:.2f} s")
    if timing.get("mean_sim_time_s") is not None:
        thr.append(f"mean simulated time per attempt {timing['mean_sim_time_s']:.2f} s")
    if timing.get("mean_sim_phases_s"):
        thr.append("simulated seconds per executed attempt by phase: "
                   + ", ".join(f"{k} {v:.2f}" for k, v in timing["mean_sim_phases_s"].items()))
    if thr:
        blocks.append(("p", "Throughput: " + "; ".join(thr) + "."))
    if "timing" in plots:
        blocks.append(("img", "timing", plots["timing"]))
    if not trows and not thr:
        blocks.append(("p", "No timing recorded."))

    if summary.get("errors"):
        blocks.append(("h2", "Errored trials"))
        blocks.append(("table", ["trial", "seed", "error"],
                       [[str(e["trial"]), str(e["seed"]), short(e.get("error") or "-", 160)] for e in summary["errors"]]))
        if summary.get("trials_errored", 0) > len(summary["errors"]):
            blocks.append(("p", f"... and {summary['trials_errored'] - len(summary['errors'])} more."))

    if load_warnings:
        blocks.append(("h2", "Results-file warnings"))
        blocks.append(("list", [short(w, 200) for w in load_warnings[:20]]))

    blocks.append(("h2", "Videos"))
    if videos:
        blocks.append(("links", [(Path(v).name, v) for v in videos]))
    else:
        blocks.append(("p", "No videos recorded."))
    return blocks


def write_report(run_dir: str | os.PathLike) -> tuple[Path, Path]:
    """Write summary.json, plots/*.png, report.md and a self-contained report.html (plots embedded
    as base64 PNG) for a run directory; returns ``(md_path, html_path)``."""
    run_dir = Path(run_dir)
    run = load_run(run_dir, warn=False)
    summary = write_summary(run_dir, run)
    plot_dir = run_dir / PLOTS_DIR
    makers = {"outcomes": _plot_outcomes, "scale_classes": _plot_scale_classes, "objects": _plot_objects,
              "timing": _plot_timing}
    plots: dict[str, str] = {}
    images: dict[str, bytes] = {}
    for name, make in makers.items():
        rel = f"{PLOTS_DIR}/{name}.png"
        data = make(summary, plot_dir / f"{name}.png")
        if data is not None:
            plots[name] = rel
            images[rel] = data
    videos = sorted(f"{VIDEOS_DIR}/{p.name}" for p in (run_dir / VIDEOS_DIR).glob("*.mp4")) \
        if (run_dir / VIDEOS_DIR).is_dir() else []
    blocks = report_blocks(summary, run.config, run_dir, plots, videos, run.warnings)
    title = f"sbgrasp report: {summary.get('protocol')} / {summary.get('detector')}"
    md_path = atomic_write_text(run_dir / REPORT_MD, _render_md(blocks))
    html_path = atomic_write_text(run_dir / REPORT_HTML, _render_html(blocks, title, images))
    return md_path, html_path


# --------------------------------------------------------------------------- comparison report


def comparison_blocks(result: dict) -> list:
    a, b = result["a"], result["b"]
    blocks: list = [("h1", f"Comparison: {a.get('detector')} (A) vs {b.get('detector')} (B)")]
    blocks.append(("table", ["", "A", "B"], [
        ["detector", a.get("detector"), b.get("detector")],
        ["run", a.get("run_dir"), b.get("run_dir")],
        ["protocol", f"{a.get('protocol')} ({a.get('kind')})", f"{b.get('protocol')} ({b.get('kind')})"],
        ["started", a.get("started") or "-", b.get("started") or "-"],
    ]))
    if result.get("warnings"):
        blocks.append(("h2", "Warnings"))
        blocks.append(("list", [f"**WARNING:** {w}" for w in result["warnings"]]))
    if result.get("notes"):
        blocks.append(("list", [f"note: {n}" for n in result["notes"]]))

    blocks.append(("h2", "Run figures"))
    rows = [["trials (errored)", f"{a.get('trials')} ({a.get('trials_errored')})",
             f"{b.get('trials')} ({b.get('trials_errored')})"],
            ["SR", f"{pct(a.get('sr'))} {_ci(a.get('sr_ci95'))} ({a.get('successes')}/{a.get('attempts')})",
             f"{pct(b.get('sr'))} {_ci(b.get('sr_ci95'))} ({b.get('successes')}/{b.get('attempts')})"]]
    if "first_attempt_sr" in a or "first_attempt_sr" in b:
        rows.append(["SR first attempt", f"{pct(a.get('first_attempt_sr'))} {_ci(a.get('first_attempt_sr_ci95'))}",
                     f"{pct(b.get('first_attempt_sr'))} {_ci(b.get('first_attempt_sr_ci95'))}"])
    if "scr" in a or "scr" in b:
        rows.append(["SCR", f"{pct(a.get('scr'))} {_ci(a.get('scr_ci95'))} ({a.get('objects_removed')}/{a.get('objects_placed')})",
                     f"{pct(b.get('scr'))} {_ci(b.get('scr_ci95'))} ({b.get('objects_removed')}/{b.get('objects_placed')})"])
    classes = list(dict.fromkeys(list(a.get("per_scale_class") or {}) + list(b.get("per_scale_class") or {})))
    for c in classes:
        ca, cb = (a.get("per_scale_class") or {}).get(c), (b.get("per_scale_class") or {}).get(c)
        fmt = lambda x: "-" if not x else f"{pct(x['sr'])} {_ci(x['sr_ci95'])} ({x['successes']}/{x['attempts']})"  # noqa: E731
        rows.append([f"SR {c}", fmt(ca), fmt(cb)])
    blocks.append(("table", ["metric (95 % Wilson)", "A", "B"], rows))

    blocks.append(("h2", f"Paired tests ({result.get('n_pairs', 0)} paired trials, differences B - A)"))
    trows = []
    for key in ("first_attempt_sr", "sr", "scr"):
        t = (result.get("tests") or {}).get(key)
        if t:
            trows.append([TEST_LABELS[key], pct(t["a"]), pct(t["b"]), diff_ci(t["diff"], t["ci95"]),
                          p_value(t["p"]), t["test"]])
    if trows:
        blocks.append(("table", ["metric", "A", "B", "B - A [95 % CI]", "p", "test"], trows))
        fa = (result.get("tests") or {}).get("first_attempt_sr")
        if fa:
            blocks.append(("p", f"Discordant trials: A only {fa['a_only_success']}, B only {fa['b_only_success']}; "
                                f"both succeeded {fa['both_success']}, both failed {fa['both_fail']}."))
    else:
        blocks.append(("p", "No paired test (see warnings)."))
    return blocks


def write_comparison_report(result: dict, out_path: str | os.PathLike) -> Path:
    """Write a Markdown report of a :func:`~sbgrasp.trials.compare.compare_runs` result; returns its path."""
    return atomic_write_text(Path(out_path), _render_md(comparison_blocks(result)))


def run_report(args) -> int:
    """CLI helper: ``args.run_dir`` -> writes the reports, prints their paths, returns 0."""
    md, htm = write_report(args.run_dir)
    print(md)
    print(htm)
    return 0
