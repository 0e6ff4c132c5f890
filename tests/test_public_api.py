"""Every package exports its public API from ``__init__``; the service's exports are lazy."""

import importlib
import subprocess
import sys

import pytest


@pytest.mark.parametrize("package", ["edm", "prediction", "mpc", "service", "bench"])
def test_every_exported_name_resolves(package):
    module = importlib.import_module(package)
    assert module.__all__, f"{package} exports nothing"
    for name in module.__all__:
        assert getattr(module, name) is not None, f"{package}.{name}"


def test_importing_service_and_its_cycle_does_not_import_zenoh():
    code = "import sys, service, service.pipeline; print('zenoh' in sys.modules)"
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        getattr(importlib.import_module("service"), "nothing")  # noqa: B009
