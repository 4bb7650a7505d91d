"""The README's quick start is what CI runs: exactly two commands, kept true."""

import re


def quick_start_commands(readme: str) -> list[str]:
    section = readme.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return [block.strip() for block in re.findall(r"```sh\n(.*?)```", section, re.S)]


def test_quick_start_has_two_commands_and_ci_runs_the_test_one(project_root):
    commands = quick_start_commands((project_root / "README.md").read_text())
    assert len(commands) == 2 and all("\n" not in c for c in commands)
    main_job, tests = commands
    assert "gaitcast " in main_job and "pytest" in tests
    ci = (project_root / ".ci" / "run").read_text()
    assert f'"{tests}"' in ci, "the README's test command must appear verbatim in .ci/run"
    assert f'"{main_job}"' in ci, "CI must run the README's main job too"
