"""Bad input gives a specific error naming the argument (a table, easy to extend)."""

from __future__ import annotations

import numpy as np
import pytest

import phasefilter as pf

CASES = [
    # (call on (library, demos), exception, message)
    (
        lambda lib, d: pf.InteractionProMP.fit(d, obs_noise=[0.1, 0.2]),
        ValueError,
        r"obs_noise as one value or 3 values \(one per DoF\), got shape \(2,\)",
    ),
    (
        lambda lib, d: pf.InteractionProMP.fit(d, obs_noise=-0.1),
        ValueError,
        "obs_noise finite and >= 0",
    ),
    (lambda lib, d: pf.InteractionProMP.fit(d, obs_noise=None), TypeError, "obs_noise as a number"),
    (
        lambda lib, d: lib.with_sensor_noise([0.1, 0.2]),
        ValueError,
        "sensor_std as one value or 3 values",
    ),
    (
        lambda lib, d: lib.recognize([-1.0, 0.1], d[0].human[:2]),
        ValueError,
        r"t_obs >= 0 \(seconds since the onset\), got -1",
    ),
    (
        lambda lib, d: lib.recognize([0.1], [[0.1, 0.2, 0.3]], obs_noise=[1, 2]),
        ValueError,
        "sensor_std as one value or 3 values",
    ),
    (
        lambda lib, d: pf.OnlineFilter(lib, obs_noise=[0.1, 0.2]),
        ValueError,
        "sensor_std as one value or 3 values",
    ),
    (
        lambda lib, d: pf.Demonstration([2.0, 1.0], [[0.0], [1.0]]),
        ValueError,
        r"t strictly increasing, got t\[0\] = 2 followed by t\[1\] = 1$",
    ),
]


@pytest.mark.parametrize(("call", "error", "match"), CASES)
def test_bad_input(library, toy_data, call, error, match):
    with pytest.raises(error, match=match):
        call(library, toy_data["plate_handover"])


def test_messages_print_plain_numbers(toy_data):
    with pytest.raises(ValueError) as info:
        pf.Demonstration(np.array([2.0, 1.0]), [[0.0], [1.0]])
    assert "np.float64" not in str(info.value)


def test_a_junk_file_does_not_suggest_pickle(tmp_path):
    path = tmp_path / "junk.npz"
    path.write_bytes(b"PK\x03\x04" + b"junk" * 50)
    with pytest.raises(ValueError) as info:
        pf.TaskLibrary.load(path)
    assert "pickle" not in str(info.value)


def test_a_changed_array_fails_its_checksum(library, tmp_path):
    """An archive rewritten with one altered array (valid zip, valid CRCs) is refused."""
    import zipfile

    path = library.save(tmp_path / "lib")
    altered = tmp_path / "altered.npz"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(altered, "w") as dst:
        names = src.namelist()
        victim = next(n for n in names if n != "__header__.npy")
        for name in names:
            data = src.read(name)
            if name == victim:
                data = data[:-8] + (b"\x00" * 8 if data[-8:] != b"\x00" * 8 else b"\x01" * 8)
            dst.writestr(name, data)
    with pytest.raises(ValueError, match="fails its checksum"):
        pf.TaskLibrary.load(altered)
    assert pf.TaskLibrary.load(path).names == library.names  # the original still loads


def test_implausible_units_warn(library, toy_data):
    """Millimetres against a model in metres, and demonstrations timed in milliseconds."""
    import warnings

    demo = toy_data["plate_handover"][0]
    idx = np.arange(0, 40, 4)
    with pytest.warns(UserWarning, match="millimetres against metres"):
        library.recognize(demo.t[idx], 1000.0 * demo.human[idx])
    online = pf.OnlineFilter(library)
    with pytest.warns(UserWarning, match="other units"):
        online.update(demo.t[0], 1000.0 * demo.human[0])
    slow = [pf.Demonstration(1000.0 * d.t, d.human, d.robot) for d in toy_data["screw_handover"]]
    with pytest.warns(UserWarning, match="times in milliseconds"):
        pf.InteractionProMP.fit(slow, obs_noise=0.005)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # plausible data: silent
        library.recognize(demo.t[idx], demo.human[idx])
        pf.OnlineFilter(library).update(demo.t[0], demo.human[0])


@pytest.mark.parametrize("content", [b"", "npy"])
def test_empty_and_foreign_files_are_clear_errors(tmp_path, content):
    path = tmp_path / "model.npz"
    if content == "npy":
        with open(path, "wb") as handle:
            np.save(handle, np.zeros(3))
    else:
        path.write_bytes(content)
    with pytest.raises(ValueError, match="not an .npz archive"):
        pf.InteractionProMP.load(path)
