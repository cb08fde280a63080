"""Generic statistics of a binary outcome, in numpy/scipy (no scikit-learn): the AUC with its
stratified bootstrap interval, the ROC curve, ridge-penalised logistic regression by Newton's
method and repeated stratified k-fold cross-validation of logistic models. Used by the validity
report (:mod:`svo_infer.analysis.validity`)."""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "auc",
    "bootstrap_auc",
    "roc_curve",
    "fit_logistic",
    "predict_logistic",
    "cross_validate",
    "bootstrap_mean",
    "wilson_interval",
]


def _expit(z):
    """The logistic function, overflow-free (0.5 (1 + tanh(z/2)))."""
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(z)))


def auc(score, label) -> float:
    """Area under the ROC curve of ``score`` for the binary ``label`` (Mann–Whitney form,
    ties count ½); NaN unless both classes are present."""
    s = np.asarray(score, np.float64)
    y = np.asarray(label, bool)
    n1, n0 = int(y.sum()), int((~y).sum())
    if n1 == 0 or n0 == 0:
        return math.nan
    from scipy import stats  # lazy: scipy.stats costs ~0.6 s at import

    r = stats.rankdata(s)
    return float((r[y].sum() - n1 * (n1 + 1) / 2.0) / (n1 * n0))


def roc_curve(score, label):
    """ROC curve: ``(fpr, tpr)`` arrays from (0, 0) to (1, 1), one step per distinct score
    (descending thresholds)."""
    s = np.asarray(score, np.float64)
    y = np.asarray(label, bool)
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    last = np.r_[np.flatnonzero(np.diff(s) != 0), len(s) - 1]
    tp = np.cumsum(y)[last]
    fp = np.cumsum(~y)[last]
    P, N = max(int(y.sum()), 1), max(int((~y).sum()), 1)
    return np.r_[0.0, fp / N], np.r_[0.0, tp / P]


def fit_logistic(X, y, ridge: float = 1.0, max_iter: int = 100):
    """Ridge-penalised logistic regression by Newton's method.

    Parameters
    ----------
    X : (n, p) features (standardised inside: mean 0, sd 1 on these rows).
    y : (n,) 0/1 labels.
    ridge : L2 penalty on the standardised coefficients (not the intercept).

    Returns
    -------
    dict with ``coef`` (p + 1,: intercept first, on the standardised scale), ``mean``, ``sd``
    (of the features) and ``converged``.
    """
    X = np.asarray(X, np.float64).reshape(len(y), -1)
    y = np.asarray(y, np.float64)
    mu = X.mean(0)
    sd = X.std(0)
    sd[~(sd > 1e-12)] = 1.0
    Z = np.c_[np.ones(len(y)), (X - mu) / sd]
    pen = np.r_[0.0, np.full(X.shape[1], float(ridge))]
    w = np.zeros(Z.shape[1])
    ybar = np.clip(y.mean(), 1e-6, 1 - 1e-6)
    w[0] = math.log(ybar / (1 - ybar))
    converged = False
    for _ in range(max_iter):
        p = _expit(Z @ w)
        g = Z.T @ (y - p) - pen * w
        H = (Z * (p * (1 - p))[:, None]).T @ Z + np.diag(pen) + 1e-9 * np.eye(len(w))
        step = np.linalg.solve(H, g)
        w = w + step
        if np.abs(step).max() < 1e-9:
            converged = True
            break
    return {"coef": w, "mean": mu, "sd": sd, "converged": converged}


def predict_logistic(model: dict, X) -> np.ndarray:
    """Probabilities of label 1 under a :func:`fit_logistic` model."""
    X = np.asarray(X, np.float64).reshape(len(X), -1)
    Z = np.c_[np.ones(len(X)), (X - model["mean"]) / model["sd"]]
    return _expit(Z @ model["coef"])


def _log_loss(p, y):
    """Per-event log-loss [nats] of probabilities p (n,) for 0/1 labels y (n,), p clipped to
    [1e-12, 1 - 1e-12]."""
    p = np.clip(p, 1e-12, 1 - 1e-12)
    return -(y * np.log(p) + (1 - y) * np.log1p(-p))


def _folds(y, k, rng):
    """Stratified fold numbers (0..k-1) for labels y."""
    f = np.empty(len(y), np.int64)
    for c in (False, True):
        idx = np.flatnonzero(y == c)
        idx = idx[rng.permutation(len(idx))]
        f[idx] = np.arange(len(idx)) % k
    return f


def cross_validate(
    X_sets: dict, y, *, k_folds: int = 5, repeats: int = 20, ridge: float = 1.0, seed: int = 0
) -> dict:
    """Repeated stratified k-fold cross-validation of logistic models on the same folds.

    Parameters
    ----------
    X_sets : ``{name: (n, p) features}`` (``p = 0`` gives the intercept-only model).
    y : (n,) 0/1 labels.
    k_folds : folds (at most the smaller class's count).
    repeats : reshufflings of the folds.

    Returns
    -------
    dict ``{name: {"prob": (n,) out-of-fold probability averaged over repeats,
    "loss": (n,) held-out log-loss [nats] averaged over repeats}}`` and ``"k"``.
    """
    y = np.asarray(y, bool)
    k = int(min(k_folds, y.sum(), (~y).sum()))
    if k < 2:
        raise ValueError(
            f"cross_validate: need at least 2 events of each outcome (have {int(y.sum())} "
            f"and {int((~y).sum())})"
        )
    rng = np.random.default_rng(seed)
    out = {name: {"prob": np.zeros(len(y)), "loss": np.zeros(len(y))} for name in X_sets}
    for _ in range(int(repeats)):
        fold = _folds(y, k, rng)
        for name, X in X_sets.items():
            X = np.asarray(X, np.float64).reshape(len(y), -1)
            p = np.empty(len(y))
            for j in range(k):
                te = fold == j
                if X.shape[1] == 0:
                    p[te] = np.clip(y[~te].mean(), 1e-6, 1 - 1e-6)
                else:
                    m = fit_logistic(X[~te], y[~te], ridge)
                    p[te] = predict_logistic(m, X[te])
            out[name]["prob"] += p / repeats
            out[name]["loss"] += _log_loss(p, y) / repeats
    out["k"] = k
    return out


def _stratified_bootstrap(stat, label, n_boot: int, rng: np.random.Generator,
                          level: float = 0.95) -> tuple[float, float]:
    """Central ``level`` interval ``(low, high)`` of ``stat(i)`` over ``n_boot`` resamples ``i`` of
    the indices, each drawing the positives and the negatives of ``label`` with replacement within
    their class."""
    y = np.asarray(label, bool)
    pos, neg = np.flatnonzero(y), np.flatnonzero(~y)
    vals = np.empty(n_boot)
    for b in range(n_boot):
        vals[b] = stat(np.r_[rng.choice(pos, len(pos)), rng.choice(neg, len(neg))])
    tail = (1 - level) / 2
    return float(np.quantile(vals, tail)), float(np.quantile(vals, 1 - tail))


def bootstrap_auc(score, label, n_boot: int, rng: np.random.Generator, level: float = 0.95) -> tuple[float, float]:
    """Stratified bootstrap interval ``(low, high)`` of :func:`auc` (central ``level``, default 95 %):
    ``n_boot`` resamples, each drawing the positives and the negatives with replacement within
    their class."""
    score = np.asarray(score, np.float64)
    y = np.asarray(label, bool)
    return _stratified_bootstrap(lambda i: auc(score[i], y[i]), y, n_boot, rng, level)


def bootstrap_mean(values, label, n_boot: int, rng: np.random.Generator) -> tuple[float, float]:
    """Stratified bootstrap 95 % interval ``(low, high)`` of the mean of ``values`` (n,):
    ``n_boot`` resamples, each drawing the events of each ``label`` class with replacement
    within their class (as :func:`bootstrap_auc`)."""
    v = np.asarray(values, np.float64)
    return _stratified_bootstrap(lambda i: v[i].mean(), label, n_boot, rng)


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score 95 % interval ``(low, high)`` of a proportion ``k / n`` (NaN for n = 0)."""
    if n <= 0:
        return math.nan, math.nan
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return float(max(0.0, c - h)), float(min(1.0, c + h))
