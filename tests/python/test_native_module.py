import numpy as np
import pytest

import toonsynth
from toonsynth import _native


def test_module_reports_version_and_python():
    assert _native.__version__ == toonsynth.__version__
    assert _native.python_version.startswith("3.11")


def test_png_round_trip_is_exact(tmp_path):
    img = (np.arange(6 * 7 * 4) % 251).astype(np.uint8).reshape(6, 7, 4)
    path = str(tmp_path / "x.png")
    _native.write_image(path, img)
    assert np.array_equal(_native.read_image(path), img)
    assert _native.read_image_info(path) == (7, 6, 4)


def test_bad_arrays_raise_not_crash(tmp_path):
    with pytest.raises(ValueError, match="image"):
        _native.write_image(str(tmp_path / "x.png"), np.zeros((3,), np.uint8))
    with pytest.raises(ValueError, match="dtype"):
        _native.write_image(str(tmp_path / "x.png"), np.zeros((3, 3), np.complex64))
    with pytest.raises(RuntimeError, match="missing.png"):
        _native.read_image(str(tmp_path / "missing.png"))
    assert not list(tmp_path.iterdir())


def test_cancel_flag():
    f = _native.CancelFlag()
    assert not f.is_set()
    f.set()
    assert f.is_set()
