"""The public API: every exported name resolves, and light imports stay light."""

import subprocess
import sys

import cbfkit_mj


def test_every_exported_name_resolves():
    missing = [name for name in cbfkit_mj.__all__ if getattr(cbfkit_mj, name, None) is None]
    assert missing == []


def test_unknown_attribute_is_an_attribute_error():
    try:
        cbfkit_mj.no_such_name  # noqa: B018
    except AttributeError as exc:
        assert "no_such_name" in str(exc)
    else:  # pragma: no cover
        raise AssertionError("expected AttributeError")


def test_import_does_not_load_the_heavy_optional_parts():
    code = (
        "import sys, cbfkit_mj; "
        "print(sorted(m for m in ('jax', 'mujoco', 'rerun', 'rclpy', 'ray', 'cyclonedds') "
        "if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_lazy_names_are_the_module_attributes():
    from cbfkit_mj.codegen import generate_model
    from cbfkit_mj.hsr.scenario import load_scenario

    assert cbfkit_mj.generate_model is generate_model
    assert cbfkit_mj.load_scenario is load_scenario
