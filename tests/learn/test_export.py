"""racer5 export-model: TorchScript and torch.export files that give the predictor's torques."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from racer5.acquisition.log import read_log
from racer5.cli import main
from racer5.learn.checkpoint import TorquePredictor

ARCHS = ("single", "multiple", "cascade")

# Loaded by plain torch in a fresh interpreter: no racer5 import, as a user outside this project would.
_OUTSIDE = """
import sys, numpy as np, torch
d, data = sys.argv[1], np.load(sys.argv[2])
args = [torch.from_numpy(data[k]) for k in ("q", "qd", "qdd")]
with torch.no_grad():
    a = torch.jit.load(d + "/torchscript.pt")(*args).numpy()
    b = torch.export.load(d + "/model.pt2").module()(*args).numpy()
    one = torch.jit.load(d + "/torchscript.pt")(*(x[:1] for x in args)).numpy()
np.savez(sys.argv[3], torchscript=a, exported=b, one=one, racer5=np.array("racer5" in sys.modules))
"""


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory: pytest.TempPathFactory, smoke_log: Path) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("export")
    out = {}
    for arch in ARCHS:
        out[arch] = root / arch
        assert main(["train", "--data", str(smoke_log), "--arch", arch, "--epochs", "1", "--out", str(out[arch]),
                     "--quiet"]) == 0  # fmt: skip
    return out


@pytest.mark.parametrize("arch", ARCHS)
def test_the_exported_model_gives_the_predictors_torques_bit_for_bit(
    arch: str, checkpoints: dict[str, Path], smoke_log: Path, tmp_path: Path
) -> None:
    out = tmp_path / "exported"
    assert main(["export-model", str(checkpoints[arch]), "--out", str(out)]) == 0
    manifest = json.loads((out / "model.json").read_text())
    predictor = TorquePredictor.load(checkpoints[arch])
    assert manifest["targets"] == predictor.target_names and manifest["inputs_used"] == predictor.input_names
    assert "q1" not in manifest["inputs_used"] and manifest["joint_names"][0] == "joint_1"
    log = read_log(smoke_log)
    rows = slice(0, 2000)
    states = {k: np.ascontiguousarray(log[k][rows]) for k in ("q", "qd", "qdd")}
    np.savez(tmp_path / "in.npz", **states)
    subprocess.run([sys.executable, "-c", _OUTSIDE, str(out), str(tmp_path / "in.npz"), str(tmp_path / "res.npz")],
                   check=True, capture_output=True)  # fmt: skip
    res = np.load(tmp_path / "res.npz")
    expected = predictor.predict(states["q"], states["qd"], states["qdd"])
    assert not bool(res["racer5"])
    np.testing.assert_array_equal(res["torchscript"], expected)
    np.testing.assert_array_equal(res["exported"], expected)
    # any batch size, down to one sample (compared at the same batch size: float32 kernels for one row
    # and for many round differently, in the predictor too)
    one = predictor.predict(states["q"][:1], states["qd"][:1], states["qdd"][:1])
    np.testing.assert_array_equal(res["one"], one)
    np.testing.assert_allclose(one, expected[:1], rtol=1e-5, atol=1e-6)


def test_export_refuses_a_hybrid_and_existing_files(smoke_log: Path, checkpoints: dict[str, Path], tmp_path: Path,
                                                    capsys) -> None:  # fmt: skip
    hybrid = tmp_path / "hybrid"
    assert main(["train", "--data", str(smoke_log), "--arch", "single", "--epochs", "1", "--prior", "nominal",
                 "--out", str(hybrid), "--quiet"]) == 0  # fmt: skip
    capsys.readouterr()
    assert main(["export-model", str(hybrid)]) == 2
    assert "a hybrid (prior 'nominal') adds a model outside its network (numpy physics" in capsys.readouterr().err
    assert not (hybrid / "exported").exists()
    out = tmp_path / "x"
    assert main(["export-model", str(checkpoints["single"]), "--out", str(out)]) == 0
    before = (out / "model.pt2").read_bytes()
    assert main(["export-model", str(checkpoints["cascade"]), "--out", str(out)]) == 2
    assert "exists; pass --force" in capsys.readouterr().err and (out / "model.pt2").read_bytes() == before
    assert main(["export-model", str(tmp_path / "none")]) == 2
    assert "no checkpoint (model.pt) there" in capsys.readouterr().err
