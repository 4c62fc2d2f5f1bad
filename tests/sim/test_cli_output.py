"""The command line's shared conventions (sim.cli.output): output checks, stdout, rounding."""

import os
import sys

import pytest

from sim.cli.output import (
    Output,
    OutputError,
    Progress,
    check_json_path,
    count,
    distance,
    milliseconds,
    prepare_out_dir,
    seconds,
)


def test_json_path_in_a_missing_directory_is_refused(tmp_path):
    with pytest.raises(OutputError, match="does not exist"):
        check_json_path(str(tmp_path / "missing" / "s.json"))


def test_json_path_that_is_a_directory_is_refused(tmp_path):
    with pytest.raises(OutputError, match="is a directory"):
        check_json_path(str(tmp_path))


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere")
def test_unwritable_json_path_is_refused(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(OutputError, match="not writable"):
            check_json_path(str(locked / "s.json"))
    finally:
        locked.chmod(0o700)


def test_json_path_passes_for_stdout_an_existing_dir_or_the_out_dir_to_create(tmp_path):
    check_json_path("-")
    check_json_path(None)
    check_json_path(str(tmp_path / "s.json"))
    check_json_path(str(tmp_path / "new" / "s.json"), created=[tmp_path / "new"])


def test_out_under_a_file_is_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="under the file"):
        prepare_out_dir(tmp_path / "f" / "run", force=True, own_files=())
    with pytest.raises(OutputError, match="is a file"):
        prepare_out_dir(tmp_path / "f", force=True, own_files=())


def test_non_empty_out_is_refused_without_force(tmp_path):
    (tmp_path / "summary.json").write_text("{}")
    with pytest.raises(OutputError, match="--force"):
        prepare_out_dir(tmp_path, force=False, own_files=("summary.json",))
    assert (tmp_path / "summary.json").exists()
    prepare_out_dir(tmp_path / "new", force=False, own_files=())  # missing: fine
    (tmp_path / "empty").mkdir()
    prepare_out_dir(tmp_path / "empty", force=False, own_files=())


def test_force_removes_only_our_own_files(tmp_path):
    for name in ("summary.json", "topview.png", "notes.txt"):
        (tmp_path / name).write_text("old")
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "scenarios" / "run-0000.toml").write_text("old")
    prepare_out_dir(tmp_path, force=True, own_files=("summary.json", "topview.png"),
                    own_globs=("scenarios/run-*.toml",))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_working_sends_descriptor_1_to_stderr_while_json_goes_to_stdout(capfd):
    io = Output("-")
    with io.working():
        os.write(1, b"C banner\n")  # what a solver library prints from C
        print("python print")
        io.say("human line")
    io.write_json({"a": 0.1 + 0.2})
    captured = capfd.readouterr()
    assert captured.out == '{\n  "a": 0.30000000000000004\n}\n'  # full precision
    assert "C banner" in captured.err and "python print" in captured.err
    assert "human line" in captured.err


def test_without_json_on_stdout_nothing_is_redirected(capfd):
    io = Output(None)
    with io.working():
        os.write(1, b"banner\n")
        io.say("result")
    captured = capfd.readouterr()
    assert captured.out == "banner\nresult\n" and captured.err == ""


def test_progress_goes_to_stderr_and_quiet_silences_it(capsys, monkeypatch):
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False)
    p = Progress("campaign", unit="run", every_unit=True)
    p.phase("3 runs")
    for done in (1, 2, 3):
        p.update(done, 3, f"run {done - 1} landed")
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.splitlines() == ["campaign: 3 runs", "campaign: 1/3 runs: run 0 landed",
                                         "campaign: 2/3 runs: run 1 landed",
                                         "campaign: 3/3 runs: run 2 landed"]
    quiet = Output(None, quiet=True).progress("x", unit="run", every_unit=True)
    quiet.phase("set-up")
    quiet.update(1, 1)
    assert capsys.readouterr().err == ""


def test_step_progress_is_throttled_but_ends_with_the_total(capsys, monkeypatch):
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False)
    p = Progress("nominal", unit="step", every_unit=False)
    for done in range(1, 301):
        p.update(done, 300)
    lines = capsys.readouterr().err.splitlines()
    assert lines[-1] == "nominal: 300/300 steps" and len(lines) < 10


@pytest.mark.parametrize(("value", "text"), [
    (0.045196757676160916, "4.5 cm"), (0.005266577894659455, "5.3 mm"), (2.345, "2.35 m"),
    (0.0, "0.0 mm")])
def test_distances_are_rounded_with_their_unit(value, text):
    assert distance(value, "none") == text


@pytest.mark.parametrize(("value", "text"), [
    (3.3, "3.3 s"), (3.3000000000000003, "3.3 s"), (0.25, "0.25 s"), (12.0, "12.0 s")])
def test_times_have_one_or_two_decimals(value, text):
    assert seconds(value, "none") == text


def test_missing_values_are_words_and_counts_are_counts():
    assert seconds(None, "no rendezvous") == "no rendezvous"
    assert distance(None, "did not touch down") == "did not touch down"
    assert count(5, 5, "landed") == "5/5 landed"
    assert milliseconds(3.21) == "3.2 ms" and milliseconds(330.4) == "330 ms"
    assert milliseconds(float("nan")) == "n/a"
