"""The `s2l` command: its parser loads no heavy library (`s2l --help` answers at once); its JSON is strict."""

import subprocess
import sys

import pytest


def test_building_the_parser_imports_neither_torch_nor_rclpy():
    probe = ("import sys; from s2l_slam.cli import build_parser; build_parser(); "
             "print(sorted(m for m in ('torch', 'rclpy', 'gtsam', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_json_outputs_are_strict_and_read_back_nan_where_a_number_is_undefined():
    import json
    import math

    from s2l_slam.jsonio import numbers_from_json, to_json

    text = to_json({"ate": 0.5, "recover": math.nan, "per_seed": [1.0, math.inf], "n": 3})
    data = json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in strict JSON"))
    assert data == {"ate": 0.5, "recover": None, "per_seed": [1.0, None], "n": 3}
    back = numbers_from_json({k: data[k] for k in ("ate", "recover", "n")})
    assert back["ate"] == 0.5 and math.isnan(back["recover"]) and back["n"] == 3
