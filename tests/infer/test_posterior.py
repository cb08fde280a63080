"""The Posterior object: NetCDF round trip keeps everything; SVO classes."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from svo_infer.infer.posterior import (
    SVO_CLASSES,
    Posterior,
    class_shares,
    load_posterior,
    svo_class,
)

N, C, S, G = 5, 2, 40, 17


def _meta():
    return pd.DataFrame(
        {
            "recording": np.array(["rec-a", "rec-a", "rec-b", "rec-b", "rec-b"]),
            "vehicle_id": np.array([1, 1, 7, 7, 9], dtype=np.int64),
            "start_frame": np.array([0, 5, 10, 15, 0], dtype=np.int64),
            "end_frame": np.array([14, 19, 24, 29, 14], dtype=np.int64),
            "t_end": np.array([2.8, 3.8, 4.8, 5.8, 2.8]),
        }
    )


def _prior_params():
    return {
        "loc": np.full(N, 0.3),
        "scale": np.linspace(0.5, 1.0, N),
        "low": np.full(N, -np.pi / 2),
        "high": np.full(N, np.pi),
    }


def _grid_posterior(rng):
    pts = np.sort(rng.uniform(-np.pi / 2, np.pi, (N, G)), axis=1)
    dens = rng.random((N, G))
    dens /= np.trapezoid(dens, pts, axis=1)[:, None]
    return Posterior(
        rng.normal(0.5, 0.2, (1, S, N)),
        _meta(),
        {},
        rng.normal(0.3, 0.7, (1, S, N)),
        _prior_params(),
        "grid",
        (rng.normal(0.5, 0.1, N), rng.uniform(0.1, 0.3, N)),
        {"regularised": np.array([0, 0, 1, 0, 2]), "interp_error": rng.random(N) * 1e-6},
        {
            "laplace": "optimum",
            "degree": 64,
            "seed": 3,
            "sampler": json.dumps({"name": "grid", "size": 128}),
        },
        (pts, dens),
    )


def _hmc_posterior(rng):
    stats = {
        "accept_prob": rng.random((C, S, N)),
        "diverging": rng.random((C, S, N)) < 0.05,
        "energy": rng.normal(3.0, 1.0, (C, S, N)),
        "step_size": np.full((C, S, N), 0.4),
        "n_steps": np.full((C, S, N), 10, dtype=np.int64),
    }
    return Posterior(
        rng.normal(0.5, 0.2, (C, S, N)),
        _meta(),
        stats,
        rng.normal(0.3, 0.7, (1, S, N)),
        _prior_params(),
        "hmc",
        None,
        {"regularised": np.zeros(N, dtype=np.int64)},
        {"laplace": "demonstration", "degree": 32, "seed": 11, "mode_jumps": True, "temper": 0.5},
        None,
    )


def _assert_same(a: Posterior, b: Posterior):
    np.testing.assert_array_equal(a.draws, b.draws)
    pd.testing.assert_frame_equal(a.meta, b.meta)
    assert set(a.sample_stats) == set(b.sample_stats)
    for k, v in a.sample_stats.items():
        assert b.sample_stats[k].dtype == v.dtype, k
        np.testing.assert_array_equal(v, b.sample_stats[k], err_msg=k)
    np.testing.assert_array_equal(a.prior_draws, b.prior_draws)
    assert set(a.prior_params) == set(b.prior_params)
    for k, v in a.prior_params.items():
        np.testing.assert_array_equal(v, b.prior_params[k], err_msg=k)
    assert set(a.extra) == set(b.extra)
    for k, v in a.extra.items():
        assert b.extra[k].dtype == v.dtype, k
        np.testing.assert_array_equal(v, b.extra[k], err_msg=k)
    assert a.method == b.method
    assert a.attrs == b.attrs
    if a.exact_moments is None:
        assert b.exact_moments is None
    else:
        for x, y in zip(a.exact_moments, b.exact_moments, strict=True):
            np.testing.assert_array_equal(x, y)
    if a.grid is None:
        assert b.grid is None
    else:
        for x, y in zip(a.grid, b.grid, strict=True):
            np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.sd, b.sd)


@pytest.mark.parametrize("make", [_grid_posterior, _hmc_posterior], ids=["grid", "hmc"])
def test_netcdf_round_trip_keeps_everything(tmp_path, make):
    post = make(np.random.default_rng(0))
    path = tmp_path / "post.nc"
    post.to_netcdf(path)
    back = load_posterior(path)
    _assert_same(post, back)
    # slicing the read posterior matches slicing the original, grid included
    _assert_same(post[1:4], back[1:4])
    # the file stays an ordinary ArviZ NetCDF
    import arviz as az

    idata = az.from_netcdf(str(path))
    assert idata.posterior["alpha"].dims == ("chain", "draw", "window")
    if post.grid is not None:
        assert idata.constant_data["grid_alpha"].dims == ("window", "grid_point")
    assert idata.posterior.attrs["laplace"] == post.attrs["laplace"]


def test_svo_classes():
    a = np.array([-1.0, -0.5, 0.0, 0.3, 0.5, 1.0, 1.5, 2.5])
    assert list(svo_class(a)) == [
        "competitive",
        "competitive",
        "individualistic",
        "individualistic",
        "prosocial",
        "prosocial",
        "altruistic",
        "martyr-like",
    ]
    shares = class_shares(a)
    assert shares.sum() == pytest.approx(1.0)
    assert list(shares.index) == [c[0] for c in SVO_CLASSES]
    assert shares["martyr-like"] == pytest.approx(1 / 8)
