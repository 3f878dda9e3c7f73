"""Property test: invalid values for the validated keys exit 2 with one line naming the key, no traceback.

`otm train` runs in-process (Hydra composes, otm validates, and fails before any training), so a few
hundred examples fit in CI time; `test_cli.py` drives the same errors through a subprocess.
"""

from __future__ import annotations

import itertools

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import run_otm_in_process

_words = st.sampled_from(["abc", "fast", "x1", "none_", "gpu"])
_nonpositive = st.floats(max_value=0.0, allow_nan=False, allow_infinity=False).map(repr)
_infinite = st.sampled_from(["inf", "-inf", "nan"])


def _ints_below(minimum: int):
    return st.integers(max_value=minimum - 1, min_value=-10**6).map(str)


def _floats_outside(low: float, high: float, high_open: bool):
    below = st.floats(max_value=low, exclude_max=True, allow_nan=False, allow_infinity=False, width=32)
    above = st.floats(min_value=high, exclude_min=not high_open, max_value=1e6, allow_nan=False, width=32)
    return st.one_of(below, above).map(repr)


#: key -> strategy of invalid values (as they are typed on the command line)
INVALID = {
    "optimizer.lr": st.one_of(_nonpositive, _infinite, _words),
    "optimizer.lr_final": st.one_of(_nonpositive, _words),
    "network.input_gain": st.one_of(_nonpositive, _infinite),
    "distribution.source.scale": st.one_of(_nonpositive, _words),
    "distribution.target.mean": st.one_of(_words, _infinite),
    "optimizer.batch_size": st.one_of(_ints_below(1), st.integers(100_001, 10**7).map(str), _words),
    "optimizer.inner_steps": st.one_of(_ints_below(1), _words),
    "optimizer.iterations": _ints_below(1),
    "network.width": st.one_of(_ints_below(1), _words),
    "data.n_train": _ints_below(1),
    "eval.n": _ints_below(2),
    "eval.repeats": _ints_below(1),
    "optimizer.ema_decay": _floats_outside(0.0, 1.0, high_open=True),
    "eval.select_from": _floats_outside(0.0, 1.0, high_open=False),
    "optimizer.schedule": _words,
    "network.activation": _words,
    "device": _words,
    "compile": st.one_of(_words, st.integers().map(str)),
    "seed": _words,
}
_counter = itertools.count()


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
@pytest.mark.slow
def test_invalid_value_exits_2_naming_the_key(tmp_path, data):
    key = data.draw(st.sampled_from(sorted(INVALID)), label="key")
    value = data.draw(INVALID[key], label="value")
    proc = run_otm_in_process(["train", f"{key}={value}", f"hydra.run.dir={tmp_path / str(next(_counter))}"],
                              tmp_path)
    code, text = proc.returncode, proc.stderr
    lines = [ln for ln in text.splitlines() if ln.startswith("otm: error:")]
    assert code == 2, (key, value, text[-500:])
    assert len(lines) == 1 and key in lines[0], (key, value, text[-500:])
    assert "Traceback" not in text
