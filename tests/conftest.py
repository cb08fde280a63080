"""Shared test configuration and fixtures.

Tiers
-----
The statistical tier (``-m statistical``): every test in ``tests/statistical/``, every test
marked ``slow`` or ``statistical`` (a check of a statistical property: recovery, agreement of
samplers, calibration); the integration tier (``-m integration``): the end-to-end runs listed in
:data:`INTEGRATION`. ``make test-fast`` runs the units (neither), ``make test`` everything.

Options
-------
``--runslow``
    Run the full set of slow statistical checks (SBC, recovery, many-window sampler
    comparisons: tests marked ``slow`` use their large sizes). Without it those tests still
    run, with reduced sizes (``make test``); ``make test-full`` passes it.

Fixtures
--------
``runslow``
    bool, whether ``--runslow`` was given.
``informative_reward``
    The "10× reward": :func:`~svo_infer.model.reward.default_weights` × :data:`INFORMATIVE_SCALE`
    (less noisy drivers, informative windows); a fresh :class:`RewardModel` per test. Module-
    level code uses the function :func:`informative_reward` of this file, the one definition.
``synthetic_windows``, ``laplace_windows``, ``with_actions``, ``optimum_actions``
    Factories of synthetic :class:`~svo_infer.data.Windows` (tests/_windows.py).
``make_tracks``, ``track_model``
    The synthetic canonical track table factory and its analytic model (``analytic``,
    ``lane_centre``, ``LC_VEHICLE``, ``TRUCK``, ``VEHICLES``; tests/_tracks.py).
"""

from __future__ import annotations

import types

import _tracks
import _windows
import pytest

from svo_infer.model.reward import RewardModel, default_weights

#: The factor of the "10× reward" (default weights × 10) used by the statistical tests.
INFORMATIVE_SCALE = 10.0


def informative_reward() -> RewardModel:
    """The "10× reward": every default weight × :data:`INFORMATIVE_SCALE` (a new object)."""
    return RewardModel(weights={k: INFORMATIVE_SCALE * v for k, v in default_weights().items()})


def pytest_addoption(parser):
    parser.addoption(
        "--runslow",
        action="store_true",
        default=False,
        help="run the full set of slow statistical checks (default: a reduced set)",
    )


#: End-to-end runs (the CLI, the examples and the notebook, training the predictor, a Dask
#: cluster): the ``integration`` tier. Whole files by name, single tests by ``file::name``.
INTEGRATION = (
    "test_cli.py",
    "test_examples.py",
    "diffusion/test_diffusion_sim.py",
    "diffusion/test_diffusion_scale.py",
    "diffusion/test_experiment.py",
    "workflows/test_batch.py::test_local_cluster_gives_the_same_table",
    "workflows/test_tastes_not_svo.py",
)


def _in(item, names) -> bool:
    rel = item.path.as_posix().split("/tests/", 1)[-1]
    return any(rel == n or f"{rel}::{item.originalname}" == n for n in names)


def pytest_collection_modifyitems(config, items):
    """The tiers: tests in ``tests/statistical/`` and tests marked ``slow`` get the
    ``statistical`` marker; the end-to-end runs of :data:`INTEGRATION` the ``integration``
    marker. ``make test-fast`` runs ``-m "not statistical and not integration"``."""
    for item in items:
        if "statistical" in item.path.parts or item.get_closest_marker("slow") is not None:
            item.add_marker(pytest.mark.statistical)
        if _in(item, INTEGRATION):
            item.add_marker(pytest.mark.integration)


@pytest.fixture(scope="session")
def runslow(request) -> bool:
    """Whether ``--runslow`` was given (slow tests then use their full sizes)."""
    return bool(request.config.getoption("--runslow"))


@pytest.fixture(name="informative_reward")
def informative_reward_fixture() -> RewardModel:
    return informative_reward()


@pytest.fixture(scope="session")
def synthetic_windows():
    """``synthetic_windows(n=8, H=15, K=3, seed=0, dt=0.2) -> Windows`` (an ego with a leader,
    a follower and a merging car)."""
    return _windows.synthetic_windows


@pytest.fixture(scope="session")
def laplace_windows():
    """``laplace_windows(base, alpha, reward=None, seed=0, return_opt=False,
    step_weights=None)``: windows whose actions are drawn from the model's Laplace Gaussian."""
    return _windows.laplace_windows


@pytest.fixture(scope="session")
def with_actions():
    """``with_actions(windows, u) -> Windows`` re-rolled with actions u (N, d)."""
    return _windows.with_actions


@pytest.fixture(scope="session")
def optimum_actions():
    """``optimum_actions(reward, windows, alpha, steps=50, step_weights=None) -> (u*, A, g)``."""
    return _windows._optimum_actions


@pytest.fixture(scope="session")
def make_tracks():
    """``make_tracks(frame_rate=10, duration=12, t0=10, recording="rec1", short_vehicle=False,
    vehicles=None, length=None) -> DataFrame`` (canonical tracks of analytic trajectories)."""
    return _tracks.make_tracks


@pytest.fixture(scope="session")
def track_model():
    """The analytic model behind ``make_tracks``: ``analytic(vid, t)``, ``lane_centre(lane)``,
    ``LC_VEHICLE``, ``TRUCK``, ``VEHICLES``, ``LANE_WIDTH``."""
    return types.SimpleNamespace(
        analytic=_tracks.analytic,
        lane_centre=_tracks.lane_centre,
        LC_VEHICLE=_tracks.LC_VEHICLE,
        TRUCK=_tracks.TRUCK,
        VEHICLES=_tracks.VEHICLES,
        LANE_WIDTH=_tracks.LANE_WIDTH,
    )
