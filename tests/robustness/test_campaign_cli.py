"""``qpdual campaign`` as a tool (issue 11), through the real command line in a subprocess
where it matters: SIGTERM stops it within seconds keeping every finished scene, ``--resume``
gives the summary of an uninterrupted run, no process outlives it (also after SIGKILL),
``--min-success`` sets the exit code, ``--scene-seed`` replays one scene's full report, and
``--backend ray --address`` / ``RAY_ADDRESS`` run on a Ray head bound to 127.0.0.1 with the
rows of the process back end."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from qpdual.cli import main
from qpdual.sim.campaign import RESULTS, CampaignConfig, run_campaign, run_scene
from qpdual.sim.faults import parse_fault_option

TASK = "pick_and_place"


def _proc_table() -> dict[int, tuple[int, int, str]]:
    """pid -> (ppid, session id, state) of every process, from /proc."""
    table = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            fields = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        table[int(d)] = (int(fields[1]), int(fields[3]), fields[0])
    return table


def descendants(pid: int) -> list[int]:
    table = _proc_table()
    out, todo = [], [pid]
    while todo:
        parent = todo.pop()
        for child, (ppid, _, _) in table.items():
            if ppid == parent:
                out.append(child)
                todo.append(child)
    return out


def alive(pids) -> list[int]:
    table = _proc_table()
    return [p for p in pids if p in table and table[p][2] != "Z"]


def wait_until(condition, timeout: float, step: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(step)
    return condition()


def lines(path: Path) -> int:
    return path.read_bytes().count(b"\n") if path.exists() else 0


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "qpdual.cli", "campaign", *args]


def comparable(summary: dict) -> dict:
    """A summary without the wall-clock measurements (wall time, controller tick times),
    which are all that may differ between two runs of one campaign."""
    out = {k: v for k, v in summary.items() if k not in ("wall_time_s", "tick_time")}
    out["ticks"] = summary["tick_time"]["ticks"]
    return out


def test_sigterm_stops_the_campaign_within_seconds_keeps_finished_scenes_and_resume_gives_the_same_summary(
        library, tmp_path):
    args = [TASK, "--scenes", "4", "--seed", "2", "--workers", "2", "--library", str(library.folder)]
    reference = run_campaign(TASK, scenes=4, seed=2, library=library.folder, workers=2, out=tmp_path / "ref")
    out = tmp_path / "interrupted"
    proc = subprocess.Popen(cli(*args, "--out", str(out)), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert wait_until(lambda: lines(out / RESULTS) >= 1, 120), proc.stderr.read().decode()[-2000:]
        children = descendants(proc.pid)
        assert len(children) >= 2  # the two workers (and the resource tracker)
        start = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(15)
        stopped = time.monotonic() - start
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 130 and stopped < 5.0, (code, stopped)
    assert wait_until(lambda: not alive(children), 5.0), alive(children)
    summary = json.loads((out / "summary.json").read_text())
    done = lines(out / RESULTS)
    assert summary["interrupted"] is True and summary["interrupt_signal"] == "SIGTERM"
    assert 1 <= summary["scenes"] == done < 4 and summary["scenes_planned"] == 4
    assert b"INTERRUPTED" in proc.stdout.read()
    # resume: only the missing scenes run, and the summary is the uninterrupted one
    assert main(["campaign", *args, "--out", str(out), "--resume", "--quiet"]) == 0
    resumed = json.loads((out / "summary.json").read_text())
    assert comparable(resumed) == comparable(json.loads((tmp_path / "ref" / "summary.json").read_text()))
    assert resumed["scenes"] == 4 and reference.summary["scenes"] == 4
    rows = [json.loads(x) for x in (out / RESULTS).read_text().splitlines()]
    assert sorted(r["index"] for r in rows) == list(range(4))  # each scene once
    assert untimed_rows(out / "scenes.csv") == untimed_rows(tmp_path / "ref" / "scenes.csv")


def untimed_rows(path: Path) -> list[dict]:
    """scenes.csv rows without the wall-clock columns."""
    import csv

    return [{k: v for k, v in r.items() if k not in TIMED_COLUMNS} for r in csv.DictReader(path.open())]


TIMED_COLUMNS = ("wall_s", "tick_median_s", "tick_p99_s", "tick_max_s")


def test_sigkill_of_the_campaign_leaves_no_worker_alive(library, tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen(cli(TASK, "--scenes", "4", "--workers", "2", "--library", str(library.folder),
                                "--out", str(out)), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert wait_until(lambda: len(descendants(proc.pid)) >= 3, 60)  # 2 workers + resource tracker
        time.sleep(1.0)  # the workers are inside their first scene
        children = descendants(proc.pid)
        proc.kill()
        proc.wait(5)
    finally:
        if proc.poll() is None:
            proc.kill()
    # the workers watch their parent (every 0.5 s); the tracker exits with them
    assert wait_until(lambda: not alive(children), 5.0), alive(children)


def test_min_success_sets_the_exit_code_and_resume_of_a_finished_campaign_runs_nothing(library, tmp_path, capsys):
    out = tmp_path / "unreachable"
    common = ["campaign", TASK, "--scenes", "2", "--workers", "1", "--library", str(library.folder),
              "--out", str(out), "--quiet"]
    args = [*common, "--range", "x=-0.62:-0.60"]
    assert main([*args, "--min-success", "0.5"]) == 1  # every start refused: 0 % < 50 %
    assert "below --min-success 0.5" in capsys.readouterr().err
    before = (out / RESULTS).read_bytes()
    assert main([*args, "--resume", "--min-success", "0"]) == 0
    assert (out / RESULTS).read_bytes() == before  # nothing rerun
    # resuming with other settings is refused, naming what differs
    assert main([*common, "--range", "x=-0.60:-0.58", "--resume"]) == 2
    assert "range_plan" in capsys.readouterr().err
    assert main([*args, "--min-success", "1.5"]) == 2


def test_one_scene_seed_replays_the_scene_with_the_full_report_of_qpdual_run(library, tmp_path, capsys):
    fault = "force_noise: {std: [0.2, 0.6]}"
    seed = 1956387801
    code = main(["campaign", TASK, "--scene-seed", str(seed), "--out", str(tmp_path / "replay"),
                 "--library", str(library.folder), "--fault", fault, "--quiet"])
    printed = capsys.readouterr().out
    metrics = json.loads((tmp_path / "replay" / "metrics.json").read_text())
    # exit 0 only when every judged metric passed (a noisy force sensor may cost the similarity)
    assert metrics["success"] and code == (0 if metrics["all_passed"] else 1) and "faults: " in printed
    # the campaign's own row of that scene: the same physics
    row = run_scene(CampaignConfig(task=TASK, library=str(library.folder), faults=(parse_fault_option(fault),)), 0, seed)
    goal = metrics["metrics"]["goal_position_error"]["value"]
    assert goal == pytest.approx(row["goal_error_m"], rel=0, abs=1e-12)
    # the same report folder as 'qpdual run' writes
    code = main(["run", TASK, "--out", str(tmp_path / "run"), "--library", str(library.folder), "--quiet",
                 "--fault", fault])
    assert code == (0 if json.loads((tmp_path / "run" / "metrics.json").read_text())["all_passed"] else 1)
    assert sorted(p.name for p in (tmp_path / "replay").iterdir()) == sorted(p.name for p in (tmp_path / "run").iterdir())


def test_a_bad_fault_option_is_an_error_naming_the_option_and_the_field(tmp_path, capsys):
    assert main(["run", TASK, "--fault", "push: {body: head, force: [0, 0, 1], start: 1, duration: 1}",
                 "--library", str(tmp_path / "lib")]) == 2
    assert "--fault: field 'push.body'" in capsys.readouterr().err
    assert main(["campaign", TASK, "--fault", "force_noise: {std: -1}", "--library", str(tmp_path / "lib")]) == 2
    assert "--fault: field 'force_noise.std'" in capsys.readouterr().err


# ---------------------------------------------------------------------------- ray
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def ray_head():
    """A single-node Ray head bound to 127.0.0.1, stopped (its session, by pid) after."""
    port = _free_port()
    ray_cli = str(Path(sys.executable).with_name("ray"))
    env = dict(os.environ, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    head = subprocess.Popen([ray_cli, "start", "--head", "--block", "--node-ip-address", "127.0.0.1",
                             "--port", str(port), "--disable-usage-stats", "--num-cpus", "2",
                             "--include-dashboard=false"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        output = []
        while True:
            line = head.stdout.readline()
            output.append(line)
            if not line or "--block" in line or "Ray runtime started" in line:
                break
        assert head.poll() is None, "".join(output)
        yield f"127.0.0.1:{port}", "".join(output)
    finally:
        session = [pid for pid, (_, sid, _) in _proc_table().items() if sid == head.pid]
        head.terminate()
        try:
            head.wait(5)
        except subprocess.TimeoutExpired:
            pass
        for pid in alive(session + [head.pid]):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        head.wait(5)


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed (test extra)")
def test_ray_on_an_existing_loopback_head_by_address_and_by_ray_address_gives_the_process_rows(
        library, tmp_path, ray_head, monkeypatch):
    from qpdual.sim.campaign import RayBackend

    address, started = ray_head
    assert "127.0.0.1" in started
    seeds = ["--scene-seed", "1956387801", "--scene-seed", "529450917"]
    common = [TASK, *seeds, "--library", str(library.folder), "--quiet"]
    assert main(["campaign", *common, "--out", str(tmp_path / "ray"), "--backend", "ray", "--address", address]) == 0
    assert main(["campaign", *common, "--out", str(tmp_path / "proc"), "--workers", "2"]) == 0
    ray_doc = json.loads((tmp_path / "ray" / "summary.json").read_text())
    proc_doc = json.loads((tmp_path / "proc" / "summary.json").read_text())
    assert ray_doc["ray_address"] == address and ray_doc["backend"] == "ray"
    strip = lambda d: {k: v for k, v in comparable(d).items() if k not in ("backend", "ray_address")}  # noqa: E731
    assert strip(ray_doc) == strip(proc_doc)
    assert (tmp_path / "ray" / "scenes.jsonl").exists()
    # RAY_ADDRESS alone: the same cluster (every node on loopback), no num_cpus passed
    monkeypatch.setenv("RAY_ADDRESS", address)
    backend = RayBackend(1)
    rows = run_campaign(TASK, scenes=1, seed=0, library=library.folder, backend=backend,
                        scene_seeds_override=[1956387801]).rows
    assert backend.address == address and backend.node_addresses == ["127.0.0.1"]
    proc_rows = [json.loads(x) for x in (tmp_path / "proc" / RESULTS).read_text().splitlines()]
    (same,) = [r for r in proc_rows if r["seed"] == 1956387801]
    assert rows[0]["goal_error_m"] == same["goal_error_m"] and rows[0]["min_clearance_m"] == float(same["min_clearance_m"])
    assert untimed_rows(tmp_path / "ray" / "scenes.csv") == untimed_rows(tmp_path / "proc" / "scenes.csv")


def test_sigint_inside_a_serial_scene_stops_at_once_and_is_not_counted_as_a_crash(library, tmp_path):
    """--workers 1 runs the scenes in the campaign's own process: Ctrl-C lands inside the
    closed loop; the scene in progress is dropped (not a crash row), the finished one kept."""
    out = tmp_path / "serial"
    proc = subprocess.Popen(cli(TASK, "--scenes", "3", "--workers", "1", "--library", str(library.folder),
                                "--out", str(out)), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert wait_until(lambda: lines(out / RESULTS) >= 1, 120), proc.stderr.read().decode()[-2000:]
        time.sleep(0.3)
        start = time.monotonic()
        proc.send_signal(signal.SIGINT)
        code = proc.wait(15)
        stopped = time.monotonic() - start
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 130 and stopped < 3.0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and summary["interrupt_signal"] == "SIGINT"
    assert summary["crashes"] == 0 and 1 <= summary["scenes"] < 3


def test_the_progress_bar_shows_scenes_successes_and_eta_on_a_terminal_and_nothing_on_a_pipe(library, tmp_path):
    import pty

    args = cli(TASK, "--scenes", "2", "--workers", "1", "--library", str(library.folder),
               "--range", "x=-0.62:-0.60")  # refused at once: a fast campaign
    import fcntl
    import struct
    import termios

    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))  # a 120-column terminal
    proc = subprocess.Popen([*args, "--out", str(tmp_path / "tty")], stdout=subprocess.DEVNULL, stderr=follower)
    os.close(follower)
    shown = b""
    while True:
        try:
            chunk = os.read(leader, 4096)
        except OSError:  # the terminal closed with the process
            break
        if not chunk:
            break
        shown += chunk
    os.close(leader)
    assert proc.wait(60) == 0
    text = shown.decode(errors="replace")
    assert "2/2" in text and "scene" in text and "successes 0/2" in text and "<" in text  # tqdm's elapsed<ETA
    piped = subprocess.run([*args, "--out", str(tmp_path / "pipe")], capture_output=True, timeout=60)
    assert piped.returncode == 0 and piped.stderr == b""


def _strict_json(text: str):
    """``json.loads`` refusing the NaN/Infinity tokens that are not JSON."""
    def refuse(token):
        raise ValueError(f"not JSON: {token}")

    return json.loads(text, parse_constant=refuse)


def test_campaign_json_is_the_campaigns_own_results_with_each_failure_replayable(library, tmp_path, capsys):
    """Three scenes, two reachable and one whose start is not (the --range): the JSON on
    stdout is strict JSON, its counts are the table's and summary.json's, and each failure
    carries its reason and a replay command that, run as printed, meets the same refusal
    (without this campaign's --range the seed would sample a reachable scene)."""
    import re
    import shlex

    out = tmp_path / "c3"
    code = main(["campaign", TASK, "--scenes", "3", "--seed", "1", "--workers", "2", "--range", "x=-0.52:-0.26",
                 "--library", str(library.folder), "--out", str(out), "--json"])
    printed = capsys.readouterr()
    document = _strict_json(printed.out)
    summary = json.loads((out / "summary.json").read_text())
    rows = [json.loads(x) for x in (out / RESULTS).read_text().splitlines()]
    assert code == document["exit_status"] == 0
    # the table (on stderr with --json) and the document say the same
    table = re.search(r"success +(\d+)/(\d+) = ", printed.err)
    assert table is not None, printed.err
    feasible = document["feasible"]
    assert (feasible["successes"], feasible["scenes"]) == tuple(int(g) for g in table.groups()) == (2, 3)
    assert feasible["successes"] == summary["feasible"]["successes"] == sum(r["success"] for r in rows)
    assert document["scenes"] == summary["scenes"] == len(rows) == 3
    assert feasible["failed_seeds"] == summary["feasible"]["failed_seeds"]
    assert document["crashes"] == summary["crashes"] == 0
    assert {k: str(v) for k, v in document["files"].items()} == document["files"]
    assert all(Path(path).exists() for path in document["files"].values())
    # every failure: its seed, a reason in words and a replay command with the campaign's options
    failures = document["failures"]
    assert [f["seed"] for f in failures] == feasible["failed_seeds"] and len(failures) == 1
    failure = failures[0]
    row = next(r for r in rows if r["seed"] == failure["seed"])
    assert failure["safe_stop"] == row["safe_stop"] == "unreachable_start"
    assert failure["reason"] and "unreachable_start" in failure["reason"]
    replay = shlex.split(failure["replay"])
    assert replay[:5] == ["qpdual", "campaign", TASK, "--scene-seed", str(failure["seed"])]
    # campaign.html, written beside summary.json, lists the same failure and command
    import html

    page = (out / "campaign.html").read_text(encoding="utf-8")
    assert document["files"]["campaign_html"] == str(out / "campaign.html")
    assert "Failures (1)" in page and html.escape(failure["replay"]) in page
    assert html.escape(failure["reason"]) in page and "2/3 = 66.7 %" in page
    assert "--range" in replay and "x=-0.52:-0.26" in replay and str(library.folder) in replay
    assert main([*replay[1:], "--json"]) == 1
    replayed = _strict_json(capsys.readouterr().out)
    assert replayed["seed"] == failure["seed"] and replayed["refused"] == "unreachable_start"
    assert replayed["success"] is False and replayed["exit_status"] == 1


def test_self_collision_is_recorded_carried_by_the_replay_commands_and_the_runs_keep_the_arms_apart(
        library, tmp_path, capsys):
    """``--self-collision`` on a campaign of three scenes (one start out of reach, the
    --range): recorded in campaign.json and the summary, the two reachable scenes succeed
    with the arms apart in MuJoCo, the failure's replay command carries the option and,
    run as printed, writes a run.json whose settings say so; ``qpdual run --self-collision``
    too, and the PlaCo backend refuses it naming the option."""
    import shlex

    out = tmp_path / "self"
    common = ["campaign", TASK, "--scenes", "3", "--seed", "1", "--workers", "1", "--range", "x=-0.52:-0.26",
              "--library", str(library.folder), "--out", str(out)]
    assert main([*common, "--self-collision", "--json"]) == 0
    document = _strict_json(capsys.readouterr().out)
    header = json.loads((out / "campaign.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    assert header["self_collision"] is True and summary["self_collision"] is True
    assert document["self_collision"] is True
    rows = [json.loads(x) for x in (out / RESULTS).read_text().splitlines()]
    ran = [r for r in rows if r["safe_stop"] != "unreachable_start"]
    assert len(ran) == 2 and all(r["success"] for r in ran)
    # no arm-arm overlap in MuJoCo (the geoms, not the QP's cover), nor any touch
    assert summary["arm_contacts"] == 0 and not any(r["arm_contact"] for r in ran)
    assert all(r["self_distance_arms_m"] > 0.0 and r["self_distance_torso_m"] > 0.0 for r in ran)
    (failure,) = document["failures"]
    replay = shlex.split(failure["replay"])
    assert "--self-collision" in replay
    import html

    page = (out / "campaign.html").read_text(encoding="utf-8")
    assert "<th>self-collision rows</th><td>on</td>" in page and html.escape(failure["replay"]) in page
    assert main([*replay[1:], "--quiet"]) == 1  # the same refusal (unreachable start)
    capsys.readouterr()
    # the other settings of the campaign: resuming without the option is refused, naming it
    assert main([*common, "--resume"]) == 2
    assert "self_collision" in capsys.readouterr().err
    # a campaign.json from before the option existed meant it off: it resumes without it
    old = {k: v for k, v in header.items() if k != "self_collision"}
    (out / "campaign.json").write_text(json.dumps(old))
    before = (out / RESULTS).read_bytes()
    assert main([*common, "--resume", "--quiet"]) == 0
    assert (out / RESULTS).read_bytes() == before  # all done: nothing rerun
    capsys.readouterr()

    # one run: the setting in run.json's and report.html's settings, the arms kept apart
    run = tmp_path / "run"
    assert main(["run", TASK, "--self-collision", "--out", str(run), "--library", str(library.folder),
                 "--quiet"]) == 0
    extra = json.loads((run / "run.json").read_text())["metadata"]["extra"]
    assert extra["self_collision"] is True and extra["arm_contact_ticks"] == 0
    assert extra["self_distance_min_m"]["arms"] > 0.0
    assert '&quot;self_collision&quot;: true' in (run / "report.html").read_text(encoding="utf-8")
    assert main(["run", TASK, "--backend", "placo", "--self-collision", "--library", str(library.folder),
                 "--out", str(tmp_path / "placo")]) == 2
    err = capsys.readouterr().err
    assert "--self-collision" in err and "--backend pinocchio" in err
