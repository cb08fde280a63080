"""The svo-infer command line on files written in the real formats."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from svo_infer.cli import build_parser, main
from svo_infer.data import write_ngsim


@pytest.fixture(scope="module")
def ngsim_file(tmp_path_factory, make_tracks):
    path = tmp_path_factory.mktemp("cli") / "tracks.txt"
    write_ngsim(make_tracks(), path, fmt="txt")
    return path


def test_inspect_prints_summary(ngsim_file, capsys):
    assert main(["data", "inspect", str(ngsim_file)]) == 0
    out = capsys.readouterr().out
    assert "5 vehicle" in out and "10 Hz" in out


def test_estimate_writes_outputs(ngsim_file, tmp_path, capsys):
    out = tmp_path / "est"
    rc = main(["estimate", str(ngsim_file), "--vehicle", "1", "--method", "grid", "--stride", "10",
               "--out", str(out), "--quiet"])
    assert rc == 0
    table = pd.read_csv(out / "summary.csv")
    assert {"mean", "sd", "hdi_low", "hdi_high", "r_hat", "ess_bulk"} <= set(table.columns)
    assert {"pit", "misfit", "sign_unidentified", "abs_mean", "abs_hdi_low", "abs_hdi_high"} <= set(table.columns)
    assert (out / "posterior.nc").stat().st_size > 0
    assert (out / "posterior.png").stat().st_size > 0
    capsys.readouterr()
    assert main(["estimate", str(ngsim_file), "--vehicle", "1", "--method", "grid", "--stride", "10",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    k, n = int(table["misfit"].sum()), int(table["pit"].notna().sum())
    assert f"posterior predictive: {k} of {n} windows flagged (PIT outside [0.01, 0.99])" in printed
    assert "posterior predictive (β of the replicate from its prior):" in printed


def test_estimate_unknown_vehicle_is_a_clear_error(ngsim_file, tmp_path, capsys):
    rc = main(["estimate", str(ngsim_file), "--vehicle", "999", "--out", str(tmp_path), "--quiet"])
    assert rc == 2
    assert "999" in capsys.readouterr().err


def test_estimate_frames_outside_track(ngsim_file, tmp_path):
    with pytest.raises(SystemExit, match="no window"):
        main(["estimate", str(ngsim_file), "--vehicle", "1", "--frames", "0:5", "--out", str(tmp_path),
              "--method", "grid", "--quiet"])


def test_predict_subcommand_is_registered():
    parser = build_parser()
    args = parser.parse_args(["predict", "train", "--toy", "10", "--out", "x.pt"])
    assert args.command == "predict"


@pytest.fixture(scope="module")
def merge_sample():
    import svo_infer as svo

    return svo.sample_data_path("merge/ngsim_merge.txt"), svo.sample_data_path("merge/reward.json")


def test_track_uses_reward_file(merge_sample, tmp_path):
    """--reward changes the estimate (the sample's drivers use the default weights × 5)."""
    path, reward = merge_sample
    outs = {}
    runs = (("default", []), ("sample", ["--reward", reward]),
            ("default-assumed", ["--tastes", "assumed"]), ("sample-assumed", ["--reward", reward, "--tastes", "assumed"]))
    for name, extra in runs:
        out = tmp_path / name
        rc = main(["track", path, "--vehicles", "1", "--update", "forget", "--method", "grid", "--actions",
                   "longitudinal", "--scoring", "window", "--out", str(out), "--quiet"] + extra)
        assert rc == 0
        outs[name] = pd.read_csv(out / "svo_track.csv")
    assert (outs["default"]["overlap"] == "share").all()
    # the file's reward is the one used: the CLI's table is the API's with that reward
    import svo_infer as svo

    api = svo.track(svo.read_tracks(path), [1], update="forget", sampler="grid", progress=False,
                    likelihood=svo.LikelihoodSpec(reward=svo.RewardModel.load(reward), actions="longitudinal",
                                                  scoring="window")).table
    np.testing.assert_allclose(outs["sample"]["mean"], api["mean"], atol=1e-10)
    np.testing.assert_allclose(outs["sample"]["sd"], api["sd"], atol=1e-10)
    # 5× weights: the first windows (the target yielding, α = 3π/4) are far sharper — with the tastes
    # assumed (integrated out, the file's weights move the means, and the API equality above holds)
    assert (outs["sample-assumed"]["sd"].iloc[:10] < 0.5 * outs["default-assumed"]["sd"].iloc[:10]).all()
    assert np.abs(outs["sample"]["mean"] - outs["default"]["mean"]).max() > 0.05


def test_track_hmm_default_writes_heat_map(merge_sample, tmp_path, capsys):
    """`svo-infer track` defaults to the HMM (first-action scoring, ρ learned): the table has the
    smoothed and filtered summaries, the heat map is written, ρ is printed; bad --rho/--tau are
    refused with a message naming them."""
    path, reward = merge_sample
    out = tmp_path / "hmm"
    assert main(["track", path, "--vehicles", "2,1", "--actions", "longitudinal", "--reward", reward,
                 "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "ρ = " in printed and "(learned)" in printed and "svo_heatmap.png" in printed
    tab = pd.read_csv(out / "svo_track.csv")
    k = int(tab["misfit"].sum())
    assert f"posterior predictive: {k} of {int(tab['pit'].notna().sum())} windows flagged (PIT outside [0.01, 0.99])" \
        in printed
    assert "sign of α not identified" in printed
    per = tab.drop_duplicates("vehicle_id")
    assert (f"serial dependence (lag-1 autocorrelation of the first-action residuals): "
            f"{int(per['misfit_serial'].sum())} of 2 tracks flagged") in printed
    assert (tab["update"] == "hmm").all() and (tab["overlap"] == "first-action").all()
    assert {"filt_mean", "hdi_set", "modes", "t_action"} <= set(tab.columns)
    assert (out / "svo_heatmap.png").stat().st_size > 10_000 and (out / "svo_track.png").exists()
    adj = tmp_path / "adjust"
    assert main(["track", path, "--vehicles", "1", "--actions", "longitudinal", "--reward", reward, "--update",
                 "exact", "--serial", "adjust", "--out", str(adj)]) == 0
    printed = capsys.readouterr().out
    t_adj = pd.read_csv(adj / "svo_track.csv")
    lam = float(t_adj["serial_temper"].iloc[0])
    assert lam < 1 and f"tempered by λ = (1 − r)/(1 + r), from {lam:.2f} to {lam:.2f}" in printed
    for bad, match in ((["--rho", "often"], "--rho"), (["--rho", "0.1", "--tau", "learn"], "--tau learn"),
                       (["--update", "forget", "--rho", "0.1"], "--rho applies"),
                       (["--update", "forget", "--hmm-tastes", "step"], "--hmm-tastes applies to --update hmm"),
                       (["--tau", "0.05", "--hmm-tastes", "regime"], "needs tau=0")):
        with pytest.raises(SystemExit, match=match):
            main(["track", path, "--vehicles", "1", "--actions", "longitudinal", "--out", str(out), "--quiet"]
                 + bad)


def test_estimate_uses_reward_file_and_rejects_bad_ones(merge_sample, tmp_path, capsys):
    path, reward = merge_sample
    means = []
    for k, extra in enumerate(([], ["--reward", reward], ["--tastes", "assumed"], ["--reward", reward, "--tastes", "assumed"])):
        out = tmp_path / f"est{k}"
        assert main(["estimate", path, "--vehicle", "1", "--method", "grid", "--stride", "20",
                     "--actions", "longitudinal", "--out", str(out), "--quiet"] + extra) == 0
        means.append(pd.read_csv(out / "summary.csv")["mean"].to_numpy())
    assert np.abs(means[3] - means[2]).max() > 0.1  # the file's weights were used (tastes assumed)
    assert np.abs(means[1] - means[0]).max() > 0.05  # and with the tastes integrated
    import svo_infer as svo

    api = svo.estimate(svo.windows(svo.resample(svo.read_tracks(path), hz=5), vehicle_id=1, stride=20),
                       likelihood=svo.LikelihoodSpec(reward=svo.RewardModel.load(reward), actions="longitudinal"),
                       sampler="grid", progress=False, warn=False)
    np.testing.assert_allclose(means[1], api.mean, atol=1e-8)  # exactly the API's with the file's reward
    bad = tmp_path / "bad.json"
    for text, match in (("{not json", "not a JSON file"), ('{"format": "x"}', "not an svo-infer reward file"),
                        ('{"format": "svo-infer-reward/1", "gamma": 0.9}', "missing key 'weights'"),
                        ('{"format": "svo-infer-reward/1", "gamma": 0.9, "weights": {"speeed": 1}}',
                         "unknown feature weights")):
        bad.write_text(text)
        rc = main(["estimate", path, "--vehicle", "1", "--method", "grid", "--reward", str(bad),
                   "--out", str(tmp_path / "x"), "--quiet"])
        err = capsys.readouterr().err
        assert rc == 2 and str(bad) in err and match in err, err


def test_named_model_on_the_command_line(merge_sample, tmp_path):
    path, reward = merge_sample
    out = tmp_path / "social"
    assert main(["estimate", path, "--vehicle", "1", "--stride", "40", "--actions", "longitudinal",
                 "--model", "social", "--out", str(out), "--quiet"]) == 0
    s = pd.read_csv(out / "summary.csv")
    assert "beta_mean" in s.columns and "censored" in s.columns  # β inferred, censoring on
    with pytest.raises(SystemExit, match="--update hmm scores first actions"):
        main(["track", path, "--vehicles", "1", "--model", "paper", "--out", str(out), "--quiet"])
