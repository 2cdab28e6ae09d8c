"""Bad command-line input: one line naming the option or file and its value, exit code 2, nothing run."""

from __future__ import annotations

from pathlib import Path

import pytest

from flyanchor.cli import main


@pytest.fixture()
def non_utf8(tmp_path: Path) -> Path:
    path = tmp_path / "latin1.yaml"
    path.write_bytes(b"pid:\n  kp: \xff\xfe\n")
    return path


@pytest.mark.parametrize("argv, expected", [
    (["run", "cliff", "--seed", "-1"], ["--seed", "-1"]),
    (["run", "cliff", "--camera-rate-hz", "nan"], ["--camera-rate-hz", "nan"]),
    (["run", "cliff", "--camera-rate-hz", "0"], ["--camera-rate-hz", "0"]),
    (["run", "cliff", "--record-state-hz", "-5"], ["--record-state-hz", "-5"]),
    (["eval", "cliff", "--camera-rate-hz", "inf"], ["--camera-rate-hz", "inf"]),
    (["eval", "cliff", "--seeds", "0"], ["--seeds", "0"]),
])
def test_bad_numbers_are_one_line_and_exit_2(argv: list[str], expected: list[str], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    out_dir = tmp_path / "out"
    flag = "--out" if argv[0] == "run" else "--runs-dir"
    assert main([*argv, flag, str(out_dir)]) == 2
    text = capsys.readouterr().out.strip()
    assert text.count("\n") == 0 and "Traceback" not in text
    assert all(e in text for e in expected), text
    assert not out_dir.exists()


@pytest.mark.parametrize("command", [["config-check"], ["run", "cliff", "--config"], ["run", "cliff", "--mission"]])
def test_a_config_file_that_is_not_utf8_is_named_in_one_line(command: list[str], non_utf8: Path, tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    argv = [*command, str(non_utf8)] + (["--out", str(tmp_path / "out")] if command[0] == "run" else [])
    assert main(argv) == 2
    text = capsys.readouterr().out.strip()
    assert text.count("\n") == 0 and "Traceback" not in text
    assert str(non_utf8) in text and "UTF-8" in text
    assert not (tmp_path / "out").exists()


def test_run_into_a_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "report"
    target.write_text("not a folder", encoding="utf-8")
    assert main(["run", "cliff", "--out", str(target)]) == 2
    text = capsys.readouterr().out.strip()
    assert text.count("\n") == 0 and str(target) in text and "not a folder" in text
