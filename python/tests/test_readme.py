"""The README's Python quick start runs as written."""

from __future__ import annotations

import pathlib

README = pathlib.Path(__file__).resolve().parents[2] / "README.md"


def test_readme_python_quick_start(tmp_path, monkeypatch):
    text = README.read_text(encoding="utf-8")
    code = text.split("## Python", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    monkeypatch.chdir(tmp_path)  # it writes q.json
    exec(compile(code, "README.md", "exec"), {})
    assert (tmp_path / "q.json").exists()
