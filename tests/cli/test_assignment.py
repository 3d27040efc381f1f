"""The one KEY=VALUE parser of the command line (--set and every --*-option): YAML values, safely."""

from __future__ import annotations

import argparse

import pytest

from monodiff9d.cli._help import dotted_key_value, key_value


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("a=1", 1),
        ("a=1.0e-3", 1e-3),
        ("a=1e-3", 1e-3),  # a number to YAML 1.2 and to every user, a string to PyYAML's YAML 1.1
        ("a=-2E5", -2e5),
        ("a=true", True),
        ("a=null", None),
        ("a=[1, 2]", [1, 2]),
        ("a={b: 1}", {"b": 1}),
        ("a=weights/depth_net.pt", "weights/depth_net.pt"),
        ("a=", None),
        ("a=x=y", "x=y"),
    ],
)
def test_values_are_yaml(text, value):
    got = key_value(text)
    assert got == ("a", value) and got.text == text


def test_keys():
    assert dotted_key_value("optim.lr_max=1.0e-3") == ("optim.lr_max", 1e-3)
    for bad in ("optim.lr_max=1", "=1", "a", "a b=1", "1a=2"):
        with pytest.raises(argparse.ArgumentTypeError, match="expected KEY=VALUE"):
            key_value(bad)
    with pytest.raises(argparse.ArgumentTypeError, match="expected KEY=VALUE"):
        dotted_key_value("optim..lr=1")


@pytest.mark.parametrize("text", ["a=[", "a=!!python/object/apply:os.system ['touch PWNED']", "a={b", "a=!!binary x"])
def test_what_is_not_safe_yaml_is_one_usage_error(text, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(argparse.ArgumentTypeError, match="the value is not valid YAML"):
        key_value(text)
    assert not (tmp_path / "PWNED").exists()
