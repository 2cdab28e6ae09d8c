"""``flyanchor eval`` at scale: Dask's real LocalCluster with worker processes, a worker killed mid-run,
resume from the runs folder, ``eval-merge`` of shards, and bad input refused in one line with exit 2.

The cluster test runs the real simulated mission (cliff and tree, oracle boxes) with a stack whose winch
holds 1.5 m of wire: the scan builds the target and the plan refuses it as out of wire reach, a whole
mission of a few simulated seconds. The other tests inject a run function through
:func:`~flyanchor.mission.eval_parallel.run_evaluation` (module-level, so Dask's workers import it).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys
from pathlib import Path
from typing import Any

import pytest

from flyanchor.cli import main
from flyanchor.mission.eval_parallel import (
    THREAD_ENV_VARS,
    RunSpec,
    dask_client,
    pin_threads,
    plan_evaluation,
    run_evaluation,
)
from flyanchor.mission.eval_store import EvalInputError, collect_shards
from flyanchor.mission.evaluate import summarise_runs, write_summary
from flyanchor.mission.versions import collect_versions

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them

ORACLE = RunSpec(scene="", scene_name="", seed=0, detector="oracle")


def fake_run(spec: RunSpec) -> dict[str, Any]:
    """A report that depends only on the scene and seed (even seeds succeed)."""
    ok = spec.seed % 2 == 0
    return {
        "scenario": spec.scene_name, "seed": spec.seed, "link": spec.link, "sim_loop": spec.sim_loop,
        "detector": spec.detector, "success": ok, "sim_time_s": 10.0 + spec.seed, "wall_time_s": 1.0,
        "failure": None if ok else {"phase": "tension", "anchor": 0, "reason": f"timeout {spec.seed}"},
        "wires": [{"anchor": 0, "target": 0, "tied": ok, "wrap_turns": 1.1, "time_to_tie_s": 20.0 + spec.seed}],
        "targets": [{"id": 0, "label": "bar", "position_error_m": 0.001 * (spec.seed + 1), "axis_error_deg": 0.1,
                     "radius_error_m": 0.0}],
        "anchors": [{"id": 0, "position_rmse_m": 0.01 + 0.001 * spec.seed, "max_error_m": 0.03}],
        "drive": {"completed": ok, "displacement_m": 0.5, "max_tension_n": 100.0 + spec.seed, "max_paid_out_m": 4.0},
        "versions": collect_versions(), "worker_pid": os.getpid(),
    }


def kill_seed_1(spec: RunSpec) -> dict[str, Any]:
    """``fake_run``, except that seed 1 kills its own worker process (SIGKILL: no cleanup, no reply)."""
    if spec.seed == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    return fake_run(spec)


def worker_threads() -> dict[str, str | None]:
    """The thread-pool variables a worker process started with."""
    import numba

    return {**{v: os.environ.get(v) for v in THREAD_ENV_VARS}, "numba": str(numba.config.NUMBA_NUM_THREADS)}


@pytest.fixture(autouse=True)
def _restore_thread_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for v in THREAD_ENV_VARS:  # in-process runs pin these; monkeypatch puts them back afterwards
        if v in os.environ:
            monkeypatch.setenv(v, os.environ[v])
        else:
            monkeypatch.delenv(v, raising=False)


@pytest.fixture(autouse=True)
def _workers_import_this_module() -> None:
    # spawned workers import this module by name, as the test session does
    here = str(Path(__file__).resolve().parent)
    if here not in sys.path:
        sys.path.insert(0, here)


def _short_configs(tmp: Path) -> tuple[str, str]:
    stack, mission = tmp / "stack.yaml", tmp / "mission.yaml"
    stack.write_text("wire_drive:\n  max_length_m: 1.5\n", encoding="utf-8")
    mission.write_text("scan_aims_cubix: [[2.0, 0.0, 1.4]]\nscan_views_deg: [[0.0, 0.0]]\nrecognise_timeout_s: 2.0\n"
                       "wire_margin_m: 0.0\n", encoding="utf-8")
    return str(stack), str(mission)


def _json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text(encoding="utf-8"))


def test_local_cluster_runs_the_real_missions_of_two_scenes_and_merges_them(tmp_path: Path, capsys) -> None:
    stack, mission = _short_configs(tmp_path)
    runs, out, merged = tmp_path / "runs", tmp_path / "eval.json", tmp_path / "merged.json"
    rc = main(["eval", "cliff", "tree", "--seeds", "1", "--seed-start", "1", "--jobs", "2", "--detector", "oracle",
               "--camera-rate-hz", "5", "--config", stack, "--mission", mission, "--runs-dir", str(runs),
               "--no-record", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 1  # every run is refused in the plan phase: not a success
    assert "2 local workers" in text and "2/2 done, 2 failed, 0 running" in text, text
    doc = _json(out)
    assert doc["scenes"] == ["cliff", "tree"] and doc["n_runs"] == 2 and doc["successes"] == 0
    assert doc["versions"] == collect_versions()
    for scene in ("cliff", "tree"):
        s = doc["summaries"][scene]
        assert s["scenario"] == scene and s["seeds"] == [1] and s["n_runs"] == 1
        (run,) = s["runs"]
        assert run["failure"]["phase"] == "plan" and "out of wire reach" in run["failure"]["reason"], run["failure"]
        assert run["versions"] == collect_versions() and run["detector"] == "oracle"
        assert s["target_position_error_m"]["n"] >= 1 and s["target_position_error_m"]["max"] < 0.05  # truth-scored targets
        on_disk = _json(runs / scene / "seed_1" / "report.json")
        assert on_disk["targets"] == run["targets"] and (runs / scene / "seed_1" / "trace.npz").is_file()
    assert main(["eval-merge", str(runs), "--out", str(merged)]) == 0
    assert _json(merged) == doc


def test_a_killed_worker_is_one_error_run_and_the_evaluation_completes(tmp_path: Path) -> None:
    plan = plan_evaluation(["cliff"], 4, 0, ORACLE, tmp_path / "runs", collect_versions())
    with dask_client(2, None, 30.0) as client:
        envs = client.run(worker_threads)
        assert len(envs) == 2 and all(e == {**{v: "1" for v in THREAD_ENV_VARS}, "numba": "1"} for e in envs.values()), envs
        pids = set(client.run(os.getpid).values())
        assert len(pids) == 2 and os.getpid() not in pids
        done: list[int] = []
        doc = run_evaluation(plan, kill_seed_1, client=client, on_run=lambda spec, r: done.append(spec.seed))
    assert sorted(done) == [0, 1, 2, 3]
    assert doc["seeds"] == [0, 1, 2, 3] and doc["n_runs"] == 4 and doc["successes"] == 2
    (err,) = [f for f in doc["failures"] if f["phase"] == "error"]
    assert err["seed"] == 1 and err["reason"].startswith("KilledWorker"), err
    assert doc["failure_phases"] == {"tension": 1, "error": 1}
    assert os.getpid() not in {r.get("worker_pid") for r in doc["runs"]}  # the runs ran in the workers
    seed1 = tmp_path / "runs" / "cliff" / "seed_1"
    assert (seed1 / "error.json").is_file() and not (seed1 / "report.json").exists()
    assert all((tmp_path / "runs" / "cliff" / f"seed_{s}" / "report.json").is_file() for s in (0, 2, 3))


def test_resume_runs_only_what_is_missing(tmp_path: Path) -> None:
    runs, versions = tmp_path / "runs", collect_versions()
    calls: list[int] = []
    broken = {2}

    def counting(spec: RunSpec) -> dict[str, Any]:
        calls.append(spec.seed)
        if spec.seed in broken:
            raise RuntimeError("renderer lost")
        return fake_run(spec)

    first = run_evaluation(plan_evaluation(["cliff"], 3, 0, ORACLE, runs, versions), counting)
    broken.clear()
    assert calls == [0, 1, 2] and first["failures"][-1]["phase"] == "error"
    assert (runs / "cliff" / "seed_2" / "error.json").is_file()
    partial = fake_run(RunSpec(scene="cliff", scene_name="cliff", seed=0, detector="oracle"))
    write_summary({**partial, "interrupted": True}, runs / "cliff" / "seed_0" / "report.json")  # a Ctrl-C'd run
    before = (runs / "cliff" / "seed_1" / "report.json").read_bytes()
    plan = plan_evaluation(["cliff"], 4, 0, ORACLE, runs, versions)
    assert sorted(plan.done) == [("cliff", 1)] and [s.seed for s in plan.specs] == [0, 2, 3]
    calls.clear()
    second = run_evaluation(plan, counting)
    assert calls == [0, 2, 3]  # seed 1 was not run again; the error and the interrupted run were
    assert (runs / "cliff" / "seed_1" / "report.json").read_bytes() == before
    assert not (runs / "cliff" / "seed_2" / "error.json").exists() and (runs / "cliff" / "seed_2" / "report.json").is_file()
    assert second["seeds"] == [0, 1, 2, 3] and second["successes"] == 2 and second["failure_phases"] == {"tension": 2}
    calls.clear()
    assert run_evaluation(plan_evaluation(["cliff"], 4, 0, ORACLE, runs, versions), counting) == second and calls == []


def test_eval_merge_of_two_shards_equals_the_one_shot_summary(tmp_path: Path, capsys) -> None:
    versions = collect_versions()
    for scenes, expect_multi in ((["cliff"], False), (["cliff", "tree"], True)):
        tag = "-".join(scenes)
        shard_a, shard_b, whole = tmp_path / tag / "a", tmp_path / tag / "b", tmp_path / tag / "whole"
        run_evaluation(plan_evaluation(scenes, 3, 0, ORACLE, shard_a, versions), fake_run, versions=versions)
        run_evaluation(plan_evaluation(scenes, 2, 3, ORACLE, shard_b, versions), fake_run, versions=versions)
        one_shot = run_evaluation(plan_evaluation(scenes, 5, 0, ORACLE, whole, versions), fake_run, versions=versions)
        write_summary(one_shot, tmp_path / tag / "one_shot.json")
        assert main(["eval-merge", str(shard_b), str(shard_a), "--out", str(tmp_path / tag / "merged.json")]) == 0
        merged = _json(tmp_path / tag / "merged.json")
        assert merged == _json(tmp_path / tag / "one_shot.json")
        assert ("summaries" in merged) is expect_multi
        single = merged["summaries"]["cliff"] if expect_multi else merged
        assert single["seeds"] == [0, 1, 2, 3, 4] and single["successes"] == 3
        # the same statistics and goals as the summary code of a plain evaluation
        expect = json.loads(json.dumps(summarise_runs([fake_run(RunSpec("cliff", "cliff", s, detector="oracle"))
                                                      for s in range(5)])))
        got = {k: v for k, v in single.items() if k not in ("runs", "versions")}
        assert got["goals"] == expect["goals"] and got["target_position_error_m"] == expect["target_position_error_m"]
    capsys.readouterr()


def _refused(capsys, argv: list[str]) -> str:
    rc = main(argv)
    captured = capsys.readouterr()
    lines = [line for line in captured.out.splitlines() if line.strip()]
    assert rc == 2, captured.out
    assert len(lines) == 1 and "Traceback" not in captured.out + captured.err, captured.out
    return lines[0]


def test_bad_input_is_one_line_exit_2_and_nothing_is_written(tmp_path: Path, capsys) -> None:
    out = tmp_path / "eval.json"
    base = ["--detector", "oracle", "--jobs", "1", "--out", str(out)]
    line = _refused(capsys, ["eval", "cliff", "nowhere_scene", "--seeds", "1", *base])
    assert "SCENE 'nowhere_scene'" in line and "no scenario named" in line
    line = _refused(capsys, ["eval", "cliff", "--seeds", "0", *base])
    assert "--seeds" in line and "got 0" in line
    line = _refused(capsys, ["eval", "cliff", "--seeds", "1", "--seed-start", "-3", *base])
    assert "--seed-start" in line and "got -3" in line
    line = _refused(capsys, ["eval", "cliff", "--seeds", "2", "--link", "udp", *base[:2], "--jobs", "2", "--out", str(out)])
    assert "--link udp" in line and "--jobs 1" in line
    bad_stack = tmp_path / "bad_stack.yaml"
    bad_stack.write_text("wire_drive:\n  max_length_m: -3\n", encoding="utf-8")
    line = _refused(capsys, ["eval", "cliff", "--seeds", "1", "--config", str(bad_stack), *base])
    assert str(bad_stack) in line and "wire_drive.max_length_m" in line and "-3" in line
    with socket.socket() as s:  # a loopback port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    line = _refused(capsys, ["eval", "cliff", "--seeds", "1", "--cluster", f"tcp://127.0.0.1:{port}",
                             "--cluster-timeout", "1", *base])
    assert f"--cluster 'tcp://127.0.0.1:{port}'" in line and "no Dask scheduler answered within 1 s" in line

    versions = collect_versions()
    runs = tmp_path / "runs"
    run_evaluation(plan_evaluation(["cliff"], 2, 0, ORACLE, runs, versions), fake_run)
    report0 = runs / "cliff" / "seed_0" / "report.json"
    tree = {**_json(report0), "scenario": "tree"}
    write_summary(tree, report0)
    before = report0.read_bytes()
    line = _refused(capsys, ["eval", "cliff", "--seeds", "2", "--runs-dir", str(runs), *base])
    assert str(report0) in line and "field 'scenario' is 'tree'" in line and "'cliff'" in line
    old = {**tree, "scenario": "cliff", "versions": {**versions, "flyanchor": {"version": "0.0.9", "commit": None}}}
    write_summary(old, report0)
    before = report0.read_bytes()
    line = _refused(capsys, ["eval", "cliff", "--seeds", "2", "--runs-dir", str(runs), *base])
    assert str(report0) in line and "field 'versions.flyanchor.version' is '0.0.9'" in line
    assert report0.read_bytes() == before and not out.exists()
    # the same refusals when merging: another install's shard, a missing folder
    other = tmp_path / "other"
    run_evaluation(plan_evaluation(["cliff"], 1, 5, ORACLE, other, versions), fake_run)
    line = _refused(capsys, ["eval-merge", str(runs), str(other), "--out", str(out)])
    assert "field 'versions.flyanchor.version'" in line and "0.0.9" in line
    line = _refused(capsys, ["eval-merge", str(tmp_path / "absent"), "--out", str(out)])
    assert "absent" in line and "does not exist" in line
    assert not out.exists()
    (tmp_path / "empty").mkdir()
    with pytest.raises(EvalInputError, match="holds no"):
        collect_shards([tmp_path / "empty"])


def test_thread_pinning_sets_every_pool_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    import numba  # noqa: F401 - imported: its pool size is fixed, so pinning leaves NUMBA_NUM_THREADS alone

    for v in THREAD_ENV_VARS:
        monkeypatch.setenv(v, "7")
    got = pin_threads(1)
    assert got == {v: "1" for v in THREAD_ENV_VARS if v != "NUMBA_NUM_THREADS"}
    assert all(os.environ[v] == "1" for v in got) and os.environ["NUMBA_NUM_THREADS"] == "7"
    with pytest.raises(ValueError, match="threads"):
        pin_threads(0)
    with pytest.raises(ValueError, match="seed"):
        RunSpec("cliff", "cliff", -1)


def test_in_process_path_runs_real_missions_one_after_another(tmp_path: Path) -> None:
    stack, mission = _short_configs(tmp_path)
    template = RunSpec(scene="", scene_name="", seed=0, detector="oracle", camera_rate_hz=5.0, stack_config=stack,
                       mission_config=mission)
    doc = run_evaluation(plan_evaluation(["cliff"], 2, 1, template), jobs=1)  # run_mission_spec, here
    assert doc["seeds"] == [1, 2] and doc["failure_phases"] == {"plan": 2}, doc["failures"]
    assert all(r["versions"] == collect_versions() for r in doc["runs"])


def test_pinning_after_numba_started_its_threads_keeps_numba_working() -> None:
    import subprocess

    # numba fixes its pool at import and raises on its next config reload if NUMBA_NUM_THREADS changed
    code = ("import os, numba; os.environ.pop('NUMBA_NUM_THREADS', None); numba.set_num_threads(1); "
            "from flyanchor.mission.eval_parallel import pin_threads; pin_threads(1); "
            "from numba.core.config import reload_config; reload_config(); "
            "f = numba.njit(lambda x: x + 1); print(f(1), os.environ['OMP_NUM_THREADS'])")
    env = {k: v for k, v in os.environ.items() if k not in THREAD_ENV_VARS}
    out = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0 and out.stdout.split() == ["2", "1"], out.stderr


def test_cluster_address_sends_the_runs_to_that_scheduler(tmp_path: Path, capsys) -> None:
    import logging

    from distributed import LocalCluster

    stack, mission = _short_configs(tmp_path)
    out = tmp_path / "eval.json"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.ERROR) as cluster:
        rc = main(["eval", "cliff", "--seeds", "1", "--seed-start", "2", "--cluster", cluster.scheduler_address,
                   "--detector", "oracle", "--camera-rate-hz", "5", "--config", stack, "--mission", mission,
                   "--out", str(out)])
        prefixes = [str(k) for k in cluster.scheduler.task_prefixes]
    assert any(k.startswith("flyanchor-run") for k in prefixes), prefixes  # the run went through this scheduler
    text = capsys.readouterr().out
    assert rc == 1 and cluster.scheduler_address in text and "1/1 done" in text, text
    doc = _json(out)
    (run,) = doc["runs"]
    assert doc["seeds"] == [2] and run["failure"]["phase"] == "plan" and run["versions"] == collect_versions()


def test_versions_name_every_library_and_survive_without_git(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import numpy as np

    from flyanchor.mission.versions import LIBRARIES, git_commit, version_mismatch

    v = collect_versions()
    assert set(v) == {"python", "flyanchor", *LIBRARIES} and v["numpy"] == np.__version__
    assert v["python"] == ".".join(map(str, sys.version_info[:3])) and v["flyanchor"]["version"]
    commit = v["flyanchor"]["commit"]
    assert commit is None or (len(commit) == 40 and int(commit, 16) >= 0)
    assert git_commit(tmp_path) is None  # not a repository
    monkeypatch.setenv("PATH", str(tmp_path))  # no git on the path
    assert git_commit(Path(__file__).parent) is None and collect_versions()["flyanchor"]["commit"] is None
    assert version_mismatch(v, v) is None
    assert version_mismatch({**v, "scipy": "0.1"}, v) == ("versions.scipy", "0.1", v["scipy"])
    assert version_mismatch(None, v) == ("versions", None, v)


def test_progress_line_counts_runs_and_estimates_the_time_left() -> None:
    import io

    from rich.console import Console

    from flyanchor.mission.eval_progress import EvalProgress, format_duration

    assert format_duration(3725.4) == "1:02:05" and format_duration(None) == "?"
    ok = fake_run(RunSpec("cliff", "cliff", 0))
    failed = fake_run(RunSpec("cliff", "cliff", 1))
    buf = io.StringIO()
    with EvalProgress(Console(file=buf, width=100), "eval cliff", 4, resumed=1, slots=2) as p:
        assert p.eta_s() is None and "left ~?" in p.line() and p.running == 2
        p.finished("cliff", 0, ok)
        p.finished("cliff", 1, {**failed, "failure": {"phase": "error", "anchor": None, "reason": "KilledWorker: [x]"}})
        assert p.done == 3 and p.failed == 1 and p.errors == 1 and p.running == 1 and p.eta_s() is not None
    lines = buf.getvalue().splitlines()  # not a terminal: plain lines, one after each run
    assert lines[0].startswith("eval cliff: 1/4 done (1 resumed), 0 failed, 2 running")
    assert "cliff seed 1: failed error: KilledWorker: [x]" in lines[3]
    assert lines[-1].startswith("eval cliff: 3/4 done (1 resumed), 1 failed (1 errors), 1 running") and "left ~0:00:0" in lines[-1]
    tty = io.StringIO()
    with EvalProgress(Console(file=tty, width=100, force_terminal=True), "eval tree", 1) as p:
        p.finished("tree", 0, ok)
    assert "eval tree: 1/1 done, 0 failed, 0 running" in tty.getvalue() and "\x1b[" in tty.getvalue()  # redrawn in place
    with pytest.raises(ValueError, match="resumed"):
        EvalProgress(Console(file=io.StringIO()), "x", 2, resumed=3)
