"""The installed package is what the tests exercise."""

from __future__ import annotations


def test_tests_import_the_installed_package() -> None:
    """CI sets RACER5_TEST_INSTALLED=1: then the packages must come from site-packages."""
    import os

    import learn
    import sim

    if os.environ.get("RACER5_TEST_INSTALLED") == "1":
        for module in (sim, learn):
            assert "site-packages" in str(module.__file__), module.__file__


def test_the_model_ships_with_the_package() -> None:
    from sim.robot import asset_path

    assert asset_path("racer5.xml").exists() and asset_path("scene.xml").exists()


def test_console_script_lists_every_command(racer5) -> None:
    out = racer5("--help", check=True).stdout
    for command in ("sweep", "info", "export-mcap", "train", "predict", "compare", "demo"):
        assert command in out
