"""One self-contained HTML page per run (``report.html``) and per campaign (``campaign.html``).

Everything is inside the file: the plots and the video as ``data:`` URIs, the 3-D replay
(when ``replay.html`` exists, written by ``qpdual replay``) in an ``<iframe srcdoc>``, no
script or style from elsewhere. It opens from disk in any browser with no server and no
network, and can be sent to a colleague as it is.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from qpdual.evaluation.log import RunLog
from qpdual.evaluation.metrics import Metrics, read_metrics_json
from qpdual.files import atomic_write_text

#: Plots of the run folder, in page order, with their headings.
PLOTS = (("paths_views", "Paths: top, front and side views"), ("paths_3d", "Paths in 3-D"),
         ("force", "Palm forces"), ("clearance", "Obstacle clearance"), ("chain_error", "Closed chain and slip"))
VIDEOS = (("run.mp4", "video/mp4"), ("run.gif", "image/gif"))
_STYLE = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:1.5em auto;max-width:1200px;
color:#222;padding:0 1em}h1{font-size:1.5em}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;font-size:.9em}td,th{padding:.25em .7em;border-bottom:1px solid #eee;text-align:left;
vertical-align:top}th{background:#f4f4f4}.pass{color:#16692b;font-weight:600}.FAIL{color:#b00020;font-weight:700}
.info,.na{color:#666}.verdict-ok{color:#16692b}.verdict-bad{color:#b00020}img,video{max-width:100%;
border:1px solid #ddd}pre{background:#f7f7f7;padding:.7em;overflow-x:auto;font-size:.85em}code{font-size:.9em}
iframe{width:100%;height:560px;border:1px solid #ddd}
"""


def _data_uri(path: Path, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _page(title: str, body: str) -> str:
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>\n{body}\n</body></html>\n")


def _metrics_rows(metrics: Metrics) -> str:
    from qpdual.evaluation.report import SUMMARY_METRICS, _display, _result

    # the summary's rows first (another module may add rows there), then every other metric
    names = [n for n in SUMMARY_METRICS if n in metrics] + [n for n in metrics.items if n not in SUMMARY_METRICS]
    rows = ["<tr><th>metric</th><th>value</th><th>threshold</th><th>result</th><th>note</th></tr>"]
    for name in names:
        m = metrics[name]
        thr = "-" if m.threshold is None else f"{m.comparison} {_display(m, m.threshold)}"
        if m.unit == "bool":
            thr = "no"
        result = _result(m)
        css = {"pass": "pass", "FAIL": "FAIL", "info": "info"}.get(result, "na")
        rows.append(f"<tr><td>{html.escape(name)}</td><td>{html.escape(_display(m, m.value))}</td>"
                    f"<td>{html.escape(thr)}</td><td class=\"{css}\">{result}</td><td>{html.escape(m.note)}</td></tr>")
    return "<table id=\"metrics\">" + "".join(rows) + "</table>"


def write_html_report(folder: str | os.PathLike[str], *, log: RunLog | None = None, metrics: Metrics | None = None,
                      summary: str | None = None) -> Path:
    """Write ``report.html`` in a run folder from what the folder holds (``metrics.json``,
    ``run.json``/``run.npz``, the PNG plots, ``run.mp4`` or ``run.gif``, ``replay.html``).

    ``log``, ``metrics`` and ``summary`` (the plain-text table) are used when given instead
    of being read back.
    """
    folder = Path(folder)
    if metrics is None:
        metrics = read_metrics_json(folder / "metrics.json")
    if log is None and (folder / "run.json").is_file():
        log = RunLog.load(folder / "run")
    meta = log.metadata if log is not None else None
    task = meta.task if meta else folder.name
    ok = bool(metrics.success)
    parts = [f"<h1>qpdual run <code>{html.escape(task)}</code>: "
             f"<span class=\"{'verdict-ok' if ok else 'verdict-bad'}\">{'SUCCESS' if ok else 'FAILED'}</span></h1>"]
    if meta is not None and log is not None:  # (meta is log's)
        stop = meta.extra.get("safe_stop")
        parts.append(f"<p>seed {meta.seed}; {log.size} ticks over {log.t[-1] - log.t[0]:.2f} s; "
                     f"obstacle events: {len(meta.obstacle_events)}"
                     + (f"; <b>safe stop</b>: {html.escape(json.dumps(stop))}" if stop else "") + "</p>")
    parts += ["<h2>Metrics</h2>", _metrics_rows(metrics)]
    if summary:
        parts += ["<h2>Summary and advice</h2>", f"<pre id=\"summary\">{html.escape(summary)}</pre>"]
    for name, mime in VIDEOS:
        path = folder / name
        if path.is_file():
            tag = (f"<video id=\"video\" controls loop muted src=\"{_data_uri(path, mime)}\"></video>"
                   if mime.startswith("video")
                   else f"<img id=\"video\" alt=\"video of the run\" src=\"{_data_uri(path, mime)}\">")
            parts += ["<h2>Video</h2>", tag]
            break
    replay = folder / "replay.html"
    if replay.is_file():
        parts += ["<h2>3-D replay</h2>", "<p>Drag to orbit, scroll to zoom; the playback bar at the bottom "
                  "scrubs through time.</p>",
                  "<iframe id=\"replay\" title=\"3-D replay\" srcdoc=\""
                  f"{html.escape(replay.read_text(encoding='utf-8'), quote=True)}\"></iframe>"]
    for name, heading in PLOTS:
        path = folder / f"{name}.png"
        if path.is_file():
            parts += [f"<h2>{html.escape(heading)}</h2>",
                      f"<img alt=\"{name}\" src=\"{_data_uri(path, 'image/png')}\">"]
    if meta is not None:
        settings = {"task": meta.task, "seed": meta.seed, "goal_position_m": meta.goal_position,
                    "goal_quaternion_wxyz": meta.goal_quaternion, "desired_force_N": meta.desired_force,
                    "skills": meta.skills, "control_dt_s": meta.control_dt, "force_sensing": meta.force_sensing,
                    "obstacle_events": [ev.__dict__ for ev in meta.obstacle_events], "extra": meta.extra}
        parts += ["<h2>Settings</h2>",
                  "<pre id=\"settings\">"
                  f"{html.escape(json.dumps(settings, indent=1, default=str))}</pre>"]
    parts.append(f"<p class=\"info\">Folder: <code>{html.escape(str(folder.resolve()))}</code>. Replay in 3-D: "
                 f"<code>qpdual replay {html.escape(shlex.quote(str(folder)))}</code></p>")
    path = folder / "report.html"
    atomic_write_text(path, _page(f"qpdual run {task}", "\n".join(parts)))
    return path


def _fmt(v: Any, scale: float = 1.0, unit: str = "", digits: int = 1) -> str:
    if v is None or v == "" or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    try:
        return f"{float(v) * scale:.{digits}f}{unit}"
    except (TypeError, ValueError):
        return str(v)


def failure_reason(row: dict[str, Any]) -> str:
    """Why a scene failed, in words, from its campaign row."""
    if row.get("error"):
        return f"crash: {row['error']}"
    if row.get("refused"):
        return f"refused before moving ({row.get('safe_stop', '')}): {row['refused']}"
    reasons = []
    if row.get("safe_stop"):
        reasons.append(f"safe stop '{row['safe_stop']}' in {row.get('safe_stop_phase') or '?'} at "
                       f"t = {_fmt(row.get('safe_stop_t'), 1, ' s', 2)}")
    if row.get("dropped"):
        reasons.append("parcel dropped")
    if row.get("collision"):
        reasons.append("obstacle contact")
    goal = row.get("goal_error_m")
    if isinstance(goal, (int, float)) and math.isfinite(goal):
        reasons.append(f"goal error {goal * 1e3:.1f} mm")
    band = row.get("force_in_band_fraction")
    if isinstance(band, (int, float)) and math.isfinite(band) and band < 0.99:
        reasons.append(f"force in band {band * 100:.0f} %")
    if row.get("nan_command"):
        reasons.append("NaN command")
    return "; ".join(reasons) or "a metric failed (see scenes.csv)"


def campaign_failures(rows: Sequence[dict[str, Any]], task: str, folder: str | os.PathLike[str],
                      options: Sequence[str] = ()) -> list[dict[str, Any]]:
    """Every failed scene of a campaign (a feasible one not succeeding, a crash, an
    infeasible one not stopped safely): its index, seed, feasibility, safe stop, the reason
    in words (:func:`failure_reason`) and the command that replays it into
    ``folder/scene_SEED`` with the campaign's ``options`` (``--range``, ``--fault``,
    ``--library``, ...: they change what a seed samples, so a replay without them would
    run another scene). The one list behind ``campaign --json`` and ``campaign.html``."""
    folder = Path(folder)
    failures = []
    for row in rows:
        feasible = bool(row.get("feasible", True))
        if not (row.get("error") or (feasible and not row.get("success"))
                or (not feasible and not row.get("handled"))):
            continue
        seed = row.get("seed")
        replay = ["qpdual", "campaign", task, "--scene-seed", str(seed),
                  "--out", str(folder / f"scene_{seed}"), *options]
        failures.append({"index": row.get("index"), "seed": seed, "feasible": feasible,
                         "safe_stop": row.get("safe_stop") or None, "reason": failure_reason(row),
                         "replay": shlex.join(replay)})
    return failures


def write_campaign_html(folder: str | os.PathLike[str], summary: dict[str, Any],
                        rows: Sequence[dict[str, Any]], options: Sequence[str] = ()) -> Path:
    """Write ``campaign.html`` in a campaign folder: the success table, the failures with
    their reasons and, for each, the command that replays that scene with the campaign's
    ``options`` (:func:`campaign_failures`)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    task = str(summary.get("task", "?"))
    f, inf = summary.get("feasible", {}), summary.get("infeasible", {})
    rate = f.get("success_rate", math.nan)
    ci = f.get("wilson95", [math.nan, math.nan])
    stats = [("scenes", summary.get("scenes")), ("feasible scenes", f.get("scenes")),
             ("successes", f"{f.get('successes')}/{f.get('scenes')} = {_fmt(rate, 100, ' %')} "
                           f"(Wilson 95 % CI {_fmt(ci[0], 100, ' %')} - {_fmt(ci[1], 100, ' %')})"),
             ("drops", summary.get("drops")), ("collisions", summary.get("collisions")),
             ("arm-arm contacts (MuJoCo)", summary.get("arm_contacts", "-")),
             ("self-collision rows", "on" if summary.get("self_collision") else "off"),
             ("force-band violations", summary.get("force_band_violations")),
             ("joint-limit violations", summary.get("joint_limit_violations")),
             ("NaN commands", summary.get("nan_commands")), ("crashes", summary.get("crashes")),
             ("infeasible scenes stopped safely", f"{inf.get('stopped_safely')}/{inf.get('scenes')}")]
    parts = [f"<h1>qpdual campaign <code>{html.escape(task)}</code></h1>",
             f"<p>campaign seed {html.escape(str(summary.get('campaign_seed', '?')))}; "
             f"{html.escape(str(summary.get('backend', '?')))} x{html.escape(str(summary.get('workers', '?')))}</p>",
             "<h2>Summary</h2>", "<table id=\"summary\">"
             + "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(str(v))}</td></tr>" for k, v in stats)
             + "</table>"]
    failing = campaign_failures(rows, task, folder, options)
    parts.append(f"<h2>Failures ({len(failing)})</h2>")
    if failing:
        head = "<tr><th>scene seed</th><th>feasible</th><th>why</th><th>replay this scene</th></tr>"
        body = []
        for f in failing:
            body.append(f"<tr><td>{html.escape(str(f['seed']))}</td><td>{_fmt(f['feasible'])}</td>"
                        f"<td>{html.escape(f['reason'])}</td><td><code>{html.escape(f['replay'])}</code></td></tr>")
        parts.append("<table id=\"failures\">" + head + "".join(body) + "</table>")
    else:
        parts.append("<p>none</p>")
    parts.append("<h2>All scenes</h2>")
    head = ("<tr><th>#</th><th>seed</th><th>feasible</th><th>success</th><th>goal error</th><th>min clearance</th>"
            "<th>force in band</th><th>safe stop</th></tr>")
    body = [f"<tr><td>{r.get('index', k)}</td><td>{r.get('seed')}</td><td>{_fmt(bool(r.get('feasible', True)))}</td>"
            f"<td class=\"{'pass' if r.get('success') else 'FAIL'}\">{'yes' if r.get('success') else 'no'}</td>"
            f"<td>{_fmt(r.get('goal_error_m'), 1e3, ' mm')}</td><td>{_fmt(r.get('min_clearance_m'), 1e3, ' mm')}</td>"
            f"<td>{_fmt(r.get('force_in_band_fraction'), 100, ' %')}</td>"
            f"<td>{html.escape(str(r.get('safe_stop') or '-'))}</td></tr>" for k, r in enumerate(rows)]
    parts.append("<table id=\"scenes\">" + head + "".join(body) + "</table>")
    path = folder / "campaign.html"
    atomic_write_text(path, _page(f"qpdual campaign {task}", "\n".join(parts)))
    return path
