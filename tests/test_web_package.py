"""The `web` package ships the dashboard (its templates and static files) and no test infrastructure."""

from __future__ import annotations

import tomllib
from pathlib import Path

import headless

ROOT = Path(__file__).resolve().parent.parent


def test_web_package_ships_templates_and_static_and_no_test_helpers() -> None:
    web = ROOT / "web"
    assert sorted(p.relative_to(web).as_posix() for p in web.rglob("*.py")) == ["__init__.py"]
    assert any((web / "templates").iterdir())
    assert any((web / "static").iterdir())
    package_data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert set(package_data["web"]) >= {"templates/*", "static/*"}


def test_headless_browser_settings_live_with_the_tests() -> None:
    assert Path(headless.__file__).resolve() == ROOT / "tests" / "headless.py"
    assert headless.CHROMIUM.startswith("/")
    assert "--no-sandbox" in headless.LAUNCH_ARGS
