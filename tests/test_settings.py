"""Typed settings: one definition of each default, one line for each bad value, the generated key reference."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import pytest

from otm.cli import split_overrides
from otm.settings import (ConfigError, FilterConfig, ModelSettings, OptimizerSettings, TrainConfig, describe,
                          from_config)

ROOT = Path(__file__).resolve().parent.parent


def test_every_key_has_a_meaning():
    for cls in (TrainConfig, FilterConfig):
        rows = describe(cls)
        assert len({k for k, _, _ in rows}) == len(rows)
        missing = [k for k, _, h in rows if not h]
        assert not missing, missing


def test_the_configuration_reference_is_current():
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import config_reference
    finally:
        sys.path.pop(0)
    assert (ROOT / "docs" / "configuration.md").read_text() == config_reference.reference(), \
        "docs/configuration.md is stale: run `make config-reference`"


def test_a_default_changed_in_the_settings_module_reaches_every_entry_point(tmp_path):
    """Edit one default in a copy of otm/settings.py: `otm train --cfg job`, `otm filter --cfg job` and
    the API all see it (nothing else defines it)."""
    pkg = tmp_path / "otm"
    shutil.copytree(ROOT / "otm", pkg, ignore=shutil.ignore_patterns("__pycache__"))
    settings = pkg / "settings.py"
    text = settings.read_text()
    old = 'inner_steps: int = setting(10, '
    assert text.count(old) == 1
    settings.write_text(text.replace(old, 'inner_steps: int = setting(7, '))
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    for command in ("train", "filter"):
        out = subprocess.run([sys.executable, "-m", "otm", command, "--cfg", "job"], cwd=tmp_path, env=env,
                             capture_output=True, text=True, check=True).stdout
        assert "inner_steps: 7" in out and "inner_steps: 10" not in out, out
    api = subprocess.run([sys.executable, "-c", "from otm.api import default_settings; "
                          "print(default_settings()[0].inner_steps, default_settings(True)[0].inner_steps)"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, check=True).stdout
    assert api.split() == ["7", "7"]


@pytest.mark.parametrize("change, line", [
    ({"optimizer": {"lr": -1.0}}, "optimizer.lr=-1.0: must be > 0"),
    ({"optimizer": {"schedule": "linear"}}, "optimizer.schedule='linear': allowed: constant, cosine, exponential"),
    ({"optimizer": {"batch_size": 300}, "data": {"n_train": 200}}, "optimizer.batch_size=300: must be <= data.n_train=200"),
    ({"eval": {"select_from": 1.5}}, "eval.select_from=1.5: must be <= 1.0"),
    ({"network": {"activation": "sigmoid"}}, "network.activation='sigmoid': allowed: relu"),
    ({"manifold": {"name": "s2"}}, "manifold.name='s2': allowed: s1, se2, so3"),
    ({"threads": -1}, "threads=-1: must be >= 0"),
])
def test_a_bad_train_value_names_key_value_and_what_is_allowed(change, line):
    with pytest.raises(ConfigError) as e:
        from_config(change, TrainConfig)
    assert str(e.value).startswith(line) and "\n" not in str(e.value)


@pytest.mark.parametrize("change, line", [
    ({"model": {"ell": 1.5}}, "model.ell=1.5: must lie in [0, 1)"),
    ({"model": {"x_low": 0.0}}, "model.x_low=0.0: not read by model kind circle_range"),
    ({"model": {"kind": "nope"}}, "model.kind='nope': allowed: "),
    ({"model": {"mode": "dynamic", "process_std": 0.1, "u_true": 0.1}, "filter": {"u_assumed": {"a": "x"}}},
     "filter.u_assumed.a: Value 'x' of type 'str' could not be converted to Float"),
    ({"model": {"mode": "dynamic", "process_std": 0.1, "u_true": 0.1}, "filter": {"filters": ["ot", "ukf"]}},
     "filter.filters=['ot', 'ukf']: a list of distinct filter names, allowed: ot, sir, enkf, iekf"),
    ({"model": {"exact": {"n_grid": 100, "nx": 3}}}, "model.exact.nx=3: unknown key, allowed: n_grid"),
    ({"filter": {"particles": 1}}, "filter.particles=1: must be >= 2"),
])
def test_a_bad_filter_value_names_key_value_and_what_is_allowed(change, line):
    base = {"model": {"ell": 0.5, "exact": {"n_grid": 100}}}
    merged = {**base, **change, "model": {**base["model"], **change.get("model", {})}}
    with pytest.raises(ConfigError) as e:
        from_config(merged, FilterConfig)
    assert str(e.value).startswith(line)


def test_the_filter_starts_from_its_own_phi_batch_and_the_api_from_the_same_dataclasses():
    from otm.api import default_settings

    assert FilterConfig().optimizer.phi_batch_size == 0
    assert TrainConfig().optimizer.phi_batch_size == OptimizerSettings().phi_batch_size == 1024
    assert default_settings()[0] == TrainConfig().optimizer and default_settings(True)[0] == FilterConfig().optimizer


def test_every_registered_model_reads_only_typed_keys():
    from otm.filtering import MODELS

    names = {f.name for f in fields(ModelSettings)}
    for cls in MODELS.values():
        assert set(cls.settings_keys) <= names


def test_split_overrides_drops_hydra_flags_and_their_values():
    args = ["-m", "seed=0,1", "--config-dir", "/x", "--cfg", "job", "optimizer.lr=1e-3", "+experiment=a",
            "~title", "--resolve"]
    assert split_overrides(args) == ["seed=0,1", "optimizer.lr=1e-3", "+experiment=a", "~title"]


def test_resume_overrides_replace_the_runs_own_once_each():
    from otm.rundir import merge_overrides

    before = ["seed=1", "filter.simulations=2", "optimizer.lr=0.1", "filter.simulations=1"]
    assert merge_overrides(before, ["filter.simulations=3", "+title=x", "filter.simulations=4"]) == [
        "seed=1", "filter.simulations=4", "optimizer.lr=0.1", "+title=x"]
    assert merge_overrides(before, []) == before
