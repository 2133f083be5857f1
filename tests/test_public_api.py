"""`import esekf` gives the main entry points, loaded lazily."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest
from cli_logs import cli_env

import esekf


def test_all_names_the_exports():
    assert set(esekf.__all__) == {*esekf._EXPORTS, "__version__"}


@pytest.mark.parametrize("name", sorted(esekf._EXPORTS))
def test_each_export_is_the_defining_modules_object(name):
    module = importlib.import_module(esekf._EXPORTS[name])
    assert getattr(esekf, name) is getattr(module, name)
    assert name in dir(esekf)


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'run_filtr'"):
        esekf.run_filtr  # noqa: B018


def test_import_esekf_loads_no_numba_and_the_config_none_either():
    code = (
        "import sys, esekf\n"
        "assert 'numba' not in sys.modules, 'import esekf loaded numba'\n"
        "esekf.FilterConfig, esekf.read_log, esekf.score\n"
        "assert 'numba' not in sys.modules, 'the config, readers or metrics loaded numba'\n"
        "import esekf.kernel.loop\n"
        "assert 'numba' in sys.modules  # the check above can see it\n"
    )
    p = subprocess.run(
        [sys.executable, "-c", code], env=cli_env(), capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 0, p.stderr

