"""What the tests compare results files by (a helper module of the tests, not a test file)."""

import h5py
import numpy as np


def equal_files(a, b, skip=()) -> None:
    """The same config, the same datasets, every one bitwise equal (draws, metrics, statistics): the results
    a reader sees (attributes such as times and provenance may differ); the datasets named in `skip` are
    only required to exist in both."""
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        assert fa.attrs["config"] == fb.attrs["config"]
        names, other = [], []
        fa.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        fb.visititems(lambda n, o: other.append(n) if isinstance(o, h5py.Dataset) else None)
        assert names and sorted(names) == sorted(other)
        for n in (n for n in names if n not in skip):
            np.testing.assert_array_equal(fa[n][()], fb[n][()], err_msg=n)
