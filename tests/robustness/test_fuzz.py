"""Seeded fuzzing of scenario files: every mutation is a scenario or a clean one-line error.

A few hundred mutations of the built-ins (dropped keys and tables, wrong types, strings for
numbers, NaN / inf / huge / negative values, wrong lengths, unknown keys, deep nesting, bad
encodings) are all loaded in-process through :func:`sim.scenario.load_scenario`, which must
return a scenario (that round-trips through TOML) or raise an :class:`ltv_mpc.LtvMpcError`
whose message is one line, starts with the file and stays short. The command line then runs a
small seeded sample in subprocesses under a time and memory limit: exit 0 with a complete
summary, or exit 2 with one line on stderr.
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import re
import subprocess
import sys
from pathlib import Path

import pytest

from ltv_mpc import LtvMpcError
from sim.channel import NetworkConfig
from sim.cli import main
from sim.scenario import GustSpec, builtin, builtin_names, dumps, load_scenario, loads
from sim.scenario.schema import MAX_FILE_BYTES

SEED = 20261215
MUTATIONS = 300
CLI_ACCEPTED = 2  # accepted mutations run through the real command line (each compiles)
MEMORY_LIMIT = 4 << 30  # bytes of address space for a CLI run
TIME_LIMIT = 240  # seconds of CPU (and of wall clock) for a CLI run
LONGEST_MESSAGE = 300

POOL = ["nan", "inf", "-inf", "+inf", "1e300", "-1e300", "1e-300", "0", "0.0", "-0.0", "-1",
        "-0.5", "1", "3", "2.5", "1000000000", "9223372036854775807",
        "1000000000000000000000000000000", '"0.1"', '"quadcopter"', '""', "true", "false",
        "[]", "[1.0]", "[nan, 0.0, 0.0]", "[1, 2, 3, 4, 5, 6, 7, 8, 9, 10]", '["a", "b", "c"]',
        "{}", "{ a = 1 }", '"' + "x" * 5000 + '"', "1979-05-27T07:32:00Z", "0x10", "1e6",
        "-1e6", "1e-9", "20.0", "100.0", "0.001", "[[1.0], [2.0]]"]
_ASSIGNMENT = re.compile(r"^(\s*[A-Za-z_][A-Za-z0-9_-]*\s*=\s*)(.+)$")
_NUMBER = re.compile(r"-?\d+(\.\d+)?(e-?\d+)?")


def _bases() -> list[str]:
    """The built-ins, shortened to 1 s, one with every optional table, one with params."""
    texts = [dumps(builtin(name).replace(duration=1.0)) for name in builtin_names()]
    full = builtin("nominal").replace(
        duration=1.0, gusts=(GustSpec(agent=1, start=0.0, stop=1.0, std=(0.5, 0.5, 0.0)),),
        network=NetworkConfig(delay_steps=1, loss=0.1, resend="ack"))
    texts.append(dumps(full) + "\n[faults]\nevery = 5\nseed = 1\nmode = \"failed\"\n")
    nominal = builtin("nominal")
    quad = dataclasses.replace(nominal.agents[0], params={"v_max": 15.0, "dx": 0.2})
    boat = dataclasses.replace(nominal.agents[1], params={"tau_x_max": 1.5})
    texts.append(dumps(nominal.replace(duration=1.0, agents=(quad, boat))))
    return texts


def _mutate(rng: random.Random, text: str) -> bytes:
    lines = text.splitlines()
    assignments = [i for i, line in enumerate(lines) if _ASSIGNMENT.match(line)]
    i = rng.choice(assignments)
    head, value = _ASSIGNMENT.match(lines[i]).groups()  # type: ignore[union-attr]
    op = rng.randrange(13)
    if op == 0:  # dropped key
        del lines[i]
    elif op in (1, 2, 3):  # wrong type or out-of-range value
        lines[i] = head + rng.choice(POOL)
    elif op == 4:  # string for a number
        lines[i] = head + json.dumps(value)
    elif op == 5 and value.startswith("["):  # wrong length
        items = value.strip("[]").split(",")
        items = items[:-1] if rng.random() < 0.5 else [*items, items[-1]]
        lines[i] = head + "[" + ",".join(items) + "]"
    elif op == 6:  # unknown key
        lines.insert(i + 1, rng.choice(["colour = 1", "speed = 3.0", '"we ird" = 1', "Dt = 0.1"]))
    elif op == 7 and _NUMBER.fullmatch(value):  # scaled or negated number
        factor = rng.choice([-1.0, 1e6, 1e-6, 1e12, 10.0, 0.5, 1.05])
        lines[i] = head + repr(float(value) * factor)
    elif op == 8:  # dropped or duplicated table
        starts = [j for j, line in enumerate(lines) if line.startswith("[")]
        if starts:
            j = rng.choice(starts)
            end = next((k for k in range(j + 1, len(lines)) if lines[k].startswith("[")),
                       len(lines))
            block = lines[j:end]
            lines[j:end] = block * 2 if rng.random() < 0.5 else []
    elif op == 9:  # deep nesting
        depth = rng.choice([3, 50, 600, 100_000])
        lines[i] = head + "[" * depth + "]" * depth
    elif op == 10:  # syntax noise
        line = lines[i]
        k = rng.randrange(len(line))
        lines[i] = line[:k] + rng.choice(["", "=", "[", '"', "\\", "\x00"]) + line[k + 1:]
    elif op == 11:  # bad encoding
        data = "\n".join(lines).replace("#", "# é", 1) + "\n"
        return rng.choice([data.encode("utf-16"), data.encode("latin-1"),
                           b"\xff\xfe" + data.encode(), data.encode()[:40] + b"\x80\x81"
                           + data.encode()[40:]])
    else:  # a value of another key, moved here
        other = _ASSIGNMENT.match(lines[rng.choice(assignments)])
        lines[i] = head + other.group(2)  # type: ignore[union-attr]
    return ("\n".join(lines) + "\n").encode()


def _mutations() -> list[bytes]:
    rng = random.Random(SEED)
    bases = _bases()
    return [_mutate(rng, rng.choice(bases)) for _ in range(MUTATIONS)]


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    """Each mutation's file and its outcome: a Scenario or the error message."""
    folder = tmp_path_factory.mktemp("fuzz")
    results = []
    for n, data in enumerate(_mutations()):
        path = folder / f"m{n:03d}.toml"
        path.write_bytes(data)
        try:
            outcome: object = load_scenario(path)
        except LtvMpcError as exc:
            outcome = str(exc)
        results.append((path, outcome))
    return results


def test_every_mutation_is_a_scenario_or_a_one_line_error_naming_the_file(outcomes):
    accepted = [o for _, o in outcomes if not isinstance(o, str)]
    rejected = [(p, o) for p, o in outcomes if isinstance(o, str)]
    for path, message in rejected:
        assert "\n" not in message and "\r" not in message, message
        assert message.startswith(f"{path}: "), message
        assert len(message) <= LONGEST_MESSAGE, message
        assert "Traceback" not in message
    for scenario in accepted:  # what is accepted is a valid scenario that round-trips
        assert loads(dumps(scenario)) == scenario
    # the mutations exercise both outcomes (not a vacuous pass)
    assert len(rejected) > MUTATIONS // 2 and len(accepted) >= 10


def test_rejected_mutations_exit_2_with_one_line_from_the_cli(outcomes, tmp_path, capsys):
    rejected = [p for p, o in outcomes if isinstance(o, str)]
    for path in random.Random(SEED).sample(rejected, 20):
        assert main(["simulate", str(path), "--no-plots", "--out", str(tmp_path / path.stem)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("ltv-mpc: error: ") and err.count("\n") == 1, err


def _limits() -> None:  # runs in the child, before exec
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    resource.setrlimit(resource.RLIMIT_CPU, (TIME_LIMIT, TIME_LIMIT))


def _cli(path: Path, out: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    code = "import sys; from sim.cli import main; sys.exit(main())"
    return subprocess.run([sys.executable, "-c", code, "simulate", str(path), "--no-plots",
                           "--out", str(out)], capture_output=True, text=True, env=env,
                          timeout=TIME_LIMIT, preexec_fn=_limits, check=False)


def test_a_sample_runs_through_the_cli_within_time_and_memory_limits(outcomes, tmp_path):
    rng = random.Random(SEED)
    accepted = [(p, o) for p, o in outcomes if not isinstance(o, str)]
    rejected = [(p, o) for p, o in outcomes if isinstance(o, str)]
    sample = [*rng.sample(accepted, CLI_ACCEPTED), rng.choice(rejected)]
    for path, outcome in sample:
        out = tmp_path / path.stem
        proc = _cli(path, out)
        if isinstance(outcome, str):
            assert proc.returncode == 2, proc.stderr[-2000:]
            assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("ltv-mpc: error: ")
            continue
        assert proc.returncode == 0, proc.stderr[-2000:]
        summary = json.loads((out / "summary.json").read_text())
        assert summary["complete"] is True and summary["scenario"] == outcome.name
        assert summary["steps"] == outcome.steps or summary["touchdown"]
        assert outcome.name in proc.stdout


def test_the_file_limit_and_deep_nesting_are_refused_before_parsing(tmp_path):
    big = tmp_path / "big.toml"
    big.write_bytes(b"# " + b"x" * MAX_FILE_BYTES + b"\n")
    with pytest.raises(LtvMpcError, match=r"big\.toml: a file of 1,048,579 bytes"):
        load_scenario(big)
    with pytest.raises(LtvMpcError, match="nested too deeply"):
        loads("x = " + "[" * 100_000 + "]" * 100_000)
