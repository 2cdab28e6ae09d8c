"""SIGINT and SIGTERM (``flyanchor.interrupts``): noted, then raised where the program can stop cleanly.

A simulated mission stopped by either signal exits 130 / 143 and leaves a readable report (failure
reason "interrupted (SIG…)"), recording and trace. Truth: the files themselves, read back by
independent readers (json, the ``mcap`` package, numpy).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from flyanchor.interrupts import DeferredInterrupts, Interrupted, raising_interrupts


def test_a_signal_inside_the_block_waits_for_the_check() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Interrupted) as info, DeferredInterrupts() as interrupts:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)  # the handler has run: noted, nothing raised
        assert interrupts.pending == signal.SIGTERM
        interrupts.check()
    assert info.value.signum == signal.SIGTERM and info.value.exit_code == 143
    assert str(info.value) == "interrupted (SIGTERM)"
    assert isinstance(info.value, KeyboardInterrupt)  # stops wherever Ctrl-C stops
    assert signal.getsignal(signal.SIGTERM) is before  # the previous handler is back


def test_a_second_signal_raises_at_once_and_a_pending_one_at_exit() -> None:
    with pytest.raises(Interrupted) as info, DeferredInterrupts():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.01)
        os.kill(os.getpid(), signal.SIGINT)  # asked twice: raised here, not at a check
        time.sleep(1.0)
        pytest.fail("the second signal did not raise")
    assert info.value.exit_code == 130
    with pytest.raises(Interrupted), DeferredInterrupts() as interrupts:  # noted, never checked: raised at the end
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)
    assert interrupts.pending is None


def test_sigterm_raises_where_it_arrives_outside_a_deferred_block() -> None:
    with pytest.raises(Interrupted) as info, raising_interrupts():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1.0)
    assert info.value.exit_code == 143


def _mission(out: Path) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-c", "import sys; from flyanchor.cli import main; sys.exit(main())", "run", "cliff",
           "--detector", "oracle", "--camera-rate-hz", "10", "--no-figures", "--out", str(out)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env={**os.environ, "MUJOCO_GL": "egl"})


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_an_interrupted_mission_leaves_a_readable_report_recording_and_trace(tmp_path: Path,
                                                                               sig: signal.Signals) -> None:
    proc = _mission(tmp_path)
    try:
        t0 = time.monotonic()
        mcap_path = tmp_path / "recording.mcap"
        # the mission is running once its recording has grown (frames written)
        while not (mcap_path.exists() and mcap_path.stat().st_size > 200_000):
            assert proc.poll() is None, proc.stdout.read().decode() if proc.stdout else ""
            assert time.monotonic() - t0 < 240.0, "the mission did not start"
            time.sleep(0.2)
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + int(sig), out.decode()
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["interrupted"] is True and report["success"] is False
    assert report["failure"]["reason"] == f"interrupted ({sig.name})"
    assert report["sim_time_s"] > 0.0
    with open(mcap_path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "the recording was not finished"
        n = sum(1 for _ in reader.iter_messages())
    assert n == sum(summary.statistics.channel_message_counts.values()) > 0
    with np.load(tmp_path / "trace.npz") as trace:
        assert len(trace.files) > 0


def test_an_interrupted_demo_writes_its_report(tmp_path: Path) -> None:
    import threading

    from flyanchor.cli import main

    timer = threading.Timer(2.0, os.kill, (os.getpid(), signal.SIGTERM))
    timer.start()
    try:
        code = main(["demo", "--out", str(tmp_path)])
    finally:
        timer.cancel()
    assert code == 143
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["interrupted"] is True and report["success"] is False
    assert report["failure"]["reason"] == "interrupted (SIGTERM)"
