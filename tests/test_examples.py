import importlib.util
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("name", ["simulate_lemniscate"])
def test_example_smoke(name, tmp_path):
    res = _load(name).main(["--smoke", "--out", str(tmp_path)])
    assert res["paper"] > res["none"]
    assert any(tmp_path.iterdir())
