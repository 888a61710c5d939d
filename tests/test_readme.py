"""The README's Python API example runs as printed (on a smaller layout)."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_api_example__runs_and_registers_a_policy():
    text = README.read_text()
    section = text[text.index("## Python API"):text.index("## Architecture")]
    (code,) = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert "register_policy" in code
    code = code.replace("scene, 1000)", "scene, 16)")  # the same program on 16 beats
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    import deltasort_jax as ds

    assert "largest_y" in ds.POLICIES
    assert namespace["sweep"].shape == (6, 16)
