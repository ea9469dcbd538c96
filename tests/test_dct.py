"""ftsmc.dct: scipy's pocketfft loaded alone gives scipy.fft.dct's bytes, without scipy.fft."""

import subprocess
import sys

import numpy as np
import pytest
import scipy.fft

from ftsmc import dct


@pytest.mark.parametrize("n", [2, 3, 5, 17, 100, 1000, 2001, 20_001, 65_536, 200_003])
def test_the_loaded_kernel_gives_scipy_fft_dct_bit_for_bit(n):
    kernel = dct._pocketfft()
    assert kernel, "scipy's pocketfft module was not found: ftsmc.dct falls back to scipy.fft"
    values = np.random.default_rng(n).standard_normal(n) * 10.0 ** np.random.default_rng(
        n + 1).uniform(-3, 3)
    ours = kernel.dct(values.copy(), 2, (-1,), 0, None, 1, None)
    reference = scipy.fft.dct(values.copy(), type=2, overwrite_x=True)
    assert ours.tobytes() == reference.tobytes()


def test_dct_ii_equals_scipy_and_converts_other_layouts():
    values = np.random.default_rng(3).standard_normal(64)
    reference = scipy.fft.dct(values.copy(), type=2)
    assert dct.dct_ii(values.copy()).tobytes() == reference.tobytes()
    strided = np.repeat(values, 2)[::2]  # not contiguous
    assert dct.dct_ii(strided).tobytes() == reference.tobytes()
    as_float32 = values.astype(np.float32)
    assert np.allclose(dct.dct_ii(as_float32), scipy.fft.dct(values.astype(np.float32)
                                                               .astype(np.float64)))


def test_dct_ii_refuses_a_2d_array_by_name():
    with pytest.raises(ValueError, match=r"values must be a 1-D array, got shape \(2, 3\)"):
        dct.dct_ii(np.zeros((2, 3)))


def test_a_fresh_process_takes_the_dct_without_importing_scipy_fft():
    code = (
        "import sys, numpy as np\n"
        "from ftsmc.dct import dct_ii\n"
        "x = np.arange(10.0)\n"
        "c = dct_ii(x)\n"
        "assert c is x  # the kernel's path writes the result over its input\n"
        "print('scipy.fft' in sys.modules, 'scipy' in sys.modules, repr(c.tobytes()))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split(" ", 2)
    assert out[:2] == ["False", "False"]
    assert out[2].strip() == repr(scipy.fft.dct(np.arange(10.0), type=2).tobytes())


def test_scipy_fft_imported_after_the_kernel_gets_the_same_module():
    code = (
        "import numpy as np\n"
        "from ftsmc.dct import dct_ii, _pocketfft\n"
        "ours = dct_ii(np.arange(9.0))\n"
        "import scipy.fft\n"
        "import scipy.fft._pocketfft.pypocketfft as theirs\n"
        "print(theirs.dct is _pocketfft().dct, "
        "scipy.fft.dct(np.arange(9.0)).tobytes() == ours.tobytes())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["True", "True"]
