"""The serial-dependence check of tracks scored first action by first action
(``track(serial=...)``, :func:`svo_infer.infer.checks.serial_correlation`): quiet on drivers of the
model's own law and on the simulator's committed drivers, loud on the same drivers' actions once
smoothed, and the ``"adjust"`` option that tempers a track by it.

Drivers: the simulator's merge (:func:`svo_infer.sim.merge`), the target tracked at 5 Hz with
the first-action likelihood of :func:`~svo_infer.sim.merge_reward` (longitudinal actions),
α = 3π/4 throughout. The model's own law: output at 5 Hz (the simulator's own step), re-planning
every step, no safety layer (``hz=5, commit=1, safety_params=False``). Committed: the simulator's
defaults (output at 10 Hz, each plan executed for 14 steps), thinned to 5 Hz by ``resample``
onto the simulator's knots. Smoothed: the same 10 Hz table filtered before thinning
(``resample(antialias=True)``, a 3-frame moving average), as recorded tables are smoothed by
their loaders. Until 2026-12-22 ``resample`` filtered the simulator's tables too, and this test
said "loud on committed ones" (r +0.367 HMM, +0.481 exact): those figures were the filter's; thinned
onto the knots the committed drivers read r −0.124 / −0.022 (not flagged). Seeds fixed in advance;
figures printed (pytest -s). On switching merges, seeds 11–13 × switch times {4, 6, 8} s
(experiments/tastes_not_svo/README.md): r −0.12…0.06 (the model's law), 0.13…0.48 (committed, HMM;
the HMM's band lags the plan's switch)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import svo_infer as svo
from svo_infer.data import resample
from svo_infer.sim import MERGE_TARGET, merge, merge_reward

pytestmark = pytest.mark.statistical

SPEC = svo.LikelihoodSpec(reward=merge_reward(), actions="longitudinal", scoring="first-action")
ALPHA = ((0.0, 3 * math.pi / 4),)  # constant: the law of every update rule (a switch is only the HMM's)


@pytest.fixture(scope="module")
def model_law():
    tr, _ = merge(seed=11, target_alpha=ALPHA, hz=5.0, commit=1, safety_params=False)
    return resample(tr, hz=5)


@pytest.fixture(scope="module")
def committed_10hz():
    return merge(seed=11, target_alpha=ALPHA)[0]


@pytest.fixture(scope="module")
def committed(committed_10hz):
    return resample(committed_10hz, hz=5)


@pytest.fixture(scope="module")
def smoothed(committed_10hz):
    return resample(committed_10hz, hz=5, antialias=True)


@pytest.mark.parametrize("update", ["hmm", "exact"])
def test_quiet_on_the_models_own_and_committed_drivers_and_loud_on_smoothed_actions(
        model_law, committed, smoothed, update):
    tabs = {name: svo.track(tr, [MERGE_TARGET], likelihood=SPEC, update=update, progress=False).table
            for name, tr in (("model's law", model_law), ("committed", committed), ("smoothed", smoothed))}
    r = {}
    for name, t in tabs.items():
        assert t.attrs["serial"] == "check"
        assert t["serial_r1"].nunique() == 1  # one value per vehicle, on each of its rows
        r[name] = float(t["serial_r1"].iloc[0])
    print(f"{update}: " + "; ".join(f"{k} r {v:+.3f} (p {tabs[k]['serial_p'].iloc[0]:.2g})" for k, v in r.items()))
    for name in ("model's law", "committed"):
        assert not tabs[name]["misfit_serial"].iloc[0] and abs(r[name]) < 0.3, name
    assert tabs["smoothed"]["misfit_serial"].iloc[0] and r["smoothed"] > 0.3


def test_adjust_tempers_by_the_check_and_keeps_the_checks_of_the_model(smoothed):
    committed = smoothed  # serially dependent residuals (r ≈ 0.48): something to temper
    common = dict(likelihood=SPEC, update="exact", progress=False)
    checked = svo.track(committed, [MERGE_TARGET], **common).table
    adjusted = svo.track(committed, [MERGE_TARGET], serial="adjust", **common).table
    lam = float(adjusted["serial_temper"].iloc[0])
    r = float(checked["serial_r1"].iloc[0])
    assert lam == pytest.approx((1 - r) / (1 + r)) and lam < 0.5
    assert adjusted.attrs["serial"] == "adjust"
    # tempered by λ the pooled posterior is wider (a Gaussian's sd would grow by 1/√λ)
    ratio = float(adjusted["sd"].iloc[-1] / checked["sd"].iloc[-1])
    print(f"λ {lam:.3f}: final sd {checked['sd'].iloc[-1]:.3f} → {adjusted['sd'].iloc[-1]:.3f} (×{ratio:.2f}, "
          f"1/√λ = {1 / math.sqrt(lam):.2f})")
    assert ratio > 1.2
    for c in ("pit", "misfit", "serial_r1", "misfit_serial"):  # the checks are of the untempered model
        np.testing.assert_allclose(adjusted[c].to_numpy(float), checked[c].to_numpy(float), rtol=1e-9, atol=1e-12)
    off = svo.track(committed, [MERGE_TARGET], serial=None, **common).table
    assert "serial_r1" not in off and off.attrs["serial"].startswith("not run")
    with pytest.raises(ValueError, match="serial must be one of"):
        svo.track(committed, [MERGE_TARGET], serial="yes", **common)


def test_window_scoring_says_the_check_is_not_available(committed):
    t = svo.track(committed, [MERGE_TARGET], likelihood=SPEC.replace(scoring="window"), update="exact",
                  progress=False).table
    assert "serial_r1" not in t and t.attrs["serial"].startswith("not available")
    with pytest.raises(ValueError, match="serial='adjust' tempers by the serial check"):
        svo.track(committed, [MERGE_TARGET], likelihood=SPEC.replace(scoring="window"), update="exact",
                  serial="adjust", progress=False)
    with pytest.raises(ValueError, match="update='paper' scores whole windows"):
        svo.track(committed, [MERGE_TARGET], update="paper", serial="adjust", progress=False)
