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
from otm.settings import ConfigError, FilterConfig, ModelSettings, OptimizerSettings, TrainConfig, describe, from_config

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
    ({"manifold": {"name": "s2"}}, "manifold.name='s2': unknown manifold; allowed: s1, "),
    ({"threads": -1}, "threads=-1: must be >= 0"),
])
def test_a_bad_train_value_names_key_value_and_what_is_allowed(change, line):
    from otm.transport.pipeline import TransportSetup

    with pytest.raises(ConfigError) as e:
        TransportSetup(from_config({"distribution": {"source": {"kind": "uniform"}, "target": {"kind": "uniform"}},
                                    **change}, TrainConfig))
    assert str(e.value).startswith(line) and "\n" not in str(e.value)


@pytest.mark.parametrize("change, line", [
    ({"model": {"ell": 1.5}}, "model.ell=1.5: must lie in [0, 1)"),
    ({"model": {"x_low": 0.0}}, "model.x_low: Key 'x_low' not in 'CircleRangeSettings'"),
    ({"model": {"kind": "nope"}}, "model.kind='nope': unknown model kind; allowed: circle_range, "),
    ({"model": {"kind": "no_such_module:Model"}}, "model.kind='no_such_module:Model': cannot import Model"),
    ({"model": {"mode": "dynamic", "u_true": 0.1}, "filter": {"u_assumed": {"a": "x"}}},
     "filter.u_assumed.a: Value 'x' of type 'str' could not be converted to Float"),
    ({"model": {"mode": "dynamic"}, "filter": {"filters": ["ot", "ukf"]}},
     "filter.filters='ukf': unknown filter; allowed: ot, abc, gaussian, sir, sir_reg, sir_always, sir_product, "
     "smc_reference, gibbs_reference, gibbs_reference_long, enkf, enkf_gated, abc_smc, iekf, exact"),
    ({"model": {"mode": "dynamic"}, "filter": {"filters": ["ot", "ot"]}},
     "filter.filters=['ot', 'ot']: a list of distinct filter names"),
    ({"model": {"exact": {"n_grid": 100, "nx": 3}}}, "model.exact.nx=3: unknown key, allowed: n_grid"),
    ({"model": {"exact": {}}}, "model.exact.n_grid=None: missing"),
    ({"model": {"kind": "torus_range", "mode": "static"}}, "model.mode='static': allowed for model.kind=torus_range: dynamic"),
    ({"filter": {"particles": 1}}, "filter.particles=1: must be >= 2"),
    ({"model": {"mode": "dynamic"}, "filter": {"abc_smc_keep": 1.0}},
     "filter.abc_smc_keep=1.0: must lie in (0, 1) (the share of the particles a stage keeps)"),
    ({"model": {"mode": "dynamic"}, "filter": {"train_every": 0}}, "filter.train_every=0: must be >= 1"),
    ({"model": {"mode": "dynamic"}, "filter": {"gate": -1.0}},
     "filter.gate=-1.0: must be >= 0 (robust std; 0: no gate)"),
    ({"model": {"mode": "dynamic"}, "filter": {"train_every": 3, "warm_start": False}},
     "filter.train_every=3: must be 1 while filter.warm_start=false"),
])
def test_a_bad_filter_value_names_key_value_and_what_is_allowed(change, line):
    """Each bad value fails while the run is built (FilterSetup), before any work, with one line."""
    from otm.filtering.setup import FilterSetup

    base = {"model": {"kind": "circle_range", "ell": 0.5, "exact": {"n_grid": 100}}}
    merged = {**base, **change, "model": {**base["model"], **change.get("model", {})}}
    with pytest.raises(ConfigError) as e:
        FilterSetup(from_config(merged, FilterConfig))
    assert str(e.value).startswith(line) and "\n" not in str(e.value)


def test_a_model_yaml_is_typed_by_its_kinds_schema_while_hydra_composes():
    """`model.<key>` of another kind fails at composition, naming the kind's settings class."""
    proc = subprocess.run([sys.executable, "-m", "otm", "filter", "model=se2_localization", "model.ell=0.5",
                           "--cfg", "job"], capture_output=True, text=True)
    assert proc.returncode == 2 and "Key 'ell' not in 'SE2LocalizationSettings'" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "otm", "filter", "model=se2_localization", "--cfg", "job"],
                          capture_output=True, text=True, check=True)
    assert "gps_hz: 1.0" in proc.stdout and "particles: 1000" in proc.stdout   # the model's keys and its recipe


def test_the_filter_starts_from_its_own_phi_batch_and_the_api_from_the_same_dataclasses():
    from otm.api import default_settings

    assert FilterConfig().optimizer.phi_batch_size == 0
    assert TrainConfig().optimizer.phi_batch_size == OptimizerSettings().phi_batch_size == 1024
    assert default_settings()[0] == TrainConfig().optimizer and default_settings(True)[0] == FilterConfig().optimizer


def test_every_registered_model_has_its_own_schema_and_yaml():
    """One schema per kind (a ModelSettings subclass whose kind is the registered one), each key with a
    meaning, and a shipped YAML naming that schema."""
    from otm.filtering import MODELS

    schemas = set()
    for kind, cls in MODELS.items():
        assert issubclass(cls.Settings, ModelSettings) and cls.Settings().kind == kind
        assert all(f.metadata.get("help") for f in fields(cls.Settings)), kind
        schemas.add(f"{kind}_schema")
    named = {line.strip()[2:] for p in (ROOT / "otm" / "conf" / "model").glob("*.yaml")
             for line in p.read_text().splitlines() if line.strip().endswith("_schema")}
    assert named == schemas


def test_split_overrides_drops_hydra_flags_and_their_values():
    args = ["-m", "seed=0,1", "--config-dir", "/x", "--cfg", "job", "optimizer.lr=1e-3", "+experiment=a",
            "~title", "--resolve"]
    assert split_overrides(args) == ["seed=0,1", "optimizer.lr=1e-3", "+experiment=a", "~title"]


def test_resume_overrides_replace_the_runs_own_once_each():
    from otm.commands.rundir import merge_overrides

    before = ["seed=1", "filter.simulations=2", "optimizer.lr=0.1", "filter.simulations=1"]
    assert merge_overrides(before, ["filter.simulations=3", "+title=x", "filter.simulations=4"]) == [
        "seed=1", "filter.simulations=4", "optimizer.lr=0.1", "+title=x"]
    assert merge_overrides(before, []) == before
