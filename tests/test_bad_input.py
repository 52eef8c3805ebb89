"""Bad input gives a specific error naming the argument (a table, easy to extend)."""

from __future__ import annotations

import numpy as np
import pytest

import phasefilter as pf
from phasefilter.inference import estimator_names

NAN, INF = float("nan"), float("inf")


def _demos(lib, d):
    return d


def _obs(d):
    """Five samples of the first demonstration: (t, y)."""
    return d[0].t[:10:2], d[0].human[:10:2]


def _model(lib):
    return lib["plate_handover"]


def _relabel(d, human=None, t=None, robot=None):
    return [
        pf.Demonstration(
            x.t if t is None else t(x.t),
            x.human if human is None else human(x.human),
            x.robot if robot is None else robot(x.robot),
        )
        for x in d
    ]


# (id, call on (library, demos), exception, message); extend here.
CASES = [
    # ---- InteractionProMP.fit / TaskLibrary.fit: the demonstrations
    ("fit-empty", lambda lib, d: pf.InteractionProMP.fit([]), ValueError, "at least 2 demo"),
    ("fit-single", lambda lib, d: pf.InteractionProMP.fit(d[:1]), ValueError, "got 1"),
    ("fit-none", lambda lib, d: pf.InteractionProMP.fit(None), TypeError, "sequence of Demon"),
    ("fit-ints", lambda lib, d: pf.InteractionProMP.fit([1, 2]), TypeError, r"demos\[0\] to be"),
    (
        "fit-mixed-dofs",
        lambda lib, d: pf.InteractionProMP.fit(d[:2] + _relabel(d[2:3], human=lambda h: h[:, :2])),
        ValueError,
        r"\(n_human, n_robot\) = \(3, 7\), got \(2, 7\) at index 2",
    ),
    (
        "fit-constant",
        lambda lib, d: pf.InteractionProMP.fit(_relabel(d, human=np.ones_like)),
        ValueError,
        "every human DoF constant",
    ),
    ("fit-n_basis-0", lambda lib, d: pf.InteractionProMP.fit(d, n_basis=0), ValueError, ">= 2"),
    (
        "fit-n_basis-str",
        lambda lib, d: pf.InteractionProMP.fit(d, n_basis="20"),
        TypeError,
        "integer",
    ),
    (
        "fit-shrinkage",
        lambda lib, d: pf.InteractionProMP.fit(d, shrinkage=2),
        ValueError,
        "shrinkage",
    ),
    ("fit-phase", lambda lib, d: pf.InteractionProMP.fit(d, phase="warp"), ValueError, "phase"),
    (
        "fit-noise-length",
        lambda lib, d: pf.InteractionProMP.fit(d, obs_noise=[0.1, 0.2]),
        ValueError,
        r"obs_noise as one value or 3 values \(one per DoF\), got shape \(2,\)",
    ),
    (
        "fit-noise-negative",
        lambda lib, d: pf.InteractionProMP.fit(d, obs_noise=-0.1),
        ValueError,
        "obs_noise finite and >= 0",
    ),
    (
        "fit-noise-nan",
        lambda lib, d: pf.InteractionProMP.fit(d, obs_noise=NAN),
        ValueError,
        "obs_noise finite and >= 0",
    ),
    (
        "fit-noise-none",
        lambda lib, d: pf.InteractionProMP.fit(d, obs_noise=None),
        TypeError,
        "obs_noise as a number",
    ),
    (
        "fit-noise-word",
        lambda lib, d: pf.InteractionProMP.fit(d, obs_noise="big"),
        ValueError,
        "'auto'",
    ),
    ("library-empty", lambda lib, d: pf.TaskLibrary.fit({}), ValueError, "at least one task"),
    ("library-list", lambda lib, d: pf.TaskLibrary.fit(d), TypeError, "mapping name -> demos"),
    (
        "library-mixed-dofs",
        lambda lib, d: pf.TaskLibrary.fit(
            {"a": d, "b": _relabel(d, human=lambda h: h[:, :2])}, obs_noise=0.005
        ),
        ValueError,
        "same n_human, got {'a': 3, 'b': 2}",
    ),
    # ---- Demonstration
    (
        "demo-unsorted",
        lambda lib, d: pf.Demonstration([2.0, 1.0], [[0.0], [1.0]]),
        ValueError,
        r"t strictly increasing, got t\[0\] = 2 followed by t\[1\] = 1$",
    ),
    (
        "demo-duplicate-t",
        lambda lib, d: pf.Demonstration([0.0, 0.5, 0.5], [[0.0], [1.0], [2.0]]),
        ValueError,
        "t strictly increasing",
    ),
    (
        "demo-zero-duration",
        lambda lib, d: pf.Demonstration([1.0, 1.0], [[0.0], [1.0]]),
        ValueError,
        "t strictly increasing",
    ),
    (
        "demo-one-sample",
        lambda lib, d: pf.Demonstration([0.0], [[1.0]]),
        ValueError,
        "at least 2 samples",
    ),
    (
        "demo-nan",
        lambda lib, d: pf.Demonstration([0.0, 1.0], [[0.0], [NAN]]),
        ValueError,
        "human with finite values",
    ),
    (
        "demo-inf-t",
        lambda lib, d: pf.Demonstration([0.0, INF], [[0.0], [1.0]]),
        ValueError,
        "t with finite values",
    ),
    (
        "demo-length",
        lambda lib, d: pf.Demonstration([0.0, 1.0, 2.0], [[0.0], [1.0]]),
        ValueError,
        r"human with shape \(3, n_human\)",
    ),
    ("demo-1d", lambda lib, d: pf.Demonstration([0.0, 1.0], [0.0, 1.0]), ValueError, "2 dimension"),
    (
        "demo-string",
        lambda lib, d: pf.Demonstration("0 1", [[0.0], [1.0]]),
        TypeError,
        "array of numbers",
    ),
    # ---- condition / predict / alpha_posterior on one model
    (
        "condition-other-P",
        lambda lib, d: _model(lib).condition(_obs(d)[0], _obs(d)[1][:, :2], 1.0),
        ValueError,
        r"y_obs with shape \(n_obs, n_human\) = \(5, 3\), got \(5, 2\)",
    ),
    (
        "condition-inf",
        lambda lib, d: _model(lib).condition(_obs(d)[0], _obs(d)[1] + INF, 1.0),
        ValueError,
        "y_obs without infinite values",
    ),
    (
        "condition-negative-t",
        lambda lib, d: _model(lib).condition(_obs(d)[0] - 1.0, _obs(d)[1], 1.0),
        ValueError,
        "t_obs >= 0",
    ),
    (
        "condition-nan-t",
        lambda lib, d: _model(lib).condition([NAN], [[0, 0, 0]], 1.0),
        ValueError,
        "t_obs with finite",
    ),
    (
        "condition-alpha-0",
        lambda lib, d: _model(lib).condition(*_obs(d), 0.0),
        ValueError,
        "alpha > 0",
    ),
    (
        "condition-alpha-neg",
        lambda lib, d: _model(lib).condition(*_obs(d), -1.0),
        ValueError,
        "alpha > 0",
    ),
    (
        "condition-alpha-str",
        lambda lib, d: _model(lib).condition(*_obs(d), "1"),
        TypeError,
        "alpha as a real",
    ),
    (
        "condition-alpha-inf",
        lambda lib, d: _model(lib).condition(*_obs(d), INF),
        ValueError,
        "alpha finite",
    ),
    (
        "condition-t-none",
        lambda lib, d: _model(lib).condition(None, _obs(d)[1]),
        TypeError,
        "t_obs as an array",
    ),
    (
        "condition-t-2d",
        lambda lib, d: _model(lib).condition(_obs(d)[0][:, None], _obs(d)[1]),
        ValueError,
        "t_obs with 1 dimension",
    ),
    (
        "condition-foreign-prior",
        lambda lib, d: _model(lib).condition(*_obs(d), 1.0, prior="prior"),
        TypeError,
        "prior as a WeightPosterior",
    ),
    ("predict-string-t", lambda lib, d: _model(lib).predict("x"), TypeError, "t as an array"),
    ("predict-nan-t", lambda lib, d: _model(lib).predict([0.0, NAN]), ValueError, "t with finite"),
    ("predict-2d-t", lambda lib, d: _model(lib).predict([[0.0]]), ValueError, "t with 1 dim"),
    (
        "predict-foreign-posterior",
        lambda lib, d: _model(lib).predict([0.0], posterior=lib["screw_handover"].prior.mean),
        TypeError,
        "posterior as a WeightPosterior",
    ),
    (
        "alpha_posterior-other-P",
        lambda lib, d: pf.alpha_posterior(_model(lib), _obs(d)[0], _obs(d)[1][:, :1]),
        ValueError,
        r"\(5, 3\), got \(5, 1\)",
    ),
    (
        "alpha_posterior-negative-t",
        lambda lib, d: pf.alpha_posterior(_model(lib), _obs(d)[0] - 5, _obs(d)[1]),
        ValueError,
        "t_obs >= 0",
    ),
    (
        "alpha_posterior-n_alpha-0",
        lambda lib, d: pf.alpha_posterior(_model(lib), *_obs(d), n_alpha=0),
        ValueError,
        "n_alpha >= 1",
    ),
    (
        "alpha_grid-widen",
        lambda lib, d: pf.alpha_grid(_model(lib), widen=0.5),
        ValueError,
        "widen >= 1",
    ),
    # ---- TaskLibrary.recognize and Recognition
    (
        "recognize-negative-t",
        lambda lib, d: lib.recognize([-1.0, 0.1], d[0].human[:2]),
        ValueError,
        r"t_obs >= 0 \(seconds since the onset\), got -1",
    ),
    (
        "recognize-length",
        lambda lib, d: lib.recognize(_obs(d)[0][:-1], _obs(d)[1]),
        ValueError,
        r"\(4, 3\), got \(5, 3\)",
    ),
    (
        "recognize-string",
        lambda lib, d: lib.recognize("t", _obs(d)[1]),
        TypeError,
        "t_obs as an array",
    ),
    (
        "recognize-list-of-str",
        lambda lib, d: lib.recognize(["a"], [[1, 2, 3]]),
        TypeError,
        "t_obs as an array",
    ),
    (
        "recognize-noise-length",
        lambda lib, d: lib.recognize([0.1], [[0.1, 0.2, 0.3]], obs_noise=[1, 2]),
        ValueError,
        "sensor_std as one value or 3 values",
    ),
    ("recognize-rule", lambda lib, d: lib.recognize(*_obs(d), rule="best"), ValueError, "rule"),
    (
        "recognition-unknown-task",
        lambda lib, d: lib.recognize(*_obs(d)).predict([0.5], task="nope"),
        ValueError,
        "Unknown task 'nope'",
    ),
    (
        "recognition-unknown-phase",
        lambda lib, d: lib.recognize(*_obs(d)).alpha_posterior("nope"),
        ValueError,
        "Unknown task 'nope'",
    ),
    ("library-unknown-task", lambda lib, d: lib["nope"], KeyError, "Unknown task 'nope'"),
    ("library-index", lambda lib, d: lib.index("nope"), ValueError, "Unknown task 'nope'"),
    (
        "library-noise-length",
        lambda lib, d: lib.with_sensor_noise([0.1, 0.2]),
        ValueError,
        "sensor_std as one value or 3 values",
    ),
    # ---- OnlineFilter and filter_session
    (
        "online-method",
        lambda lib, d: pf.OnlineFilter(lib, method="nope"),
        ValueError,
        "method to be one of",
    ),
    ("online-not-a-library", lambda lib, d: pf.OnlineFilter("lib"), TypeError, "TaskLibrary"),
    (
        "online-noise-length",
        lambda lib, d: pf.OnlineFilter(lib, obs_noise=[0.1, 0.2]),
        ValueError,
        "sensor_std as one value or 3 values",
    ),
    (
        "online-y-P",
        lambda lib, d: pf.OnlineFilter(lib).update(0.1, [1, 2]),
        ValueError,
        r"y with shape \(3,\)",
    ),
    (
        "online-y-inf",
        lambda lib, d: pf.OnlineFilter(lib).update(0.1, [1, INF, 2]),
        ValueError,
        "infinite",
    ),
    (
        "online-y-none",
        lambda lib, d: pf.OnlineFilter(lib).update(0.1, None),
        TypeError,
        "y as an array",
    ),
    (
        "online-t-nan",
        lambda lib, d: pf.OnlineFilter(lib).update(NAN, [1, 2, 3]),
        ValueError,
        "t finite",
    ),
    (
        "online-t-str",
        lambda lib, d: pf.OnlineFilter(lib).update("0.1", [1, 2, 3]),
        TypeError,
        "t as a real",
    ),
    (
        "online-t-neg",
        lambda lib, d: pf.OnlineFilter(lib).update(-1, [1, 2, 3]),
        ValueError,
        "t >= 0",
    ),
    (
        "online-kalman-y-P",
        lambda lib, d: pf.OnlineFilter(lib, method="kalman").update(0.1, [1, 2]),
        ValueError,
        r"y with shape \(3,\)",
    ),
    (
        "online-predict-unknown",
        lambda lib, d: pf.OnlineFilter(lib).predict([0.5], task="nope"),
        ValueError,
        "Unknown task 'nope'",
    ),
    (
        "online-predict-nan",
        lambda lib, d: pf.OnlineFilter(lib).predict([NAN]),
        ValueError,
        "t_query with finite",
    ),
    (
        "online-robot-mean-unknown",
        lambda lib, d: pf.OnlineFilter(lib).predict_robot_mean([0.5], task="nope"),
        ValueError,
        "Unknown task 'nope'",
    ),
    (
        "online-kalman-phase-posteriors",
        lambda lib, d: pf.OnlineFilter(lib, method="kalman").alpha_posteriors(),
        ValueError,
        "alpha grid",
    ),
    (
        "filter_session-keep_cov",
        lambda lib, d: pf.filter_session(lib, pf.Session(*_obs(d)), keep_cov="yes"),
        TypeError,
        "keep_cov as True, False or None",
    ),
    ("filter_session-tuple", lambda lib, d: pf.filter_session(lib, _obs(d)), TypeError, "Session"),
    (
        "filter_session-other-P",
        lambda lib, d: pf.filter_session(lib, pf.Session(*_obs(d)[:1], _obs(d)[1][:, :2])),
        ValueError,
        "3 human DoFs",
    ),
    # ---- Session
    (
        "session-unsorted",
        lambda lib, d: pf.Session(_obs(d)[0][::-1], _obs(d)[1]),
        ValueError,
        "strictly increasing",
    ),
    (
        "session-nan-t",
        lambda lib, d: pf.Session(np.r_[_obs(d)[0][:-1], NAN], _obs(d)[1]),
        ValueError,
        "t with finite",
    ),
    (
        "session-1d-y",
        lambda lib, d: pf.Session(*_obs(d)[:1], _obs(d)[1][:, 0]),
        ValueError,
        "2 dimension",
    ),
    # ---- smoother
    (
        "smooth-other-P",
        lambda lib, d: pf.smooth(lib, pf.Session(_obs(d)[0], _obs(d)[1][:, :2])),
        ValueError,
        "3 human DoFs",
    ),
    (
        "smooth-method",
        lambda lib, d: pf.smooth(lib, pf.Session(*_obs(d)), method="nope"),
        ValueError,
        "method to be one of",
    ),
    (
        "smooth-lag",
        lambda lib, d: pf.smooth(lib, pf.Session(*_obs(d)), method="fixed-lag", lag=-1),
        ValueError,
        "lag > 0",
    ),
    (
        "smooth-empty",
        lambda lib, d: pf.smooth(lib, pf.Session(np.zeros(0), np.zeros((0, 3)))),
        ValueError,
        "at least one observed sample",
    ),
    (
        "smooth-all-hidden",
        lambda lib, d: pf.smooth(lib, pf.Session(_obs(d)[0], np.full((5, 3), NAN))),
        ValueError,
        "at least one observed sample",
    ),
    ("smooth-not-session", lambda lib, d: pf.smooth(lib, _obs(d)), TypeError, "Session"),
    ("fixed-lag-lag", lambda lib, d: pf.FixedLagSmoother(lib, lag=0), ValueError, "lag > 0"),
    (
        "mixture-temper-string",
        lambda lib, d: pf.OnlineFilter(lib, "mixture", temper="no"),
        TypeError,
        "temper as True or False",
    ),
    (
        "kalman-temper-number",
        lambda lib, d: pf.OnlineFilter(lib, "kalman", temper=0.5),
        TypeError,
        "temper as True or False",
    ),
]


@pytest.mark.parametrize(
    ("call", "error", "match"), [case[1:] for case in CASES], ids=[case[0] for case in CASES]
)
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


def _bad_samples(n_human):
    """Samples an online consumer must refuse: (t, y) pairs."""
    good = [0.0] * n_human
    return [
        (float("nan"), good),
        (-1.0, good),
        ("0.5", good),
        (None, good),
        (0.5, good[:-1]),
        (0.5, [float("inf")] * n_human),
        (0.5, None),
        (0.5, "y"),
        (0.5, [good]),
        (0.0, good),  # before the previous sample
    ]


@pytest.mark.parametrize("method", estimator_names())
def test_a_refused_sample_leaves_the_filter_unchanged(library, toy_data, method):
    demo = toy_data["plate_handover"][0]
    clean, dirty = pf.OnlineFilter(library, method=method), pf.OnlineFilter(library, method=method)
    for j in range(0, 40, 4):
        clean.update(demo.t[j], demo.human[j])
        dirty.update(demo.t[j], demo.human[j])
    before = dirty.belief
    refused = 0
    for t, y in _bad_samples(library.n_human):
        with pytest.raises((ValueError, TypeError)):
            dirty.update(t, y)
        refused += 1
        assert dirty.belief is before
    assert refused == 10
    after_clean = clean.update(demo.t[44], demo.human[44])
    after_dirty = dirty.update(demo.t[44], demo.human[44])
    assert after_dirty.probabilities == after_clean.probabilities
    assert after_dirty.n_samples == after_clean.n_samples
    np.testing.assert_array_equal(dirty.predict_robot_mean([2.0]), clean.predict_robot_mean([2.0]))


def test_a_refused_sample_leaves_the_fixed_lag_smoother_unchanged(library, toy_data):
    pytest.importorskip("gtsam")
    demo = toy_data["plate_handover"][0]
    clean, dirty = pf.FixedLagSmoother(library, lag=0.5), pf.FixedLagSmoother(library, lag=0.5)
    for j in range(0, 30, 3):
        clean.update(demo.t[j], demo.human[j])
        dirty.update(demo.t[j], demo.human[j])
    for t, y in _bad_samples(library.n_human):
        with pytest.raises((ValueError, TypeError)):
            dirty.update(t, y)
    a = clean.update(demo.t[33], demo.human[33])
    b = dirty.update(demo.t[33], demo.human[33])
    assert a.probabilities == pytest.approx(b.probabilities, abs=1e-12)
    np.testing.assert_allclose(dirty.window()[1], clean.window()[1], atol=1e-9)


def test_a_refused_sample_leaves_the_recording_unchanged(tmp_path):
    path = tmp_path / "rec.csv"
    with pf.SessionRecorder(path, 3) as rec:
        rec.append(0.1, [1.0, 2.0, 3.0])
        content = path.read_bytes()
        for t, y in _bad_samples(3):
            if t == -1.0:
                continue  # a session may start before its onset
            with pytest.raises((ValueError, TypeError)):
                rec.append(t, y)
            assert path.read_bytes() == content
    assert pf.Session.load(path).n_samples == 1


@pytest.fixture(scope="module")
def cli_files(tmp_path_factory, library, toy_data):
    """A library, a good session, a session with 2 DoFs and a junk file."""
    from phasefilter.io.demonstrations import write_demonstrations

    root = tmp_path_factory.mktemp("cli")
    demo = toy_data["plate_handover"][0]
    files = {
        "lib": library.save(root / "lib.npz"),
        "session": pf.Session(demo.t[:30:3], demo.human[:30:3]).to_csv(root / "s.csv"),
        "two_dofs": pf.Session(demo.t[:30:3], demo.human[:30:3, :2]).to_csv(root / "two.csv"),
        "negative": pf.Session(demo.t[:30:3] - 1.0, demo.human[:30:3]).to_csv(root / "neg.csv"),
        "junk": root / "junk.npz",
        "bad_demos": root / "bad_demos.csv",
        "demos": write_demonstrations(root / "demos.csv", toy_data),
        "out": root / "out",
    }
    files["out"].mkdir()
    files["junk"].write_bytes(b"not an archive")
    files["bad_demos"].write_text("task,demo,t,human_0,robot_0\nreach,0,0.0,1.0\n")
    return {k: str(v) for k, v in files.items()}


CLI_CASES = [
    # (id, argv with {placeholders} from cli_files, message on stderr)
    ("train-missing", ["train", "{out}/none.csv", "-o", "{out}/m"], "No such demonstration file"),
    ("train-bad-csv", ["train", "{bad_demos}", "-o", "{out}/m"], "line 2"),
    ("train-noise", ["train", "{demos}", "-o", "{out}/m", "--obs-noise", "-1"], "obs"),
    ("recognize-no-library", ["recognize", "{session}", "--library", "{out}/none"], "No such"),
    ("recognize-junk-library", ["recognize", "{session}", "--library", "{junk}"], "not an .npz"),
    ("recognize-other-P", ["recognize", "{two_dofs}", "--library", "{lib}"], "3"),
    ("recognize-negative-t", ["recognize", "{negative}", "--library", "{lib}"], "t_obs >= 0"),
    (
        "recognize-noise",
        ["recognize", "{session}", "--library", "{lib}", "--obs-noise", "-1"],
        ">= 0",
    ),
    ("recognize-library-as-session", ["recognize", "{lib}", "--library", "{lib}"], "Session"),
    ("filter-other-P", ["filter", "{two_dofs}", "--library", "{lib}", "-o", "{out}/f"], "3 human"),
    (
        "filter-session-missing",
        ["filter", "{out}/x.csv", "--library", "{lib}", "-o", "{out}/f"],
        "No such",
    ),
    (
        "smooth-junk-session",
        ["smooth", "{junk}", "--library", "{lib}", "-o", "{out}/s"],
        "not an .npz",
    ),
    (
        "smooth-lag",
        [
            "smooth",
            "{session}",
            "--library",
            "{lib}",
            "-o",
            "{out}/s",
            "--method",
            "fixed-lag",
            "--lag",
            "0",
        ],
        "lag > 0",
    ),
    ("simulate-to-a-directory", ["simulate", "-o", "{out}"], "is a directory"),
    ("demo-fraction", ["demo", "--fraction", "2"], "fraction"),
    ("experiment-unknown", ["experiment", "no_such_script"], "no_such_script"),
]


@pytest.mark.parametrize(
    ("argv", "message"), [c[1:] for c in CLI_CASES], ids=[c[0] for c in CLI_CASES]
)
def test_cli_bad_input_is_one_line_and_exit_2(cli_files, capsys, argv, message):
    from phasefilter.cli import main

    code = main([arg.format(**cli_files) for arg in argv])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1, err
    assert message in err, err


@pytest.mark.parametrize("kind", ["library", "model", "session"])
def test_every_flipped_bit_and_truncation_is_a_clear_error(library, toy_data, tmp_path, kind):
    """Flip one bit at 40 places, truncate at 20 lengths: always ValueError, never garbage."""
    demo = toy_data["plate_handover"][0]
    obj = {
        "library": library,
        "model": library["plate_handover"],
        "session": pf.Session(demo.t, demo.human),
    }[kind]
    loader = type(obj).load
    data = obj.save(tmp_path / "good").read_bytes()
    rng = np.random.default_rng(5)
    bad = tmp_path / "bad.npz"
    refused = 0
    for position in rng.choice(len(data), 40, replace=False):
        flipped = bytearray(data)
        flipped[position] ^= 1 << int(rng.integers(8))
        bad.write_bytes(bytes(flipped))
        try:
            loaded = loader(bad)
        except ValueError:
            refused += 1
            continue
        # a flip in bytes the archive does not read (zip metadata) must change nothing
        assert loaded.save(tmp_path / "again").read_bytes() == data
    assert refused >= 30
    for length in np.linspace(0, len(data) - 1, 20).astype(int):
        bad.write_bytes(data[:length])
        with pytest.raises(ValueError):
            loader(bad)
