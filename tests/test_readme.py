"""The README's Python examples run as they are (in order, in one namespace, in a scratch folder),
and its TOML example is a valid ``[model]`` table of a URDF scenario."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from qpctrl.scenarios import spec

README = Path(__file__).resolve().parents[1] / "README.md"


def _blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README.read_text(), flags=re.S)


def test_the_python_examples_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    blocks = _blocks("python")
    assert len(blocks) >= 4
    monkeypatch.chdir(tmp_path)  # they may write files (robot.to_urdf("nao.urdf"))
    namespace: dict[str, object] = {"__name__": "readme"}
    for k, block in enumerate(blocks):
        exec(compile(block, f"README.md python block {k + 1}", "exec"), namespace)
    assert (tmp_path / "nao.urdf").is_file()
    assert float(namespace["worst"]) < 1e-5  # type: ignore[arg-type]  # the target-timing example


def test_the_urdf_scenario_example_parses(tmp_path: Path) -> None:
    (toml,) = (b for b in _blocks("toml") if "urdf =" in b)
    data = tomllib.loads(toml)
    scenario = spec.parse(
        {"name": "x", **data, "task": {"waypoints": [{"offset": [0.0, 0.0, 0.01]}]}},
        source=str(tmp_path / "x.toml"),
    )
    assert scenario.urdf is not None and scenario.urdf.loop[1] == "gripper_right_base_link"
    assert scenario.urdf.locked == {"torso_1_joint": 0.0}
    assert scenario.urdf.base == str(tmp_path)
