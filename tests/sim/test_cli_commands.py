"""Every subcommand follows the same conventions: JSON-only stdout, checked outputs, help,
progress on stderr, rounded human lines, counts, deadline warnings."""

import argparse
import json
import re
import subprocess
import sys

import pytest

from ltv_mpc.solvers import available_backends
from sim import runner
from sim.cli import main, parser
from sim.cli.scenarios import builtin_descriptions, description
from sim.scenario import builtin_names

SHORT = ("name = 'short'\nduration = 0.3\n"
         "[[agent]]\nkind = 'quadcopter'\nposition = [1.0, 0.0, 2.0]\nweight = 1.0\n"
         "[[agent]]\nkind = 'boat'\nposition = [0.0, 0.0, 0.0]\nweight = 1.0\n")


@pytest.fixture
def short(tmp_path):
    path = tmp_path / "short.toml"
    path.write_text(SHORT)
    return path


# -- JSON on stdout, nothing else --------------------------------------------------------------

@pytest.mark.parametrize("solver", available_backends())
def test_simulate_json_to_stdout_parses_with_every_installed_solver(solver, short, tmp_path,
                                                                    capfd):
    out = tmp_path / "run"
    rc = main(["simulate", str(short), "--solver", solver, "--no-plots", "--out", str(out),
               "--json", "-"])
    captured = capfd.readouterr()
    assert rc == 0, captured.err
    summary = json.loads(captured.out)  # HiGHS's banner, progress and the result: on stderr
    assert summary["solver"] == solver and summary["steps"] == 3
    assert summary == json.loads((out / "summary.json").read_text())
    assert "short: no rendezvous; did not touch down" in captured.err


def test_campaign_json_to_stdout_parses(tmp_path, capfd):
    rc = main(["campaign", "--runs", "1", "--seed", "4", "--workers", "1", "--duration", "0.5",
               "--out", str(tmp_path / "c"), "--json", "-"])
    captured = capfd.readouterr()
    assert rc == 0, captured.err
    summary = json.loads(captured.out)
    assert summary["runs_done"] == 1 and summary["complete"] is True
    assert "campaign seed 4: 0/1 landed" in captured.err


def test_campaign_solver_flag_reaches_the_runs_and_a_bad_one_is_one_line(tmp_path, capfd):
    rc = main(["campaign", "--runs", "1", "--seed", "4", "--workers", "1", "--duration", "0.5",
               "--solver", "osqp", "--out", str(tmp_path / "c"), "--quiet"])
    assert rc == 0, capfd.readouterr().err
    store = json.loads((tmp_path / "c" / "store.json").read_text())
    assert store["config"]["solver"] == "osqp"
    capfd.readouterr()
    rc = main(["campaign", "--runs", "1", "--solver", "nosuch", "--out", str(tmp_path / "d")])
    err = capfd.readouterr().err.strip()
    assert rc == 2 and err.startswith("ltv-mpc: error: --solver: got 'nosuch'") and "\n" not in err
    rc = main(["campaign", "--runs", "1", "--max-groups", "9", "--out", str(tmp_path / "e")])
    err = capfd.readouterr().err.strip()
    assert rc == 2 and err == "ltv-mpc: error: --max-groups: got 9, expected an integer in [1, 8]"


def test_loss_sweep_json_to_stdout_parses_and_prints_counts(short, capfd):
    rc = main(["loss-sweep", str(short), "--losses", "0", "--seeds", "1", "--workers", "1",
               "--json", "-"])
    captured = capfd.readouterr()
    assert rc == 0, captured.err
    doc = json.loads(captured.out)
    assert [(t["loss"], t["resend"], t["runs"], t["landed"]) for t in doc["table"]] == [
        (0.0, "ack", 1, 0), (0.0, "none", 1, 0)]
    rows = [line for line in captured.err.splitlines() if line.startswith("| 0 |")]
    assert len(rows) == 2 and all("| 0/1 | 0/1 |" in r for r in rows)  # landed, rendezvous


def test_loss_sweep_without_json_prints_the_table_on_stdout(short, capfd):
    assert main(["loss-sweep", str(short), "--losses", "0", "--seeds", "1", "--workers", "1",
                 "--quiet"]) == 0
    captured = capfd.readouterr()
    assert "| loss | resend | landed | rendezvous |" in captured.out and captured.err == ""


def test_terminal_json_to_stdout_parses(capfd):
    assert main(["terminal", "--agent", "boat", "--points", "20", "--json", "-"]) == 0
    captured = capfd.readouterr()
    doc = json.loads(captured.out)
    assert doc["agents"][0]["kind"] == "boat" and "alpha_bar = " in captured.err


def test_scenarios_json_to_stdout_parses(capfd):
    assert main(["scenarios", "--json", "-"]) == 0
    captured = capfd.readouterr()
    names = [e["name"] for e in json.loads(captured.out)["scenarios"]]
    assert names == list(builtin_names()) and "nominal" in captured.err


# -- output locations checked before any work --------------------------------------------------

def _no_work(argv):
    """Run ``main(argv)`` in a fresh interpreter: exit code, stderr, seconds, and whether the
    library (ltv_mpc) was imported at all."""
    code = ("import json, sys, time\nfrom sim.cli import main\nt0 = time.perf_counter()\n"
            f"rc = main({argv!r})\n"
            "print(json.dumps([rc, time.perf_counter() - t0, 'ltv_mpc' in sys.modules]))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, check=False)
    rc, elapsed, imported = json.loads(proc.stdout)
    return rc, proc.stderr, elapsed, imported


@pytest.mark.parametrize(("argv", "needle"), [
    (["simulate", "nominal", "--out", "{f}/run"], "under the file"),
    (["simulate", "nominal", "--json", "{d}/missing/s.json"], "does not exist"),
    (["simulate", "nominal", "--out", "{full}"], "not empty"),
    (["campaign", "--runs", "1", "--out", "{full}"], "not empty"),
    (["campaign", "--runs", "1", "--out", "{f}"], "is a file"),
    (["loss-sweep", "--json", "{d}/missing/s.json"], "does not exist"),
    (["scenarios", "--json", "{d}"], "is a directory"),
    (["terminal", "--json", "{d}/missing/s.json"], "does not exist"),
])
def test_bad_output_locations_are_one_line_exit_2_before_any_work(argv, needle, tmp_path):
    (tmp_path / "file").write_text("x")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "summary.json").write_text("{}")
    argv = [a.format(f=tmp_path / "file", d=tmp_path, full=tmp_path / "full") for a in argv]
    rc, err, elapsed, imported = _no_work(argv)
    assert rc == 2 and needle in err
    assert err.startswith("ltv-mpc") and err.count("\n") == 1 and "Traceback" not in err
    if argv[0] != "terminal":  # its package is imported to parse its options
        assert not imported  # no scenario loaded, nothing compiled
    assert elapsed < 1.0
    assert (tmp_path / "full" / "summary.json").read_text() == "{}"


def test_force_replaces_our_files_and_keeps_the_others(short, tmp_path, capfd):
    out = tmp_path / "run"
    out.mkdir()
    (out / "topview.png").write_text("old plot")
    (out / "notes.txt").write_text("mine")
    assert main(["simulate", str(short), "--no-plots", "--out", str(out), "--quiet"]) == 2
    assert "--force" in capfd.readouterr().err
    assert main(["simulate", str(short), "--no-plots", "--out", str(out), "--quiet",
                 "--force"]) == 0
    names = {p.name for p in out.iterdir()}
    assert "topview.png" not in names and "notes.txt" in names and "summary.json" in names


def test_json_file_inside_the_new_out_dir_is_accepted(short, tmp_path, capfd):
    out = tmp_path / "new"
    assert main(["simulate", str(short), "--no-plots", "--out", str(out), "--quiet",
                 "--json", str(out / "copy.json")]) == 0
    assert json.loads((out / "copy.json").read_text())["steps"] == 3


# -- help, version, scenario list --------------------------------------------------------------

def _options(p):
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, subparser in action.choices.items():
                yield from ((f"{name} {o}", h) for o, h in _options(subparser))
        elif action.dest != "help":
            yield "/".join(action.option_strings) or action.dest, action.help


def test_every_option_has_help_text():
    from terminal_sets.report import build_parser

    options = [*_options(parser()), *_options(build_parser())]
    assert len(options) > 30
    assert [name for name, text in options if not text] == []
    assert "loss-sweep --workers" in dict(options)


def test_version(capsys):
    assert main(["--version"]) == 0
    assert re.fullmatch(r"ltv-mpc \d+\.\d+\.\d+\S*\n", capsys.readouterr().out)


def test_scenarios_lists_each_builtin_with_its_description(capsys):
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == list(builtin_names())
    entries = {e["name"]: e["description"] for e in builtin_descriptions()}
    assert entries["nominal"].startswith("The paper's nominal case")
    assert all(len(line.split(maxsplit=1)) == 2 for line in lines)


def test_description_prefers_the_key_then_the_leading_comment():
    assert description('# a comment\ndescription = "the key"\nname = "x"\n') == "the key"
    assert description('\n#  first line\n# second\nname = "x"\n') == "first line"
    assert description('name = "x"\n# later comment\n') == ""


# -- progress, rounding, deadline --------------------------------------------------------------

def test_simulate_progress_is_on_stderr_and_quiet_silences_it(short, tmp_path, capfd):
    assert main(["simulate", str(short), "--no-plots", "--out", str(tmp_path / "a")]) == 0
    captured = capfd.readouterr()
    assert "short: setting up the controllers" in captured.err
    assert "short: 3/3 steps" in captured.err
    assert captured.out.startswith("short: no rendezvous; did not touch down;")
    assert main(["simulate", str(short), "--no-plots", "--out", str(tmp_path / "b"),
                 "--quiet"]) == 0
    captured = capfd.readouterr()
    assert captured.err == "" and captured.out.count("\n") == 1


def test_campaign_progress_is_a_line_per_run_on_stderr_off_a_terminal(tmp_path, capfd):
    """Captured, stderr is no terminal: one line per finished run, no bar's carriage returns
    (a log keeps every line); ``--quiet`` silences it."""
    assert main(["campaign", "--runs", "2", "--workers", "1", "--duration", "0.3",
                 "--executor", "serial", "--out", str(tmp_path / "c")]) == 0
    captured = capfd.readouterr()
    assert "campaign: 1/2 runs\ncampaign: 2/2 runs\n" in captured.err
    assert "\r" not in captured.err and "2/2" not in captured.out
    assert main(["campaign", "--runs", "2", "--workers", "1", "--duration", "0.3",
                 "--executor", "serial", "--quiet", "--out", str(tmp_path / "q")]) == 0
    assert "2/2 [" not in capfd.readouterr().err


def test_human_summary_line_is_rounded_and_says_missing_values_in_words(tmp_path):
    from sim.cli.simulate import summary_line

    base = {"scenario": "s", "messages_sent": 3, "messages_periodic": 60}
    landed = summary_line({**base, "rendezvous": True, "rendezvous_time": 3.3000000000000003,
                           "touchdown": True, "landed": True, "touchdown_time": 3.5,
                           "landing_offset_xy": 0.045196757676160916}, tmp_path)
    assert landed.startswith("s: rendezvous at 3.3 s; landed at 3.5 s, 4.5 cm from the "
                             "platform centre; 3 messages (periodic baseline 60)")
    off = summary_line({**base, "rendezvous": False, "rendezvous_time": None,
                        "touchdown": True, "landed": False, "touchdown_time": 0.7,
                        "landing_offset_xy": 1.234}, tmp_path)
    assert "no rendezvous; touched down off the platform at 0.7 s, 1.23 m" in off
    none = summary_line({**base, "rendezvous": False, "rendezvous_time": None,
                         "touchdown": False, "landed": False, "touchdown_time": None,
                         "landing_offset_xy": None}, tmp_path)
    assert "no rendezvous; did not touch down" in none
    assert "None" not in landed + off + none


def test_slow_steps_are_counted_and_warned_about(short, tmp_path, capfd, monkeypatch):
    real = runner._agents_step

    def slow_quadcopter(*args):
        sent, reports, inputs = real(*args)
        reports[0].timing["agent"] = 150.0  # ms, against dt = 100 ms
        return sent, reports, inputs

    monkeypatch.setattr(runner, "_agents_step", slow_quadcopter)
    out = tmp_path / "run"
    assert main(["simulate", str(short), "--no-plots", "--out", str(out), "--quiet"]) == 0
    err = capfd.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    quad, boat = summary["agents"]
    assert quad["deadline_misses"] == 2 and boat["deadline_misses"] == 0  # steps after the 1st
    assert err.count("\n") == 1
    assert err.startswith("warning: agent 0 (quadcopter): median step 150 ms exceeds the "
                          "sampling period dt = 100 ms (2 of 2 steps missed the deadline")


def test_a_run_without_steps_is_refused_before_it_starts(tmp_path, capfd):
    """A duration shorter than dt would be a run of zero steps: one line, exit 2, no folder."""
    path = tmp_path / "empty.toml"
    path.write_text(SHORT.replace("duration = 0.3", "duration = 0.04"))
    rc = main(["simulate", str(path), "--out", str(tmp_path / "run"), "--quiet", "--json", "-"])
    captured = capfd.readouterr()
    assert rc == 2 and captured.out == ""
    assert captured.err.count("\n") == 1 and "duration" in captured.err
    assert not (tmp_path / "run" / "summary.json").exists()


@pytest.mark.parametrize(("endpoint", "problem"), [
    ("foo", "not of the form <protocol>/<address>"),
    ("tcp/foo", "no <host>:<port> address"),
    ("tcp/host:99999", "port '99999' not in 1..65535"),
    ("xyz/a:1", "unknown protocol 'xyz'"),
])
def test_fly_connect_not_an_endpoint_is_one_line_exit_2_before_any_work(endpoint, problem,
                                                                         tmp_path):
    """zenoh's own check is a traceback (``foo``) or none at all (``tcp/foo`` opens and never
    connects): the flag is checked when parsed, nothing is written, no process started."""
    out = tmp_path / "run"
    rc, err, elapsed, imported = _no_work(["fly", "nominal", "--connect", endpoint,
                                           "--out", str(out)])
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"ltv-mpc: error: argument --connect: got {endpoint!r} ({problem}), "
                          "expected an endpoint <protocol>/<host>:<port> such as tcp/"), err
    assert not imported and elapsed < 1.0
    assert not out.exists()


def test_fly_connect_accepts_the_endpoints_zenoh_opens():
    p = parser()
    good = ["tcp/192.168.1.5:7447", "tcp/localhost:7447", "udp/[::1]:7447", "tls/router.lan:1",
            "quic/10.0.0.1:7447?iface=eth0", "ws/host:80#x=1", "unixsock-stream//tmp/zenoh.sock"]
    args = p.parse_args(["fly", "nominal", *[f"--connect={e}" for e in good]])
    assert args.connect == good


def test_fly_says_a_missing_theta_latency_in_words():
    """No θ message arrived (a run without renegotiation): words, not ``nan / nan / nan``."""
    from sim.cli.fly import _latency

    nan = float("nan")
    assert _latency({"median": nan, "p99": nan, "max": nan}) == "no theta message received"
    assert _latency({"median": None, "p99": None, "max": None}) == "no theta message received"
    assert _latency({"median": 0.5, "p99": 1.0, "max": 2.25}) == (
        "theta latency 0.50 / 1.00 / 2.25 ms median / p99 / max")
