"""report.html and campaign.html: one file each, readable offline in a browser."""

from __future__ import annotations

import re

from browser import console_errors, dump_dom, needs_chromium, non_blank_fraction, remote_urls, requested_urls, screenshot

from qpdual.evaluation import compute_metrics, write_report
from qpdual.evaluation.html_report import failure_reason, write_campaign_html
from qpdual.sim.campaign import summarize


def test_report_html_embeds_every_plot_and_references_nothing_remote(good_log, tmp_path):
    report = write_report(tmp_path / "run", good_log, compute_metrics(good_log))
    page = report.extra_files["html"]
    text = page.read_text(encoding="utf-8")
    assert remote_urls(text) == []
    assert len(re.findall(r'src="data:image/png;base64,', text)) == len(report.plots) == 5
    for name in ("goal_position_error", "dropped", "min_clearance", "force_in_band_fraction"):
        assert f"<td>{name}</td>" in text
    assert "SUCCESS" in text and "<pre id=\"settings\">" in text


@needs_chromium
def test_report_html_opens_from_disk_in_headless_chromium_without_network(good_log, tmp_path):
    page = write_report(tmp_path / "run", good_log, compute_metrics(good_log)).extra_files["html"]
    dom, console = dump_dom(page, tmp_path)
    assert "goal_position_error" in dom and "force_in_band_fraction" in dom and "pass" in dom
    assert console_errors(console) == []
    net = tmp_path / "net.json"
    image = screenshot(page, tmp_path, net_log=net)
    assert non_blank_fraction(image) > 0.05  # text, table rules and plots, not an empty page
    assert requested_urls(net) == []


def _rows():
    base = dict(feasible=True, handled=True, error="", safe_stop="", safe_stop_phase="", safe_stop_t=float("nan"),
                goal_error_m=0.004, dropped=False, min_clearance_m=0.02, collision=False, force_in_band_fraction=1.0,
                chain_error_max_m=0.0002, joint_margin_min_rad=0.1, nan_command=False, tick_times=[0.003, 0.004])
    rows = [dict(base, index=0, seed=11, success=True),
            dict(base, index=1, seed=22, success=False, dropped=True, goal_error_m=0.09, force_in_band_fraction=0.4),
            dict(base, index=2, seed=33, success=False, safe_stop="unreachable", safe_stop_phase="transport",
                 safe_stop_t=2.31)]
    return rows


def test_campaign_html_lists_each_failure_with_its_reason_and_replay_command(tmp_path):
    rows = _rows()
    summary = dict(summarize(rows), task="pick_and_place_obstacle", campaign_seed=5, backend="serial", workers=1)
    page = write_campaign_html(tmp_path, summary, rows)
    text = page.read_text(encoding="utf-8")
    assert remote_urls(text) == []
    assert "1/3 = 33.3 %" in text
    failures = text[text.index('<table id="failures">'):text.index("</table>", text.index('<table id="failures">'))]
    assert failures.count("<tr>") == 3  # header + the two failing scenes
    assert f"qpdual campaign pick_and_place_obstacle --scene-seed 22 --out {tmp_path}/scene_22" in failures
    assert "parcel dropped" in failures and "force in band 40 %" in failures
    assert "safe stop &#x27;unreachable&#x27; in transport at t = 2.31 s" in failures
    assert "--scene-seed 11" not in text


def test_failure_reason_names_a_crash_before_anything_else():
    assert failure_reason({"error": "ValueError: boom", "dropped": True}) == "crash: ValueError: boom"
