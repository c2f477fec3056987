"""The README's Python quickstart is itself a test: extract the block and run it."""

from __future__ import annotations

import re
import subprocess
import sys

from conftest import REPO_ROOT


def _quickstart() -> str:
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Python quickstart", 1)[1]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match, "README has no python block under 'Python quickstart'"
    return match.group(1)


def test_readme_quickstart_runs(tmp_path):
    script = tmp_path / "quickstart.py"
    script.write_text(_quickstart(), encoding="utf-8")
    out = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert lines[0] == "(360, 2, 512) int16"
    assert "(512, 512)" in lines[-1]


def test_readme_names_every_cli_command():
    from k2pi.cli import COMMANDS

    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    for name in COMMANDS:
        assert f"`k2pi {name}" in text, f"README's CLI table lacks k2pi {name}"
