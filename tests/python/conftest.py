"""Shared fixtures of the nemo_cpp tests: the built module (PYTHONPATH from CTest, else
build/python), the golden models of tests/golden (made by the PyTorch reference) and the
bundled model."""
import os
import sys

import numpy as np
import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
if not any(os.path.isdir(os.path.join(p, "nemo_cpp")) for p in sys.path if p):
    sys.path.insert(0, os.path.join(ROOT, "build", "python"))
sys.path.insert(0, os.path.join(ROOT, "weights"))

GOLDEN_MODELS = ["postnorm_posenc", "prenorm_bnout"]
BUNDLED = os.path.join(ROOT, "weights", "default", "model.safetensors")
DEMO = os.path.join(ROOT, "weights", "default", "demo")


def relative_l2(got, want):
    """||got - want|| / ||want|| in float64, as tests/golden/golden_compare.hpp."""
    got = np.asarray(got, np.float64).ravel()
    want = np.asarray(want, np.float64).ravel()
    assert got.shape == want.shape
    den = np.linalg.norm(want)
    return np.linalg.norm(got - want) / (den if den > 0 else 1.0)


def load_golden(model, name):
    """A golden file's tensors as float32 numpy arrays (the reference's own reader)."""
    import safetensors_io

    tensors, _, _ = safetensors_io.load(os.path.join(ROOT, "tests", "golden", model, name))
    return {k: v.numpy() for k, v in tensors.items()}


def channels_first(images_hwc):
    """[t, H, W, 3] -> the official [1, t, 3, H, W]."""
    return np.ascontiguousarray(np.transpose(images_hwc, (0, 3, 1, 2))[None])


@pytest.fixture(scope="session")
def nemo_cpp():
    import nemo_cpp

    return nemo_cpp


@pytest.fixture(scope="session")
def golden_models(nemo_cpp):
    return {
        name: nemo_cpp.Model.from_checkpoint(
            os.path.join(ROOT, "tests", "golden", name, "model.safetensors"))
        for name in GOLDEN_MODELS
    }


@pytest.fixture(scope="session")
def bundled(nemo_cpp):
    return nemo_cpp.Model.from_checkpoint(BUNDLED)
