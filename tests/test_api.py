"""The public API: ``import cpjax`` gives the names a user needs, each from its own floor, lazily."""

import importlib
import subprocess
import sys

import pytest

import cpjax


def test_every_public_name_resolves_to_its_home_module():
    assert cpjax.__all__ == sorted(cpjax._PUBLIC)
    for name, module in cpjax._PUBLIC.items():
        value = getattr(cpjax, name)
        assert value is getattr(importlib.import_module(module), name), name
    assert set(cpjax.__all__) <= set(dir(cpjax))


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        cpjax.nope  # noqa: B018
    from cpjax import zoo  # submodules still import as before

    assert zoo.shipped("driving", "model") == zoo.resolve(None, "driving", "model")


def test_import_cpjax_loads_nothing_heavy():
    code = "import sys, cpjax; print(sorted(m for m in ('jax', 'flax', 'mujoco', 'brax') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
