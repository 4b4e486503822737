"""The stain volume's masked blur in Warp kernels (the accumulate stage on a GPU) against the
host path in scipy: identical to the bit, on the CPU device here and on CUDA where there is one."""

import numpy as np
import pytest
import warp as wp

from stainbake import stain


def _devices():
    wp.init()
    return ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])


def _fields(shape):
    rng = np.random.default_rng(7)
    fields = {"wetness": rng.random(shape).astype(np.float32),
              "flow_x": rng.normal(size=shape).astype(np.float32),      # signed: kept negative
              "insoluble": rng.normal(size=shape),                      # float64, negatives clamped
              "area": rng.random(shape).astype(np.float32),
              "drip": rng.random(shape).astype(np.float32)}
    fields["wetness"][0, 3, 3, 3] = np.nan
    fields["drip"][1, 5, 2, 4] = np.inf
    return fields


@pytest.mark.parametrize("device", _devices())
@pytest.mark.parametrize("sigma", [0.8, 1.7])
def test_the_device_blur_is_the_host_blur_to_the_bit(device, sigma):
    """Expected: every field (5, more than a batch) equal to scipy's normalised convolution,
    signed fields keep their negatives, NaN reads 0, and each side is blurred alone (side 1's
    values do not change when side 0's do)."""
    shape = (2, 30, 24, 27)
    surface = np.random.default_rng(3).random(shape) < 0.2
    fields = _fields(shape)
    host = stain.blur_fields(fields, surface, sigma, "cpu")
    dev = stain._blur_on_device(fields, surface, sigma, device)
    for name in fields:
        assert dev[name].dtype == np.float32
        np.testing.assert_array_equal(dev[name], host[name], err_msg=name)
    assert (dev["flow_x"] < 0).any() and (dev["insoluble"] >= 0).all()
    assert np.isfinite(dev["wetness"]).all()
    moved = dict(fields, wetness=fields["wetness"].copy())
    moved["wetness"][0] += 1.0
    again = stain._blur_on_device(moved, surface, sigma, device)
    np.testing.assert_array_equal(again["wetness"][1], dev["wetness"][1])
    assert not np.array_equal(again["wetness"][0], dev["wetness"][0])


def test_the_accumulate_blur_goes_to_the_device_only_on_cuda(monkeypatch):
    """Expected: blur_fields on 'cpu' runs scipy's path, on a 'cuda' device the kernels'."""
    calls = []
    monkeypatch.setattr(stain, "_blur_on_device", lambda *a: calls.append(a[3]) or {})
    shape = (2, 6, 6, 6)
    stain.blur_fields({"area": np.ones(shape, np.float32)}, np.ones(shape, bool), 0.8, "cpu")
    stain.blur_fields({"area": np.ones(shape, np.float32)}, np.ones(shape, bool), 0.8, "cuda:0")
    assert calls == ["cuda:0"]
