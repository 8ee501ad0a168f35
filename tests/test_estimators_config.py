"""configs/estimators.yaml documents every option and loads to the defaults."""

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from graphmap.errors import InputError
from graphmap.pipeline import EstimatorConfig, load_estimator_config

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "configs" / "estimators.yaml"


def test_example_is_up_to_date_with_the_option_classes():
    rc = subprocess.run([sys.executable, str(ROOT / "scripts" / "make_estimators_yaml.py"), "--check"]).returncode
    assert rc == 0, "configs/estimators.yaml is stale: run scripts/make_estimators_yaml.py"


def test_example_loads_to_the_defaults():
    loaded, default = load_estimator_config(EXAMPLE), EstimatorConfig()
    for family in ("fg", "online", "ekf"):
        for f in dataclasses.fields(getattr(default, family)):
            assert getattr(getattr(loaded, family), f.name) == getattr(getattr(default, family), f.name), f.name


def test_unknown_section_and_key_are_errors(tmp_path):
    p = tmp_path / "est.yaml"
    p.write_text("fg:\n  keyframe_interval_s: 0.5\nkalman:\n  x: 1\n")
    with pytest.raises(InputError, match=r"est.yaml:3: kalman: unknown key"):
        load_estimator_config(p)
    p.write_text("ekf:\n  igg_k9: 3\n")
    with pytest.raises(InputError, match="igg_k9"):
        load_estimator_config(p)
    p.write_text("fg:\n  keyframe_interval_s: 0.5\n")
    assert load_estimator_config(p).fg.keyframe_interval_s == 0.5
