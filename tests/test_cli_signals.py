"""SIGTERM stops ``flyanchor run`` as Ctrl-C does: exit 143, the report written, the recording readable."""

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

pytestmark = pytest.mark.slow  # whole missions, real UDP links or long simulations: `make test-fast` skips them


def test_sigterm_mid_run_writes_the_report_and_leaves_a_readable_recording(tmp_path: Path) -> None:
    out = tmp_path / "run"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen([sys.executable, "-m", "flyanchor.cli", "run", "cliff", "--detector", "oracle",
                             "--camera-rate-hz", "5", "--no-figures", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    try:
        deadline = time.monotonic() + 120.0
        while not (out / "recording.mcap").exists():  # the mission has started (the recorder is open)
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            assert time.monotonic() < deadline, "the run did not start within 120 s"
            time.sleep(0.2)
        time.sleep(3.0)  # a few simulated seconds into the scan
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=120.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 143, proc.stderr.read().decode() if proc.stderr else ""
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert report["interrupted"] is True and report["success"] is False
    assert report["failure"]["reason"] == "interrupted (SIGTERM)"
    with open(out / "recording.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None  # closed properly: the summary section is there
        topics = {channel.topic for _, channel, _ in reader.iter_messages()}
    assert "/camera/rgb" in topics
    with np.load(out / "trace.npz") as trace:
        assert len(trace.files) > 0
