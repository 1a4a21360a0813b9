"""What a wheel install gets: every subpackage and the model-card template (package data)."""

from __future__ import annotations

import subprocess
import sys
import tomllib
import zipfile

import pytest

from helpers import REPO_ROOT
from sg_stereo import SGConfig
from sg_stereo.model_card import TEMPLATE_NAME, render_model_card, template_text


def test_every_subpackage_is_listed_for_the_build():
    listed = set(tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(REPO_ROOT).parts) for p in (REPO_ROOT / "sg_stereo").rglob("__init__.py")}
    assert found <= listed, f"add to [tool.setuptools] packages in pyproject.toml: {sorted(found - listed)}"


def test_card_is_rendered_from_the_shipped_template():
    text = template_text()
    assert text == (REPO_ROOT / "model_cards" / TEMPLATE_NAME).read_text(encoding="utf-8")
    card = str(render_model_card(SGConfig(backbone="igev"), model_name="sg-igev"))
    assert "IGEV-Stereo" in card  # the backbone's title, from the registry
    assert "sg-igev" in card


@pytest.mark.slow
def test_wheel_holds_the_template_and_every_subpackage(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(tmp_path),
                    str(REPO_ROOT)], check=True, capture_output=True, text=True)
    (wheel,) = tmp_path.glob("sg_stereo-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert f"sg_stereo/model_cards/{TEMPLATE_NAME}" in names
    for package in ("backbones", "data", "inference", "training"):
        assert f"sg_stereo/{package}/__init__.py" in names
