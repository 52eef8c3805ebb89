"""Readable objects: short reprs with shapes, names and key numbers."""

from __future__ import annotations

import numpy as np
import pytest

import phasefilter as pf
from phasefilter._core.reprs import estimate


@pytest.mark.parametrize(
    ("value", "std", "text"),
    [
        (0.80423, 0.01234, "0.804 ± 0.012"),
        (1.0834, 0.3325, "1.08 ± 0.33"),
        (12.5, 3.0, "12.5 ± 3.0"),
        (0.5, 0.0, "0.5 ± 0"),
    ],
)
def test_estimate_text(value, std, text):
    assert estimate(value, std) == text
    assert str(pf.Estimate(value, std)) == text
    assert repr(pf.Estimate(value, std)) == f"Estimate({text})"


def test_public_objects_print_short(library, toy_data):
    demo = toy_data["plate_handover"][0]
    model = library["plate_handover"]
    idx = np.arange(0, 40, 3)
    rec = library.recognize(demo.t[idx], demo.human[idx])
    online = pf.OnlineFilter(library, "kalman", record=True)
    for j in idx:
        online.update(demo.t[j], demo.human[j])
    objects = [
        demo,
        model,
        model.prior,
        model.predict(demo.t),
        library,
        rec,
        rec.alpha_posterior(),
        pf.alpha_grid(model, 25),
        online,
        online.belief,
        online.history(),
        online.weight_posterior(),
        pf.TimeAlignedProMP.fit(toy_data["plate_handover"], obs_noise=0.005),
        pf.InteractionProMP.fit(toy_data["plate_handover"][:6], phase="aligned"),
    ]
    for obj in objects:
        text = repr(obj)
        assert len(text) <= 300, text
        assert "array(" not in text and "np.float64" not in text, text
    assert "n_steps=" in repr(demo) and "duration=" in repr(demo)
    assert "'plate_handover'" in repr(rec) and "n_samples=14" in repr(rec)
    assert "n_basis=20" in repr(model)
